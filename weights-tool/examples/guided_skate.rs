//! Which levels make the stream's planted feet slide (research/skating/README.md, "the last pass makes it"):
//! every validation clip streamed as its own guide (paper Algorithm 1), with the guide kept out
//! of the P blocks nearest emission. Those P levels are then the network's own work on top of
//! real motion noised to level l_(P+1) (P = 0: one pass over the clip noised to level 1 gives
//! each emitted frame); P = all slots is the free-running stream from the clip's first window.
//!
//! Skating and contact fraction are the eval report's, against the clip's own over the same
//! frames. The first table reads the labels from the emitted frames. The second scores the
//! emitted motion where the clip is labelled in contact, so that a change of labels and a
//! change of foot motion can be told apart; its last column scores the clip noised to level 1
//! itself (`x_1 / sqrt(ab_1)`), what passing the network's input through would emit. The third
//! splits P = 0's figure between the two parts of a frame the decode reads: the network's
//! rotations under the clip's root channels, and the clip's rotations under the network's root
//! channels.
//!
//!   cargo run --release -p tedi-weights --example guided_skate -- MODEL_DIR [SEED] [FRAMES] [train]
//!
//! The schedule is the model's H=8 56x1 (index 1); the clips are the validation clips of
//! data/cmu-dance.tedids, or with `train` its first five training clips (seen in training).
use anyhow::{bail, Context, Result};
use std::path::Path;
use tedi_motion::dataset::{Dataset, Split};
use tedi_weights::bundle::Bundle;
use tedi_weights::eval::{motion_stats, Decoded};
use tedi_weights::sampler::{Guide, Sampler};

