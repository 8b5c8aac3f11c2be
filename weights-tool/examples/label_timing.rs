//! Whether a stream's contact labels sit where its feet stand (research/skating/README.md,
//! "the labels pick out low feet"): the label-based skating figure with the labels shifted by -3..3 frames against
//! the positions, the share of labelled (frame, point) pairs whose point is within 3 cm of the
//! frame's lowest contact point, and the share whose point moves under 0.1 m/s; the same for the
//! validation clips with their own labels.
//!
//!   cargo run --release -p tedi-weights --example label_timing -- MODEL_DIR [SEED] [FRAMES]
//!
//! The stream is the eval's: the model's default schedule from its first bundled primer.
use anyhow::{bail, Context, Result};
use std::path::Path;
use tedi_motion::dataset::{Dataset, Split};
use tedi_motion::features;
use tedi_weights::bundle::Bundle;
use tedi_weights::eval::{horizontal, world_positions, Decoded};
use tedi_weights::report::rollout;

const SHIFTS: [i64; 7] = [-3, -2, -1, 0, 1, 2, 3];
/// Height above the frame's lowest contact point within which a point counts as on the ground.
const NEAR_LOWEST_M: f64 = 0.03;
/// Speed under which a labelled point counts as at rest.
const AT_REST_MPS: f64 = 0.1;

/// Per shift: summed horizontal speed and count of labelled pairs; then near-lowest and at-rest
/// counts of the unshifted labelled pairs.
#[derive(Default)]
struct Tally {
    speed: [f64; SHIFTS.len()],
    labelled: [usize; SHIFTS.len()],
    near_lowest: usize,
    at_rest: usize,
}

impl Tally {
    fn add(&mut self, skel: &tedi_motion::Skeleton, raw: &[f32], fps: f64) {
        let decoded = Decoded::new(skel, raw, fps);
        let (_, pts) = world_positions(skel, &decoded.motion);
        let planted = features::contact_flags(features::layout(skel), raw);
        let n = pts.len() as i64;
        for t in 1..n {
            let (now, before) = (&pts[t as usize], &pts[t as usize - 1]);
            let lowest = now.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
            for k in 0..now.len() {
                let speed = horizontal(now[k] - before[k]) * fps;
                for (i, s) in SHIFTS.iter().enumerate() {
                    let u = t + s;
                    if (0..n).contains(&u) && planted[u as usize][k] {
                        self.speed[i] += speed;
                        self.labelled[i] += 1;
                    }
                }
                if planted[t as usize][k] {
                    self.near_lowest += usize::from(now[k].y - lowest <= NEAR_LOWEST_M);
                    self.at_rest += usize::from(speed < AT_REST_MPS);
                }
            }
        }
    }

    fn skating(&self, i: usize) -> f64 {
        self.speed[i] / self.labelled[i].max(1) as f64
    }

    fn row(&self, name: &str, data: &Tally) {
        let zero = SHIFTS.iter().position(|&s| s == 0).unwrap_or(0);
        let cells: Vec<String> =
            (0..SHIFTS.len()).map(|i| format!("{:.2}", self.skating(i) / data.skating(zero).max(1e-12))).collect();
        let of_labelled = |x: usize| x as f64 / self.labelled[zero].max(1) as f64;
        println!(
            "| {name} | {} | {:.2} | {:.2} |",
            cells.join(" | "),
            of_labelled(self.near_lowest),
            of_labelled(self.at_rest)
        );
    }
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(model) = args.first() else { bail!("usage: label_timing MODEL_DIR [SEED] [FRAMES]") };
    let seed: u64 = args.get(1).map_or(Ok(1), |s| s.parse()).context("SEED must be a whole number")?;
    let frames: usize = args.get(2).map_or(Ok(2000), |s| s.parse()).context("FRAMES must be a whole number")?;
    let b = Bundle::load(Path::new(model))?;
    let ds = Dataset::load(Path::new("data/cmu-dance.tedids")).map_err(|e| anyhow::anyhow!(e.0))?;
    let (skel, fps) = (&b.meta.skeleton, b.meta.fps);
    let mut data = Tally::default();
    for clip in ds.header.clips.iter().filter(|c| c.split == Split::Val) {
        data.add(skel, ds.clip_features(clip), fps);
    }
    let primer_name = b.primer_names().first().cloned().context("no primers bundled")?;
    let raw = rollout(&b, &b.primer(&primer_name)?, b.meta.default_schedule, seed, frames, Vec::new(), None)?;
    let mut stream = Tally::default();
    stream.add(skel, &raw, fps);
    let shifts: Vec<String> = SHIFTS.iter().map(|s| format!("labels {s:+}")).collect();
    println!(
        "label-based skating x the data's (labels of frame t + shift scored at frame t); shares of labelled pairs"
    );
    println!("| | {} | within {NEAR_LOWEST_M} m of the lowest point | under {AT_REST_MPS} m/s |", shifts.join(" | "));
    println!("|---|{}---|---|", "---|".repeat(SHIFTS.len()));
    data.row("validation clips", &data);
    stream.row(&format!("{model}, seed {seed}, {frames} frames"), &data);
    Ok(())
}
