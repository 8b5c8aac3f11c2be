//! Signals at the edges of a run: the main job ended by SIGINT before its first frame (a
//! servo link's soft start holds home for the first second).

use std::path::PathBuf;
use std::time::Duration;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tedi-sim-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A Ctrl-C during the soft start ends the run as any interrupt does: the servos home, the
/// files are written complete with no frames in them, exit status 130; not "no frames were
/// produced" and exit 1.
#[test]
fn a_signal_in_the_first_second_homes_the_servos_and_exits_130() {
    let out = tmp("early-sigint");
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
    assert!(
        stdout.contains("interrupted by a signal after 0 of 300 frames: servos sent home, files complete"),
        "{stdout}"
    );
    assert!(stdout.contains("homed at end: true"), "{stdout}");
    assert_eq!(std::fs::read_to_string(out.join("stream.jsonl")).unwrap(), "");
    let bvh = tedi_motion::bvh::Bvh::parse(&std::fs::read_to_string(out.join("stream.bvh")).unwrap()).unwrap();
    assert_eq!(bvh.num_frames, 0);
    assert!(out.join("servos.csv").exists());
    // Nothing staged is left beside the files.
    let names: Vec<String> =
        std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(!names.iter().any(|n| n.starts_with(tedi_sim::stream::STAGE_PREFIX)), "{names:?}");
    let _ = std::fs::remove_dir_all(&out);
}