const PROTECT: [usize; 9] = [0, 1, 2, 4, 8, 16, 24, 32, 56];
/// Angular velocity, x and z displacement, height.
const ROOT_CHANNELS: usize = 4;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(model) = args.first() else { bail!("usage: guided_skate MODEL_DIR [SEED] [FRAMES] [train|val]") };
    let seed: u64 = args.get(1).map_or(Ok(1), |s| s.parse()).context("SEED must be a whole number")?;
    let max_frames: usize = args.get(2).map_or(Ok(1000), |s| s.parse()).context("FRAMES must be a whole number")?;
    let split = match args.get(3).map(String::as_str) {
        None | Some("val") => Split::Val,
        Some("train") => Split::Train,
        Some(other) => bail!("the fourth argument is `train` or `val`, got '{other}'"),
    };
    let b = Bundle::load(Path::new(model))?;
    let layout = *b.config.inference.get(1).context("the model has no schedule 1")?;
    let ds = Dataset::load(Path::new("data/cmu-dance.tedids")).map_err(|e| anyhow::anyhow!(e.0))?;
    let (skel, c, k, h, fps) = (&b.meta.skeleton, b.meta.channels, layout.frames(), layout.history, b.meta.fps);
    println!("schedule {layout:?}; skating x the clip's own over the same frames (contact fraction)");
    let mut header = format!("{:<24}", "clip (frames)");
    for p in PROTECT {
        let level = layout.levels(b.config.diffusion.levels)[h + p.min(layout.slots - 1)];
        header.push_str(&format!(" {:>13}", format!("P={p} l={level}")));
    }
    println!("{header}");
    let mut sums = vec![0.0; PROTECT.len()];
    let mut swapped_sums = vec![0.0; PROTECT.len()];
    let mut swapped_rows = Vec::new();
    let mut input_sum = 0.0;
    let (mut split_rows, mut split_sums) = (Vec::new(), [0.0; 2]);
    let labels = tedi_motion::features::layout(skel).contact_labels();
    let mut clips = 0;
    // Long enough to score 200 frames after the primer.
    for clip in ds.header.clips.iter().filter(|c| c.split == split && c.frames >= k + 200).take(5) {
        let raw = ds.clip_features(clip);
        let n = (raw.len() / c).saturating_sub(k).min(max_frames);
        let mut norm = raw.to_vec();
        b.meta.normalization.normalize(&mut norm);
        // Output frame i is the clip's frame h + i (the primer's first noisy frame is h).
        let truth = &raw[h * c..(h + n) * c];
        let truth_stats = motion_stats(skel, truth, &Decoded::new(skel, truth, fps), fps);
        // Skating of raw features against the clip's own, and their contact fraction.
        let against_clip = |motion: &[f32]| {
            let st = motion_stats(skel, motion, &Decoded::new(skel, motion, fps), fps);
            (st.skating_mps / truth_stats.skating_mps.max(1e-9), st.contact_fraction)
        };
        print!("{:<24}", format!("{} ({n})", clip.name));
        let mut swapped_row = format!("{:<24}", format!("{} ({n})", clip.name));
        for (at, &p) in PROTECT.iter().enumerate() {
            let mut s = Sampler::new(&b.model, &b.config, layout, c, &norm[..k * c], seed)?;
            s.guides = vec![Guide { at: 0, frames: norm[h * c..].to_vec() }];
            s.protect = p;
            s.apply_controls();
            let mut out = s.run(n);
            b.meta.normalization.denormalize(&mut out);
            let (ratio, contact_fraction) = against_clip(&out);
            sums[at] += ratio;
            print!(" {:>13}", format!("{ratio:.2} ({contact_fraction:.2})"));
            // Unguided, the stream is not the clip: its labels would score other motion.
            if p >= layout.slots {
                swapped_row.push_str(&format!(" {:>13}", "-"));
                continue;
            }
            let mut relabelled = out.clone();
            for t in 0..n {
                relabelled[t * c + labels..(t + 1) * c].copy_from_slice(&truth[t * c + labels..(t + 1) * c]);
            }
            let (sw_ratio, _) = against_clip(&relabelled);
            swapped_sums[at] += sw_ratio;
            swapped_row.push_str(&format!(" {:>13}", format!("{sw_ratio:.2}")));
            if p == 0 {
                // The decode reads only the root channels and the rotations: take one of the two
                // from the clip to see which of the network's carries the slide.
                let mut clip_root = relabelled.clone();
                let mut clip_rotations = truth.to_vec();
                for t in 0..n {
                    clip_root[t * c..t * c + ROOT_CHANNELS].copy_from_slice(&truth[t * c..t * c + ROOT_CHANNELS]);
                    clip_rotations[t * c..t * c + ROOT_CHANNELS]
                        .copy_from_slice(&relabelled[t * c..t * c + ROOT_CHANNELS]);
                }
                let (rot, root) = (against_clip(&clip_root).0, against_clip(&clip_rotations).0);
                split_sums[0] += rot;
                split_sums[1] += root;
                split_rows.push(format!(
                    "{:<24} {:>13} {:>13}",
                    format!("{} ({n})", clip.name),
                    format!("{rot:.2}"),
                    format!("{root:.2}")
                ));
            }
        }
        // The clip noised to level 1 and scaled back: the network's input passed through.
        let schedule =
            tedi_weights::diffusion::Schedule::cosine(b.config.diffusion.levels, b.config.diffusion.cosine_s);
        let ab = schedule.alpha_bar[layout.levels(b.config.diffusion.levels)[h]];
        let spread = ((1.0 - ab) / ab).sqrt() as f32;
        let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(seed);
        let mut noisy = norm[h * c..(h + n) * c].to_vec();
        for v in noisy.iter_mut() {
            *v += spread * rand::Rng::sample::<f32, _>(&mut rng, rand_distr::StandardNormal);
        }
        b.meta.normalization.denormalize(&mut noisy);
        for t in 0..n {
            noisy[t * c + labels..(t + 1) * c].copy_from_slice(&truth[t * c + labels..(t + 1) * c]);
        }
        let (input_ratio, _) = against_clip(&noisy);
        input_sum += input_ratio;
        swapped_row.push_str(&format!(" {:>13}", format!("{input_ratio:.2}")));
        swapped_rows.push(swapped_row);
        println!("   clip's own: {:.3} m/s ({:.2})", truth_stats.skating_mps, truth_stats.contact_fraction);
        clips += 1;
    }
    print!("{:<24}", "mean ratio");
    for s in sums {
        print!(" {:>13}", format!("{:.2}", s / clips.max(1) as f64));
    }
    println!();
    println!("the same streams scored with the clip's contact labels (skating x the clip's own):");
    println!("{header} {:>13}", "input at l=1");
    for row in swapped_rows {
        println!("{row}");
    }
    print!("{:<24}", "mean ratio");
    for (s, &p) in swapped_sums.iter().zip(&PROTECT) {
        let mean = if p >= layout.slots { "-".to_string() } else { format!("{:.2}", s / clips.max(1) as f64) };
        print!(" {:>13}", mean);
    }
    println!(" {:>13}", format!("{:.2}", input_sum / clips.max(1) as f64));
    println!("P = 0 with the clip's labels, one part of the decode from the clip (skating x the clip's own):");
    println!("{:<24} {:>13} {:>13}", "clip (frames)", "net rotations", "net root");
    for row in split_rows {
        println!("{row}");
    }
    let mean = |v: f64| format!("{:.2}", v / clips.max(1) as f64);
    println!("{:<24} {:>13} {:>13}", "mean ratio", mean(split_sums[0]), mean(split_sums[1]));
    Ok(())
}
