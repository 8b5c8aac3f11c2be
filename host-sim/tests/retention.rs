//! Retention of rotated segments: an endless run with `--max-file-frames` keeps only the
//! newest `--keep-files` segments, or as many as fit in `--keep-bytes`, deleting the oldest.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use tedi_sim::stream::{run, StreamOptions};

fn segments(out: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(out)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with("stream-"))
        .collect();
    v.sort();
    v
}

fn opts(out: &Path) -> StreamOptions {
    StreamOptions {
        out: out.to_path_buf(),
        frames: 120,
        max_file_frames: Some(10),
        progress: false,
        pictures: false,
        ..Default::default()
    }
}

#[test]
fn the_newest_segments_are_kept_by_count_or_by_bytes() {
    let out = std::env::temp_dir().join(format!("tedi-sim-retention-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let r = run(&StreamOptions { keep_files: Some(3), ..opts(&out) }, &AtomicBool::new(false)).unwrap();
    assert_eq!(r.frames, 120);
    let kept = segments(&out);
    let want: Vec<String> =
        (9..12).flat_map(|i| [format!("stream-{i:06}.bvh"), format!("stream-{i:06}.jsonl")]).collect();
    assert_eq!(kept, want, "the newest three of twelve segments");
    assert_eq!(
        r.files.iter().filter(|f| f.to_string_lossy().contains("stream-")).count(),
        6,
        "the report lists what is kept"
    );
    let one: u64 =
        ["bvh", "jsonl"].iter().map(|x| std::fs::metadata(out.join(format!("stream-000011.{x}"))).unwrap().len()).sum();
    std::fs::remove_dir_all(&out).unwrap();
    // By bytes: room for two and a half segments keeps two.
    run(&StreamOptions { keep_bytes: Some(one * 5 / 2), ..opts(&out) }, &AtomicBool::new(false)).unwrap();
    assert_eq!(segments(&out).len(), 4, "{:?}", segments(&out));
    assert!(out.join("stream-000011.bvh").exists() && out.join("stream-000010.bvh").exists());
    std::fs::remove_dir_all(&out).unwrap();
    // Without rotation, or zero, refused before anything is written.
    for bad in [
        StreamOptions { keep_files: Some(3), max_file_frames: None, ..opts(&out) },
        StreamOptions { keep_files: Some(0), ..opts(&out) },
    ] {
        let e = format!("{:#}", run(&bad, &AtomicBool::new(false)).unwrap_err());
        assert!(e.contains("--keep-files"), "{e}");
        assert!(!out.join("stream-000000.bvh").exists());
    }
    let _ = std::fs::remove_dir_all(&out);
}
