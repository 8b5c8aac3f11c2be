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
