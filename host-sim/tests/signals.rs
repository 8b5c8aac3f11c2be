//! Signals at the edges of a run: the main job ended by SIGINT before its first frame (a
//! servo link's soft start holds home for the first second).

use std::path::PathBuf;
use std::time::Duration;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tedi-sim-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A Ctrl-C during the soft start ends the run as any interrupt does: the servos home, exit
/// status 130, and OUT keeps the previous run's files (nothing replaces them, nothing stray);
/// not "no frames were produced" and exit 1.
#[test]
fn a_signal_in_the_first_second_homes_the_servos_and_exits_130() {
    let out = tmp("early-sigint");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("stream.jsonl"), "{\"frame\":0}\n").unwrap();
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_tedi-sim"))
        .args(["stream", "--frames", "300", "--servo", "sim", "--realtime"])
        .arg(&out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(400));
    let killed = std::process::Command::new("kill").arg("-INT").arg(child.id().to_string()).status();
    assert!(killed.unwrap().success());
    let r = child.wait_with_output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&r.stdout), String::from_utf8_lossy(&r.stderr));
    assert_eq!(r.status.code(), Some(130), "{stdout}\n{stderr}");
    assert!(!stderr.contains("no frames were produced"), "{stderr}");
    assert!(stdout.contains("interrupted by a signal before the first frame: servos sent home,"), "{stdout}");
    assert!(stdout.contains("left as it was") && stdout.contains("homed at end: true"), "{stdout}");
    assert_eq!(std::fs::read_to_string(out.join("stream.jsonl")).unwrap(), "{\"frame\":0}\n");
    assert!(!out.join("stream.bvh").exists());
    // Nothing staged is left beside the files.
    let names: Vec<String> =
        std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(!names.iter().any(|n| n.starts_with(tedi_sim::stream::STAGE_PREFIX)), "{names:?}");
    let _ = std::fs::remove_dir_all(&out);
}

/// `tedi-sim stream --servo sim --realtime` with stderr read line by line on a thread, on the
/// upper-body rig with every servo slowed to 15 degrees a second (homing takes seconds, so a
/// second signal surely falls inside it).
fn spawn_streaming(out: &std::path::Path) -> (std::process::Child, std::sync::mpsc::Receiver<String>) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let rig = std::fs::read_to_string(root.join("rigs/upper-body.json")).unwrap();
    let slow: String = rig
        .split("\"max_speed_dps\":")
        .enumerate()
        .map(|(i, part)| match i {
            0 => part.to_string(),
            _ => format!("\"max_speed_dps\": 15{}", &part[part.find(',').unwrap()..]),
        })
        .collect();
    assert!(slow.matches("\"max_speed_dps\": 15,").count() >= 4, "{slow}");
    std::fs::create_dir_all(out).unwrap();
    let rig_path = out.with_extension("rig.json");
    std::fs::write(&rig_path, slow).unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_tedi-sim"))
        .args(["stream", "--frames", "3000", "--servo", "sim", "--realtime", "--pulse-log", "--rig"])
        .arg(&rig_path)
        .arg(out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    (child, rx)
}

fn interrupt(child: &std::process::Child) {
    assert!(std::process::Command::new("kill").arg("-INT").arg(child.id().to_string()).status().unwrap().success());
}

/// The first Ctrl-C says that the servos are homing and for about how long; a second cuts
/// homing short (the files are still finished, the run says so); a third exits at once.
#[test]
fn homing_is_announced_a_second_signal_cuts_it_short_and_a_third_exits_at_once() {
    let out = tmp("second-sigint");
    let (mut child, lines) = spawn_streaming(&out);
    std::thread::sleep(Duration::from_millis(2500));
    interrupt(&child);
    let announced = loop {
        match lines.recv_timeout(Duration::from_secs(5)) {
            Ok(l) if l.contains("the servos go home") => break l,
            Ok(_) => continue,
            Err(e) => panic!("no homing line: {e}"),
        }
    };
    assert!(announced.contains("about ") && announced.contains("a second Ctrl-C cuts homing short"), "{announced}");
    interrupt(&child);
    let status = child.wait().unwrap();
    let mut stdout = String::new();
    std::io::Read::read_to_string(&mut child.stdout.take().unwrap(), &mut stdout).unwrap();
    assert_eq!(status.code(), Some(130), "{stdout}");
    assert!(stdout.contains("homing cut short"), "{stdout}");
    // Cut short: the pulse log ends before the servos were home.
    let log = std::fs::read_to_string(out.join("pulses.csv")).unwrap();
    let homing = log.lines().rev().take_while(|l| l.split(',').nth(2) == Some("1")).count();
    let secs: f64 = announced.split("about ").nth(1).and_then(|s| s.split(' ').next()).unwrap().parse().unwrap();
    assert!((homing as f64) < secs * 50.0, "{homing} homing ticks, announced {secs} s");
    assert!(out.join("stream.bvh").exists());
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_file(out.with_extension("rig.json"));

    let out = tmp("third-sigint");
    let (mut child, _lines) = spawn_streaming(&out);
    std::thread::sleep(Duration::from_millis(2500));
    let t = std::time::Instant::now();
    for _ in 0..3 {
        interrupt(&child);
        std::thread::sleep(Duration::from_millis(30));
    }
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    assert!(t.elapsed() < Duration::from_secs(2), "{:?} to exit", t.elapsed());
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_file(out.with_extension("rig.json"));
}
