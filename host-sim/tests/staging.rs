//! A staging folder left in OUT by a run that did not finish (killed, or the machine stopped)
//! is removed by the next run into OUT; one of a run still going is left alone.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use tedi_sim::stream::{remove_stale_stages, run, StreamOptions, STAGE_PREFIX};

#[test]
fn a_stale_staging_folder_is_removed_by_the_next_run() {
    if !Path::new("/proc/self").exists() {
        println!("no /proc: stale staging folders are left alone here");
        return;
    }
    let out = std::env::temp_dir().join(format!("tedi-sim-staging-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    // A process id that does not exist, and one that does (init, always running).
    let dead = (400_000..4_000_000u32).find(|p| !Path::new(&format!("/proc/{p}")).exists()).unwrap();
    let stale = out.join(format!("{STAGE_PREFIX}{dead}"));
    let live = out.join(format!("{STAGE_PREFIX}1"));
    for d in [&stale, &live] {
        std::fs::create_dir_all(d).unwrap();
        std::fs::write(d.join("stream.bvh"), b"half a file").unwrap();
    }
    let opts = StreamOptions { out: out.clone(), frames: 10, progress: false, pictures: false, ..Default::default() };
    let r = run(&opts, &AtomicBool::new(false)).unwrap();
    assert_eq!(r.frames, 10);
    assert!(!stale.exists(), "the dead run's staging folder is still there");
    assert!(live.exists(), "a live process's staging folder was removed");
    assert!(out.join("stream.bvh").exists());
    // Nothing else of ours is left: our own staging folder went when the run finished.
    let ours = out.join(format!("{STAGE_PREFIX}{}", std::process::id()));
    assert!(!ours.exists());
    assert!(remove_stale_stages(&out).is_empty(), "nothing stale left");
    std::fs::remove_dir_all(&out).unwrap();
}

/// The final move is all or nothing: a run killed inside it leaves a staging folder that the
/// next run finishes, forward when the new files were all complete and the old ones aside (the
/// commit mark), back otherwise; either way OUT holds one run's files, never a mix.
#[test]
fn a_run_killed_during_its_final_move_is_finished_or_undone_by_the_next() {
    // A process id that no longer runs.
    let mut child = std::process::Command::new("true").spawn().unwrap();
    let dead = child.id();
    child.wait().unwrap();
    let write = |p: &std::path::Path, text: &str| {
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, text).unwrap();
    };
    let read = |p: std::path::PathBuf| std::fs::read_to_string(p).unwrap();

    // Killed after the commit mark: the new stream.bvh is in OUT, the new stream.jsonl not yet.
    let out = std::env::temp_dir().join(format!("tedi-sim-killed-after-commit-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let stage = out.join(format!("{STAGE_PREFIX}{dead}"));
    write(&stage.join("previous/stream.bvh"), "old bvh");
    write(&stage.join("previous/stream.jsonl"), "old jsonl");
    write(&stage.join("COMMIT"), "");
    write(&stage.join("stream.jsonl"), "new jsonl");
    write(&out.join("stream.bvh"), "new bvh");
    assert_eq!(remove_stale_stages(&out), vec![stage.clone()]);
    assert_eq!((read(out.join("stream.bvh")), read(out.join("stream.jsonl"))), ("new bvh".into(), "new jsonl".into()));
    assert!(!stage.exists());
    let _ = std::fs::remove_dir_all(&out);

    // Killed before it: stream.bvh already aside, stream.jsonl still the old one in OUT.
    let out = std::env::temp_dir().join(format!("tedi-sim-killed-before-commit-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let stage = out.join(format!("{STAGE_PREFIX}{dead}"));
    write(&stage.join("previous/stream.bvh"), "old bvh");
    write(&stage.join("stream.bvh"), "new bvh");
    write(&stage.join("stream.jsonl"), "new jsonl");
    write(&out.join("stream.jsonl"), "old jsonl");
    assert_eq!(remove_stale_stages(&out), vec![stage.clone()]);
    assert_eq!((read(out.join("stream.bvh")), read(out.join("stream.jsonl"))), ("old bvh".into(), "old jsonl".into()));
    assert!(!stage.exists());

    // And a real run over that folder replaces both, leaving nothing aside.
    let r = run(
        &StreamOptions { out: out.clone(), frames: 6, progress: false, pictures: false, ..Default::default() },
        &AtomicBool::new(false),
    )
    .unwrap();
    assert!(read(out.join("stream.jsonl")).lines().count() == 6 && r.files.iter().all(|f| f.exists()));
    let left: Vec<_> = std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(left.iter().all(|n| !n.to_string_lossy().starts_with(STAGE_PREFIX)), "{left:?}");
    let _ = std::fs::remove_dir_all(&out);
}
