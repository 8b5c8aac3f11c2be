//! Where a stream's planted feet move (research/skating/README.md, "the slide is drift"): for every
//! contact joint labelled planted in two consecutive frames, its horizontal world speed by
//! three routes through the features, which agree exactly on real motion:
//! (a) the decode (rotations + root channels, what the metrics and BVH files use),
//! (b) the joint-velocity channels V, (c) the root displacement plus the change of the
//! root-space position P. Then the distribution of (a) and the mean label per speed band.
//!
//!   cargo run --release -p tedi-weights --example skate_diag -- MODEL_DIR [SEED] [FRAMES]
//!
//! MODEL_DIR is a model folder (models/default); the stream is its H=8 56x1 schedule from the
//! indian_08 primer, as in the eval report; the data rows are the validation clips of
//! data/cmu-dance.tedids.
use anyhow::{bail, Context, Result};
use std::path::Path;
use tedi_core::FeatureLayout;
use tedi_motion::dataset::{Dataset, Split};
use tedi_motion::features;
use tedi_motion::skeleton::{Skeleton, MODEL_FPS};
use tedi_weights::bundle::Bundle;
use tedi_weights::report::rollout;

const BANDS: [f64; 5] = [0.1, 0.25, 0.5, 1.0, f64::INFINITY];

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(model) = args.first() else { bail!("usage: skate_diag MODEL_DIR [SEED] [FRAMES]") };
    let seed: u64 = args.get(1).map_or(Ok(1), |s| s.parse()).context("SEED must be a whole number")?;
    let frames: usize = args.get(2).map_or(Ok(1500), |s| s.parse()).context("FRAMES must be a whole number")?;
    let b = Bundle::load(Path::new(model))?;
    let skel = &b.meta.skeleton;
    let l = features::layout(skel);
    let primer = b.primer("indian_08")?;
    let raw = rollout(&b, &primer, 1, seed, frames, Vec::new(), None)?;
    println!("route speeds m/s: decode, V channels, root + dP | share of planted pairs per band <0.1 <0.25 <0.5 <1 >=1 m/s | mean label per band");
    report(&format!("{model} seed {seed}"), skel, &raw, l);
    let ds = Dataset::load(Path::new("data/cmu-dance.tedids")).map_err(|e| anyhow::anyhow!(e.0))?;
    for clip in ds.header.clips.iter().filter(|c| c.split == Split::Val) {
        report(&clip.name, skel, ds.clip_features(clip), l);
    }
    Ok(())
}

fn report(what: &str, skel: &Skeleton, raw: &[f32], l: FeatureLayout) {
    let c = l.channels();
    let n = raw.len() / c;
    let motion = features::decode(skel, raw, MODEL_FPS, Default::default());
    let planted = features::contact_flags(l, raw);
    let joints: Vec<usize> = skel.contacts.iter().map(|c| c.joint).collect();
    let pos: Vec<Vec<_>> = (0..n)
        .map(|t| {
            let pose = skel.forward_kinematics(&motion, t);
            joints.iter().map(|&j| pose.positions[j]).collect()
        })
        .collect();
    let (mut decode, mut vel, mut disp, mut pairs) = (0.0, 0.0, 0.0, 0usize);
    let (mut count, mut label) = ([0f64; 5], [0f64; 5]);
    for t in 1..n {
        let (row, prev) = (&raw[t * c..(t + 1) * c], &raw[(t - 1) * c..t * c]);
        for (k, &j) in joints.iter().enumerate() {
            if !(planted[t][k] && planted[t - 1][k]) {
                continue;
            }
            let d = pos[t][k] - pos[t - 1][k];
            let speed = d.x.hypot(d.z) * MODEL_FPS;
            decode += speed;
            let band = BANDS.iter().position(|&e| speed < e).unwrap_or(4);
            count[band] += 1.0;
            label[band] += row[l.contact_labels() + k] as f64;
            let v = |ch: usize| row[l.velocities() + 3 * j + ch] as f64;
            vel += v(0).hypot(v(2)) * MODEL_FPS;
            // P(t-1) is in the heading frame of t-1; turned by the heading change w into t's.
            let p = |r: &[f32], ch: usize| r[l.positions() + 3 * j + ch] as f64;
            let (s, co) = (row[0] as f64).sin_cos();
            let (px, pz) = (co * p(prev, 0) - s * p(prev, 2), s * p(prev, 0) + co * p(prev, 2));
            disp += (row[1] as f64 + p(row, 0) - px).hypot(row[2] as f64 + p(row, 2) - pz) * MODEL_FPS;
            pairs += 1;
        }
    }
    let m = pairs.max(1) as f64;
    let share: Vec<String> = count.iter().map(|h| format!("{:.0}%", 100.0 * h / m)).collect();
    let mean_label: Vec<String> = label.iter().zip(&count).map(|(s, h)| format!("{:.2}", s / h.max(1.0))).collect();
    println!(
        "{what}: {pairs} pairs: {:.3} {:.3} {:.3} | {} | {}",
        decode / m,
        vel / m,
        disp / m,
        share.join(" "),
        mean_label.join(" ")
    );
}
