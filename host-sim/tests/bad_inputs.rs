//! The census of bad inputs: every way a maker can get a `tedi-sim` command line, blob, rig,
//! guide or trajectory wrong ends with a non-zero status, an error line that names what was
//! wrong, no panic, and nothing written into the output folder.

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

struct Case {
    args: Vec<String>,
    /// What the error must say.
    says: &'static str,
}

fn case<S: AsRef<str>>(args: &[S], says: &'static str) -> Case {
    Case { args: args.iter().map(|a| a.as_ref().to_string()).collect(), says }
}

#[test]
fn every_bad_input_is_refused_with_a_named_error_and_nothing_written() {
    let dir = std::env::temp_dir().join(format!("tedi-census-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let w = |name: &str, bytes: &[u8]| {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        p.display().to_string()
    };
    let blob = std::fs::read(root().join("models/default/model.tedi")).unwrap();
    let rig = std::fs::read_to_string(root().join("rigs/upper-body.json")).unwrap();
    let random: Vec<u8> = (0..5000u32).map(|i| (i.wrapping_mul(2654435761) >> 13) as u8).collect();
    let random_blob = w("random.tedi", &random);
    let short_blob = w("short.tedi", &blob[..4000]);
    let mut flipped = blob.clone();
    flipped[5000] ^= 0x10;
    let flipped_blob = w("flipped.tedi", &flipped);
    let garbage_csv = w("garbage.csv", b"x,z\nfoo,bar\n");
    let nan_csv = w("nan.csv", b"0,0\nnan,0\n");
    let fast_csv = w("fast.csv", b"0,0\n5,0\n10,0\n");
    let long_csv = w("long.csv", "0,0\n".repeat(50).as_bytes());
    let typo_rig = w("typo.json", rig.replace("\"gain\"", "\"gian\"").as_bytes());
    let watchdog_rig = w("watchdog.json", rig.replace("\"watchdog_ms\": 200", "\"watchdog_ms\": 0").as_bytes());
    let gain_rig = w("gain.json", rig.replacen("\"gain\": 1.0", "\"gain\": 1e9", 1).as_bytes());
    let number_rig = w("number.json", rig.replacen("\"gain\": 1.0", "\"gain\": 1.0.0", 1).as_bytes());
    let string_rig = w("string.json", rig.replacen("\"channel\": 1,", "\"channel\": \"1\",", 1).as_bytes());
    let axis_rig = w("axis.json", rig.replacen("\"axis\": \"y\"", "\"axis\": 2", 1).as_bytes());
    let joint_rig = w("joint.json", rig.replacen("\"joint\": \"", "\"joint\": \"no_such_", 1).as_bytes());
    let broken_rig = w("broken.json", &rig.as_bytes()[..rig.len() / 2]);
    let not_a_dir = w("a-file", b"");
    // Inputs that are not regular files or are too large: refused before they are opened
    // (a FIFO would block the open; /dev/zero and a sparse file would be read whole).
    let fifo = dir.join("fifo").display().to_string();
    let made_fifo = Command::new("mkfifo").arg(&fifo).status().is_ok_and(|s| s.success());
    let sparse = dir.join("sparse.tedi");
    std::fs::File::create(&sparse).unwrap().set_len(2 << 30).unwrap();
    let sparse = sparse.display().to_string();
    let big_rig = w("big.json", &vec![b' '; (1 << 20) + 1]);
    let fixture = root().join("data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh").display().to_string();
    let guide_far = format!("{fixture}@99999");
    let bad_bvh = w("bad.bvh", b"HIERARCHY\nROOT hip\n{\n");
    let bad_guide = format!("{bad_bvh}@3");
    let out = dir.join("out");
    let o = out.display().to_string();
    let s = |rest: &[&str]| -> Vec<String> {
        ["stream", o.as_str(), "--frames", "10"].iter().chain(rest).map(|a| a.to_string()).collect()
    };
    let mut cases = vec![
        case(&["stream", &o, "--frames", "abc"], "--frames"),
        case(&["stream", &o, "--seed", "x"], "--seed"),
        case(&s(&["--block", "3"]), "frames per pass [1, 4]"),
        case(&s(&["--primer", "nope"]), "neither a bundled primer"),
        case(&s(&["--model", "/nonexistent/model.tedi"]), "reading model blob"),
        case(&s(&["--model", &random_blob]), "magic"),
        case(&s(&["--model", &short_blob]), "header says 780060 bytes"),
        case(&s(&["--model", &flipped_blob]), "CRC"),
        case(&s(&["--guide", &fixture]), "FILE@FRAME"),
        case(&s(&["--guide", "nope.bvh@3"]), "nope.bvh"),
        case(&s(&["--guide", &bad_guide]), "bad.bvh"),
        case(&s(&["--guide", &guide_far]), "starts at frame 99999"),
        case(&s(&["--trajectory", &format!("{garbage_csv}@0")]), "line 1"),
        case(&s(&["--trajectory", &format!("{nan_csv}@0")]), "not a finite number"),
        case(&s(&["--trajectory", &format!("{fast_csv}@0")]), "at most 0.5 m per"),
        case(&s(&["--trajectory", &format!("{long_csv}@0")]), "--frames 50"),
        case(&s(&["--trajectory", &fast_csv]), "FILE@FRAME"),
        case(&s(&["--servo", "bogus"]), "unknown servo link 'bogus'"),
        case(&s(&["--servo", "maestro:"]), "needs a device path"),
        case(&s(&["--servo", "maestro:/dev/null@200"]), "device number"),
        case(&s(&["--servo", "pca9685:/dev/null@0x99"]), "I2C address"),
        case(&s(&["--servo", "maestro:/nonexistent/tty"]), "/nonexistent/tty"),
        case(&s(&["--servo", "sim", "--rig", "nope.json"]), "reading rig 'nope.json'"),
        case(&s(&["--servo", "sim", "--rig", &typo_rig]), "field \"gian\" is not a rig field"),
        case(&s(&["--servo", "sim", "--rig", &watchdog_rig]), "watchdog_ms"),
        case(
            &s(&["--servo", "sim", "--rig", &gain_rig]),
            "servo 0 (\"head_pan\"): gain (|gain| <= 100) (gain is 1000000000.0)",
        ),
        case(
            &s(&["--servo", "sim", "--rig", &joint_rig]),
            "servo 0 (\"head_pan\"): joint \"no_such_head\" is not in the model's skeleton; its joints:",
        ),
        case(&s(&["--servo", "sim", "--rig", &broken_rig]), "rig"),
        case(&s(&["--servo", "sim", "--rig", &number_rig]), "servo 0: field \"gain\" is not a valid number"),
        case(
            &s(&["--servo", "sim", "--rig", &string_rig]),
            "servo 1 (\"head_tilt\"): field \"channel\" must be a number, not a string (channel is \"1\")",
        ),
        case(
            &s(&["--servo", "sim", "--rig", &axis_rig]),
            "servo 0 (\"head_pan\"): field \"axis\" must be a string (axis is 2)",
        ),
        case(&s(&["--rig", "upper-body"]), "give --servo"),
        case(&s(&["--gif-seconds", "0"]), "--gif-seconds"),
        case(&s(&["--gif-seconds", "nan"]), "--gif-seconds"),
        case(&s(&["--gif-seconds", "601"]), "--gif-seconds"),
        case(&s(&["--baud", "57600"]), "give --servo"),
        case(&s(&["--servo", "ssc32:/dev/null", "--rig", "full-body-16", "--baud", "9600"]), "too slow"),
        case(&s(&["--max-file-frames", "0"]), "--max-file-frames must be at least 1"),
        case(&s(&["--servo", "dynamixel:/dev/null@9600", "--rig", "full-body-16"]), "too slow"),
        case(&s(&["--servo", "dynamixel:/dev/null@57600", "--baud", "1000000"]), "give one"),
        case(&s(&["--servo", "feetech:/dev/null@fast"]), "baud rate 'fast' is not a number"),
        case(&s(&["--servo", "feetech:@1000000"]), "needs a device path"),
        case(&s(&["--servo", "bottango-tcp:59225"]), "HOST:PORT"),
        case(&s(&["--servo", "bottango-tcp:127.0.0.1:99999"]), "HOST:PORT"),
        case(&s(&["--servo", "bottango:/dev/null", "--rig", "full-body-16"]), "too slow"),
        case(&s(&["--servo", "bottango-tcp:127.0.0.1:59225", "--baud", "9600"]), "not to bottango-tcp"),
        case(&["stream", &not_a_dir, "--frames", "10"], "Not a directory"),
        case(&["soak", "--frames", "0"], "--frames must be at least 1"),
        case(&["soak", "--frames", "10", "--block", "2"], "frames per pass"),
        case(&["rig", "check", "nope"], "reading rig 'nope'"),
        case(&["rig", "check", &typo_rig], "gian"),
        case(&["rig", "check", "upper-body", "--frames", "0"], "0 is not in 1..=1080000"),
        case(&["demo", "--out", &o, "--panels", "0"], "0 is not in 1..=64"),
        case(&["demo", "--out", &o, "--panels", "100000"], "100000 is not in 1..=64"),
        case(&["demo", "--out", &o, "--input", "nope.bvh"], "nope.bvh"),
        case(&["demo", "--out", &o, "--input", &bad_bvh], "bad.bvh"),
        case(
            &s(&["--servo", "sim", "--rig", "/dev/zero"]),
            "reading rig '/dev/zero' (bundled rigs: upper-body, full-body-16): is not a regular file",
        ),
        case(&s(&["--servo", "sim", "--rig", &big_rig]), "is 1048577 bytes, more than the 1048576 bytes read at most"),
        case(&s(&["--model", &sparse]), "is 2147483648 bytes, more than the 16777216 bytes read at most"),
        case(&s(&["--model", "/dev/zero"]), "is not a regular file"),
        case(&s(&["--trajectory", "/dev/zero@0"]), "reading trajectory /dev/zero: is not a regular file"),
    ];
    if made_fifo {
        cases.push(case(&s(&["--servo", "sim", "--rig", &fifo]), "is not a regular file"));
        cases.push(case(&s(&["--commands", &fifo]), "reading command script"));
    } else {
        println!("mkfifo is not available here: the FIFO cases are left out");
    }
    let mut failures = Vec::new();
    for c in &cases {
        let run = Command::new(env!("CARGO_BIN_EXE_tedi-sim")).args(&c.args).output().unwrap();
        let text = String::from_utf8_lossy(&run.stdout).to_string() + &String::from_utf8_lossy(&run.stderr);
        let written = out.exists() && std::fs::read_dir(&out).map(|d| d.count()).unwrap_or(0) > 0;
        if run.status.success() || !text.contains(c.says) || text.contains("panicked") || written {
            failures.push(format!(
                "{:?}: status {:?}, wrote {written}, said: {}",
                c.args,
                run.status.code(),
                text.trim()
            ));
        }
        let _ = std::fs::remove_dir_all(&out);
    }
    println!("{} bad inputs, {} refused as they should be", cases.len(), cases.len() - failures.len());
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    std::fs::remove_dir_all(&dir).unwrap();
}
