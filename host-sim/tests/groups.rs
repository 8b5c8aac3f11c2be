//! Several servo groups and the end of a run: each group's files, and nothing staged left
//! behind when the final move fails.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use tedi_sim::stream::{run, StreamOptions, STAGE_PREFIX};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tedi-sim-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn names(dir: &std::path::Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

/// Two `sim` groups each write their servos' log: `servos-1.csv` and `servos-2.csv`, each with
/// its own group's servos, and nothing stray in OUT.
#[test]
fn two_sim_groups_write_one_servo_log_each() {
    let out = tmp("two-sim-groups");
    let opts = StreamOptions {
        out: out.clone(),
        frames: 30,
        servo: Some("sim=0-5;sim=6-11".into()),
        progress: false,
        ..Default::default()
    };
    let r = run(&opts, &AtomicBool::new(false)).unwrap();
    let n = names(&out);
    assert_eq!(
        n,
        [
            "servos-1.csv",
            "servos-1.png",
            "servos-2.csv",
            "servos-2.png",
            "stream.bvh",
            "stream.gif",
            "stream.jsonl",
            "stream.png"
        ],
        "{n:?}"
    );
    assert!(r.files.iter().all(|f| f.exists()), "{:?}", r.files);
    let header = |f: &str| std::fs::read_to_string(out.join(f)).unwrap().lines().next().unwrap().to_string();
    let rig = tedi_sim::stream::rig_json(None).unwrap();
    let v: serde_json::Value = serde_json::from_str(&rig).unwrap();
    let servo = |i: usize| v["servos"][i]["name"].as_str().unwrap().to_string();
    assert!(header("servos-1.csv").contains(&servo(0)) && !header("servos-1.csv").contains(&servo(6)));
    assert!(header("servos-2.csv").contains(&servo(6)) && !header("servos-2.csv").contains(&servo(0)));
    // Pictures a person can see: a GIF at least 480 pixels high, the filmstrip with a caption
    // line and panel times beyond its 300-pixel panels.
    let gif = std::fs::read(out.join("stream.gif")).unwrap();
    assert!(
        u16::from_le_bytes([gif[8], gif[9]]) >= 480,
        "GIF {}x{}",
        u16::from_le_bytes([gif[6], gif[7]]),
        u16::from_le_bytes([gif[8], gif[9]])
    );
    let png = std::fs::read(out.join("stream.png")).unwrap();
    let height = u32::from_be_bytes([png[20], png[21], png[22], png[23]]);
    assert!(height >= 300 + 40, "stream.png is {height} pixels high");
    let _ = std::fs::remove_dir_all(&out);
}

/// A final move that fails (a folder where `stream.bvh` goes) is an error naming the file, and
/// the staging folder does not stay behind.
#[test]
fn a_failed_final_move_leaves_no_staging_folder() {
    let out = tmp("failed-move");
    std::fs::create_dir_all(out.join("stream.bvh").join("in-the-way")).unwrap();
    let opts = StreamOptions { out: out.clone(), frames: 10, progress: false, pictures: false, ..Default::default() };
    let e = format!("{:#}", run(&opts, &AtomicBool::new(false)).unwrap_err());
    assert!(e.contains("stream.bvh"), "{e}");
    assert!(!names(&out).iter().any(|n| n.starts_with(STAGE_PREFIX)), "{:?}", names(&out));
    let _ = std::fs::remove_dir_all(&out);
}

/// A full disk while writing (the staged `stream.jsonl` is `/dev/full`) is an error naming the
/// user's file in OUT, not the staging copy, and nothing is left behind.
#[test]
fn a_full_disk_names_the_file_in_out() {
    let out = tmp("full-disk");
    let stage = out.join(format!("{STAGE_PREFIX}{}", std::process::id()));
    std::fs::create_dir_all(&stage).unwrap();
    std::os::unix::fs::symlink("/dev/full", stage.join("stream.jsonl")).unwrap();
    let opts = StreamOptions { out: out.clone(), frames: 60, progress: false, pictures: false, ..Default::default() };
    let e = format!("{:#}", run(&opts, &AtomicBool::new(false)).unwrap_err());
    assert!(e.contains(&format!("writing {}", out.join("stream.jsonl").display())), "{e}");
    assert!(e.contains("No space left on device"), "{e}");
    assert!(!e.contains(STAGE_PREFIX), "{e}");
    assert!(names(&out).is_empty(), "{:?}", names(&out));
    let _ = std::fs::remove_dir_all(&out);
}
