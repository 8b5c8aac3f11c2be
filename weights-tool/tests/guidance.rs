//! Guided generation and trajectory control pull the float sampler's motion (paper §4.2).

use std::path::PathBuf;
use tedi_motion::features;
use tedi_weights::bundle::Bundle;
use tedi_weights::report::{controls, rollout, SampleRequest};

fn model_dir() -> PathBuf {
    std::env::var_os("TEDI_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/default"))
}

/// Mean root-space joint distance (m) between generated frames `at..at+n` and guide frames.
fn pose_distance(b: &Bundle, raw: &[f32], guide: &[f32], at: usize, n: usize) -> f64 {
    let l = features::layout(&b.meta.skeleton);
    let c = l.channels();
    let mut sum = 0.0;
    for t in 0..n {
        for j in 0..l.joints {
            let d: f64 = (0..3)
                .map(|a| {
                    let k = l.positions() + 3 * j + a;
                    (raw[(at + t) * c + k] - guide[t * c + k]) as f64
                })
                .map(|x| x * x)
                .sum::<f64>()
                .sqrt();
            sum += d;
        }
    }
    sum / (n * l.joints) as f64
}

#[test]
fn a_guide_appears_at_its_frame_number() {
    let b = Bundle::load(&model_dir()).unwrap();
    let names = b.primer_names();
    let primer = b.primer(&names[0]).unwrap();
    let guide_path = b.dir.join("primers").join(format!("{}.bvh", names[1]));
    let (at, n) = (200, 60);
    let req = |guides: Vec<String>| SampleRequest {
        frames: 300,
        seed: 5,
        primer: None,
        schedule: Some(0),
        guides,
        trajectory: None,
        root_lock: true,
        style: None,
    };
    let (guides, _) = controls(&b, &req(vec![format!("{}@{at}", guide_path.display())])).unwrap();
    let mut guide_raw = guides[0].frames.clone();
    b.meta.normalization.denormalize(&mut guide_raw);
    let free = rollout(&b, &primer, 0, 5, 300, Vec::new(), None).unwrap();
    let guided = rollout(&b, &primer, 0, 5, 300, guides, None).unwrap();
    let d_free = pose_distance(&b, &free, &guide_raw, at, n);
    let d_guided = pose_distance(&b, &guided, &guide_raw, at, n);
    println!(
        "mean joint distance to the guide over frames {at}..{}: free {d_free:.3} m, guided {d_guided:.3} m",
        at + n
    );
    assert!(d_guided < 0.5 * d_free, "guided {d_guided} vs free {d_free}");
    assert!(d_guided < 0.08, "guided motion within 8 cm of the guide on average: {d_guided}");
}

#[test]
fn a_trajectory_pulls_the_root() {
    let b = Bundle::load(&model_dir()).unwrap();
    let primer = b.primer(&b.primer_names()[0]).unwrap();
    // A gentle straight walk at 0.5 m/s from frame 100 for 200 frames.
    let dir = std::env::temp_dir().join(format!("tedi-traj-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("path.csv");
    let text: String = (0..200).map(|t| format!("0,{}\n", t as f64 * 0.5 / 30.0)).collect();
    std::fs::write(&csv, text).unwrap();
    let req = SampleRequest {
        frames: 320,
        seed: 2,
        primer: None,
        schedule: Some(0),
        guides: Vec::new(),
        trajectory: Some(format!("{}@100", csv.display())),
        root_lock: true,
        style: None,
    };
    let (_, traj) = controls(&b, &req).unwrap();
    let raw = rollout(&b, &primer, 0, 2, 320, Vec::new(), traj).unwrap();
    let free = rollout(&b, &primer, 0, 2, 320, Vec::new(), None).unwrap();
    let c = b.meta.channels;
    // Net displacement from frame 100 to 300 in the heading frame of frame 100, from the root
    // channels (theta += w, p += Ry(theta) d).
    let displacement = |r: &[f32]| -> (f64, f64) {
        let (mut th, mut x, mut z) = (0.0f64, 0.0f64, 0.0f64);
        let mut at100 = (0.0, 0.0, 0.0);
        for t in 1..=300 {
            th += r[t * c] as f64;
            let (dx, dz) = (r[t * c + 1] as f64, r[t * c + 2] as f64);
            x += th.cos() * dx + th.sin() * dz;
            z += -th.sin() * dx + th.cos() * dz;
            if t == 100 {
                at100 = (th, x, z);
            }
        }
        let (th0, x0, z0) = at100;
        let (ex, ez) = (x - x0, z - z0);
        (th0.cos() * ex - th0.sin() * ez, th0.sin() * ex + th0.cos() * ez)
    };
    let target = 200.0 * 0.5 / 30.0;
    let mean_ch = |r: &[f32], ch: usize| (101..=300).map(|t| r[t * c + ch] as f64).sum::<f64>() / 200.0;
    println!(
        "mean root channels over frames 101..300 (w, dx, dz): with trajectory ({:.4}, {:.4}, {:.4}), free ({:.4}, {:.4}, {:.4})",
        mean_ch(&raw, 0), mean_ch(&raw, 1), mean_ch(&raw, 2), mean_ch(&free, 0), mean_ch(&free, 1), mean_ch(&free, 2)
    );
    let (tx, tz) = displacement(&raw);
    let (fx, fz) = displacement(&free);
    println!("net displacement frames 100..300 in the frame-100 heading frame: with trajectory ({tx:.2}, {tz:.2}) m, free ({fx:.2}, {fz:.2}) m, target (0, {target:.2}) m");
    let _ = std::fs::remove_dir_all(&dir);
    // The root takes the trajectory exactly in emitted frames (f32 round-off only); the free
    // stream goes elsewhere.
    assert!(fx.hypot(fz - target) > 0.25 * target, "free motion happened to follow the path");
    assert!(tx.hypot(tz - target) < 0.01 * target, "ended at ({tx}, {tz}), target (0, {target})");
}
