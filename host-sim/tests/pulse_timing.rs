//! The servo ticks in time: after the soft start (home held for a second) the first frame
//! reaches the servos at the next tick and every frame after it plays, and over the first 5 s
//! at 50 Hz the ticks keep their spacing (`pulses.csv`'s monotonic time column).

use std::sync::atomic::AtomicBool;
use tedi_sim::stream::{run, StreamOptions};

#[test]
fn the_first_frames_play_after_the_soft_start_and_the_ticks_keep_time() {
    let out = std::env::temp_dir().join(format!("tedi-sim-pulse-timing-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let frames = 240;
    let opts = StreamOptions {
        out: out.clone(),
        frames,
        servo: Some("sim".into()),
        realtime: true,
        pulse_log: true,
        progress: false,
        pictures: false,
        ..Default::default()
    };
    let r = run(&opts, &AtomicBool::new(false)).unwrap();
    let log = std::fs::read_to_string(out.join("pulses.csv")).unwrap();
    let mut lines = log.lines();
    assert!(lines.next().unwrap().starts_with("tick,time_us,home,"));
    let rows: Vec<(u64, bool)> = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[1].parse().unwrap(), f[2] == "1")
        })
        .collect();
    assert_eq!(rows.len() as u64, r.servo.as_ref().unwrap().ticks);
    // The soft start: ticks 0-49 home, tick 50 the stream's.
    assert!(rows[..50].iter().all(|&(_, h)| h) && !rows[50].1, "home flags {:?}", &rows[45..55]);
    // Every frame plays: 50 Hz ticks for 30 fps frames, less the three read ahead at the end.
    let streamed = rows.iter().filter(|&&(_, h)| !h).count();
    assert!(streamed >= (frames - 3) * 5 / 3 - 2, "{streamed} streamed ticks for {frames} frames");
    // Spacing over the first 5 s.
    let mut gaps: Vec<u64> = rows[..250].windows(2).map(|w| w[1].0 - w[0].0).collect();
    let worst = *gaps.iter().max().unwrap();
    gaps.sort();
    let median = gaps[gaps.len() / 2];
    println!("tick spacing over the first 5 s: median {median} us, largest {worst} us; {streamed} streamed ticks");
    assert!(median.abs_diff(20_000) <= 1_000, "median spacing {median} us");
    assert!(worst <= 40_000, "a gap of {worst} us");
    let _ = std::fs::remove_dir_all(&out);
}
