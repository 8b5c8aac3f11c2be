//! Tests over the full motion-capture sets in `../shared/data`. Each one prints why it skips
//! when the sets are absent (a fresh clone outside this workplace).

use tedi_motion::bvh::Bvh;
use tedi_motion::dataset::{self, PreparedClip, Split};
use tedi_motion::{load_clip, roundtrip};
use tedi_tests::shared_data;

#[test]
fn every_shared_bvh_parses_and_loads() {
    let Some(dir) = shared_data("every_shared_bvh_parses_and_loads") else {
        return;
    };
    let files = dataset::find_bvh_files(&dir).unwrap();
    assert!(files.len() >= 200, "expected the three sets, found {} files", files.len());
    let mut frames = 0usize;
    for (name, path) in &files {
        let text = std::fs::read_to_string(path).unwrap();
        let bvh = Bvh::parse(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
        frames += bvh.num_frames;
        let clip = load_clip(path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(clip.motion.fps, 30.0, "{name}");
    }
    println!("{} files, {frames} source frames parsed", files.len());
}

fn round_trip_set(dir: &std::path::Path, every: usize) -> (usize, f64, f64) {
    let files = dataset::find_bvh_files(dir).unwrap();
    let (mut n, mut sum, mut count, mut max) = (0usize, 0.0, 0usize, 0.0f64);
    for (name, path) in files.iter().step_by(every) {
        let clip = load_clip(path).unwrap();
        let (r, _) = roundtrip::round_trip(&clip).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(r.mean_m < 1e-3 && r.max_m < 1e-3, "{name}: mean {} max {}", r.mean_m, r.max_m);
        sum += r.mean_m * (r.frames * r.joints) as f64;
        count += r.frames * r.joints;
        max = max.max(r.max_m);
        n += 1;
    }
    (n, sum / count.max(1) as f64, max)
}

#[test]
fn round_trip_below_a_millimetre_on_the_shared_sets() {
    let Some(dir) = shared_data("round_trip_below_a_millimetre_on_the_shared_sets") else {
        return;
    };
    for (set, every) in [("cmu-hahne", 1), ("cmu-dance", 4), ("bandai-namco-1/data", 10)] {
        let (n, mean, max) = round_trip_set(&dir.join(set), every);
        println!("{set}: {n} clips, mean {mean:.3e} m, max {max:.3e} m");
        assert!(n >= 3);
    }
}

#[test]
fn bandai_walks_forward_along_the_heading() {
    let Some(dir) = shared_data("bandai_walks_forward_along_the_heading") else {
        return;
    };
    let clip = load_clip(&dir.join("bandai-namco-1/data/dataset-1_walk_normal_001.bvh")).unwrap();
    let (x, z) = roundtrip::mean_root_displacement(&clip);
    assert!(z * 30.0 > 0.5 && x.abs() < 0.2 * z, "x {x} z {z}");
    let back = load_clip(&dir.join("bandai-namco-1/data/dataset-1_walk-back_normal_001.bvh")).unwrap();
    let (_, zb) = roundtrip::mean_root_displacement(&back);
    assert!(zb * 30.0 < -0.3, "walking backwards: z {zb}");
}

#[test]
fn cmu_dance_split_keeps_partners_together() {
    let Some(dir) = shared_data("cmu_dance_split_keeps_partners_together") else {
        return;
    };
    let dir = dir.join("cmu-dance");
    let files = dataset::find_bvh_files(&dir).unwrap();
    let clips: Vec<PreparedClip> = files
        .iter()
        .map(|(name, path)| {
            let c = load_clip(path).unwrap();
            PreparedClip { name: name.clone(), skeleton: c.skeleton, motion: c.motion }
        })
        .collect();
    let ds = dataset::build(clips, 0.1, 30).unwrap();
    let split_of = |n: &str| ds.header.clips.iter().find(|c| c.name == n).map(|c| c.split);
    for k in 1..=15 {
        let (a, b) = (format!("salsa/{k:02}.bvh"), format!("salsa/{:02}.bvh", k + 15));
        if let (Some(sa), Some(sb)) = (split_of(&a), split_of(&b)) {
            assert_eq!(sa, sb, "{a} and {b} are partners");
        }
    }
    let (_, vf) = ds.split_counts(Split::Val);
    let total = ds.data.len() / ds.header.channels;
    let frac = vf as f64 / total as f64;
    println!("validation fraction {frac:.3}");
    assert!((0.08..0.25).contains(&frac), "validation fraction {frac}");
    // Every sub-folder is represented in validation.
    for folder in ["salsa/", "martial/", "indian/"] {
        assert!(ds.header.clips.iter().any(|c| c.split == Split::Val && c.name.starts_with(folder)), "{folder}");
    }
    assert_eq!(ds.header.skipped.len(), 1, "standard.bvh (the rest pose) is too short");
}
