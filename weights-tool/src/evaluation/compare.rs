//! `tedi-weights compare`: every variant of the benchmarks on the same primer, seed, data and
//! metrics as `eval`: TEDi schedules (history H = 0 vs 8, frames per pass B = 1, 2, 4), the
//! ramp-only training ablation (paper Fig. 6), the quantised core, and the fixed-window
//! outpainting baseline with its seam jerk; plus running-variance, seam-jerk and latency plots.

use crate::bundle::Bundle;
use crate::eval::{self, Reference, Score};
use crate::outpaint::{Outpainter, SeamJerk};
use crate::plot::{line_plot, Series};
use crate::sampler::{Noise, Sampler};
use anyhow::{anyhow, Context, Result};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;
use tedi_core::blob::Model;
use tedi_core::stream::{Primer, Streamer};
use tedi_motion::dataset::Dataset;
use tedi_motion::features::{self, RootStart};
use tedi_motion::render::{filmstrip_png, FilmstripOptions, StripRow};

/// Also the command line of `tedi-weights compare`.
#[derive(clap::Args, Debug)]
pub struct CompareRequest {
    /// The default model (its primer, data normalisation and schedules).
    #[arg(long)]
    pub model: PathBuf,
    /// A model trained with `p_random: 0` (ramp-only levels).
    #[arg(long)]
    pub ramp_only: Option<PathBuf>,
    /// A model trained with `levels_per: window` (the outpainting baseline).
    #[arg(long)]
    pub window: Option<PathBuf>,
    /// The quantised default model.
    #[arg(long)]
    pub blob: Option<PathBuf>,
    #[arg(long)]
    pub dataset: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 5000)]
    pub frames: usize,
    #[arg(long, default_value_t = 4)]
    pub rollouts: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Only the variants whose name contains this text.
    #[arg(long)]
    pub only: Option<String>,
    /// Further rollouts per variant (seeds seed+1..=seed+N) counting how often it collapses
    /// (lowest 500-frame block < 0.1 of the data's running variance) or stays at 0.5 or above.
    #[arg(long, default_value_t = 0)]
    pub alive_seeds: usize,
    /// Frames per further rollout.
    #[arg(long, default_value_t = 2000)]
    pub alive_frames: usize,
    /// Rig JSON files: the quantised core's schedules also stream with rig-aware sampling
    /// (each rig's soft limits projected into every pass, as `tedi-sim stream` with that rig).
    #[arg(long)]
    pub rig: Vec<PathBuf>,
}

/// How many of a variant's rollouts kept their lowest 500-frame block after frame 500 at
/// `ALIVE_RATIO` of the data's running variance or above (the eval acceptance line), and how
/// many collapsed into a stance (below `COLLAPSED_RATIO`; collapsed rollouts sit near 0.03,
/// live ones above 0.2, and the data's own lowest block is 0.3).
#[derive(serde::Serialize)]
struct Alive {
    frames: usize,
    seeds: Vec<u64>,
    lowest_block_ratio: Vec<f64>,
    alive: usize,
    collapsed: usize,
}

const ALIVE_RATIO: f64 = 0.5;
const COLLAPSED_RATIO: f64 = 0.1;

impl Alive {
    fn median(&self) -> f64 {
        let mut v = self.lowest_block_ratio.clone();
        v.sort_by(f64::total_cmp);
        match v.len() {
            0 => f64::NAN,
            n if n % 2 == 1 => v[n / 2],
            n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
        }
    }
}

/// How a variant makes motion.
enum Source<'a> {
    /// `core_noise`: the fixed-point core's noise generator instead of the float sampler's,
    /// which separates the core's noise from its arithmetic.
    Float {
        bundle: &'a Bundle,
        schedule: usize,
        core_noise: bool,
    },
    Fixed {
        model: &'a Model<'a>,
        schedule: usize,
        /// Rig-aware sampling with these limits.
        limits: Option<Box<tedi_core::limits::JointLimits>>,
    },
    Outpaint {
        bundle: &'a Bundle,
        overlap: usize,
        steps: usize,
    },
}

struct Variant<'a> {
    name: String,
    source: Source<'a>,
    /// Network passes per emitted frame and conv MACs per pass.
    passes_per_frame: f64,
    conv_macs_per_pass: u64,
}

/// A rollout: raw (denormalised) features and the wall-clock second at which each frame
/// became available (from the first pass on).
struct Rollout {
    raw: Vec<f32>,
    ready: Vec<f64>,
}

fn generate(v: &Variant, norm_of: &Bundle, primer: &[f32], seed: u64, frames: usize) -> Result<Rollout> {
    let t0 = Instant::now();
    let mut ready = Vec::with_capacity(frames);
    let mut raw = Vec::new();
    match &v.source {
        Source::Float { bundle, schedule, core_noise } => {
            let layout = bundle.config.inference[*schedule];
            let noise = if *core_noise {
                Noise::Core(tedi_core::noise::Gaussian::new(seed))
            } else {
                Noise::Std(Box::new(<rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(seed)))
            };
            let mut s =
                Sampler::with_noise(&bundle.model, &bundle.config, layout, bundle.meta.channels, primer, noise)?;
            while ready.len() < frames {
                raw.extend(s.step());
                let t = t0.elapsed().as_secs_f64();
                ready.extend(std::iter::repeat_n(t, layout.block));
            }
        }
        Source::Fixed { model, schedule, limits } => {
            let (c, scale) = (model.dims.channels, (1u32 << model.dims.buffer_frac_bits) as f32);
            let q = crate::quantize::buffer_frames(primer, model.dims.buffer_frac_bits);
            let mut arena = vec![0i16; Streamer::arena_len(model)];
            let mut st = Streamer::new(model, *schedule, &mut arena, Primer::Frames(&q), seed)
                .map_err(|e| anyhow!("core streamer: {e}"))?;
            if let Some(l) = limits {
                st.set_limits((**l).clone());
            }
            let mut out = vec![0i16; st.block() * c];
            while ready.len() < frames {
                let n = st.step(&mut out).map_err(|e| anyhow!("core step: {e}"))?;
                raw.extend(out[..n * c].iter().map(|&x| x as f32 / scale));
                let t = t0.elapsed().as_secs_f64();
                ready.extend(std::iter::repeat_n(t, n));
            }
        }
        Source::Outpaint { bundle, overlap, steps } => {
            let mut o =
                Outpainter::new(&bundle.model, &bundle.config, bundle.meta.channels, primer, *overlap, *steps, seed)?;
            while ready.len() < frames {
                raw.extend(o.next_window());
                let t = t0.elapsed().as_secs_f64();
                ready.extend(std::iter::repeat_n(t, o.new_frames()));
            }
        }
    }
    let c = norm_of.meta.channels;
    raw.truncate(frames * c);
    ready.truncate(frames);
    if raw.iter().any(|v| !v.is_finite()) {
        return Err(anyhow!("{}: non-finite values", v.name));
    }
    norm_of.meta.normalization.denormalize(&mut raw);
    Ok(Rollout { raw, ready })
}

#[derive(serde::Serialize)]
struct VariantReport {
    name: String,
    passes_per_frame: f64,
    conv_macs_per_frame: f64,
    #[serde(flatten)]
    score: Score,
    seam_jerk: SeamJerk,
    /// Longest wait between two consecutive frames, and the mean, in milliseconds.
    max_frame_gap_ms: f64,
    mean_frame_gap_ms: f64,
    /// With `--alive-seeds`: the main rollout and the further ones.
    alive: Option<Alive>,
}

pub fn compare(req: &CompareRequest) -> Result<()> {
    // Two full 500-frame blocks of 50-frame windows: the lowest block after frame 500 exists.
    let min_frames = 1000 + eval::VARIANCE_WINDOW;
    if req.frames < min_frames || (req.alive_seeds > 0 && req.alive_frames < min_frames) {
        return Err(anyhow!("rollouts need at least {min_frames} frames for a 500-frame block after frame 500"));
    }
    if !req.rig.is_empty() && req.blob.is_none() {
        return Err(anyhow!("--rig streams the quantised core with a rig's limits: give --blob too"));
    }
    let base = Bundle::load(&req.model)?;
    let ramp = req.ramp_only.as_deref().map(Bundle::load).transpose()?;
    let window = req.window.as_deref().map(Bundle::load).transpose()?;
    let blob_bytes = match &req.blob {
        Some(p) => Some(std::fs::read(p).with_context(|| format!("reading {}", p.display()))?),
        None => None,
    };
    let blob = blob_bytes.as_deref().map(Model::parse).transpose().map_err(|e| anyhow!("blob: {e}"))?;
    for other in ramp.iter().chain(window.iter()) {
        if other.meta.normalization.mean != base.meta.normalization.mean || other.meta.channels != base.meta.channels {
            return Err(anyhow!("{} was not trained on the default model's data", other.dir.display()));
        }
    }
    let ds = Dataset::load(&req.dataset)?;
    let (skel, fps, c) = (&base.meta.skeleton, base.meta.fps, base.meta.channels);
    let reference = Reference::new(&ds, skel, fps);
    let primer_name = base.primer_names().first().cloned().ok_or_else(|| anyhow!("no primers"))?;
    let primer = base.primer(&primer_name)?;
    let pass = crate::bench::conv_macs_of(&base.config.model, c);
    let k = base.config.model.window;
    let levels = base.config.diffusion.levels;

    let mut variants = Vec::new();
    let schedule_name = |b: &Bundle, i: usize| b.config.inference[i].label();
    for (i, s) in base.config.inference.iter().enumerate() {
        let tag = if i == base.meta.default_schedule { " (default)" } else { "" };
        variants.push(Variant {
            name: format!("TEDi {}{tag}", schedule_name(&base, i)),
            source: Source::Float { bundle: &base, schedule: i, core_noise: false },
            passes_per_frame: 1.0 / s.block as f64,
            conv_macs_per_pass: pass,
        });
    }
    if let Some(r) = &ramp {
        for (i, s) in r.config.inference.iter().enumerate().filter(|(_, s)| s.block == 1) {
            variants.push(Variant {
                name: format!("ramp-only training, {}", schedule_name(r, i)),
                source: Source::Float { bundle: r, schedule: i, core_noise: false },
                passes_per_frame: 1.0 / s.block as f64,
                conv_macs_per_pass: pass,
            });
        }
    }
    if let Some(m) = &blob {
        let sch = crate::diffusion::Schedule::cosine(base.config.diffusion.levels, base.config.diffusion.cosine_s);
        let rigs = req
            .rig
            .iter()
            .map(|p| {
                let text = std::fs::read_to_string(p).with_context(|| format!("reading rig {}", p.display()))?;
                let name = p.file_stem().map_or_else(|| p.display().to_string(), |s| s.to_string_lossy().into_owned());
                Ok((name, text))
            })
            .collect::<Result<Vec<_>>>()?;
        for i in 0..m.dims.schedules {
            let s = m.schedule(i).map_err(|e| anyhow!("{e}"))?;
            let fi = base.config.inference.iter().position(|l| crate::quantize::blob_schedule_is(s, l, &sch));
            // The config schedule's label (with its eta) tells a blob schedule from its DDPM twin
            // of the same layout; a blob schedule no config schedule matches is named by layout.
            let label = fi.map_or_else(
                || format!("H={} {}x{}", s.history, s.slots, s.block),
                |fi| base.config.inference[fi].label(),
            );
            if let Some(fi) = fi {
                variants.push(Variant {
                    name: format!("float network, core noise, {label}"),
                    source: Source::Float { bundle: &base, schedule: fi, core_noise: true },
                    passes_per_frame: 1.0 / s.block as f64,
                    conv_macs_per_pass: pass,
                });
            }
            variants.push(Variant {
                name: format!("quantised core, {label}"),
                source: Source::Fixed { model: m, schedule: i, limits: None },
                passes_per_frame: 1.0 / s.block as f64,
                conv_macs_per_pass: pass,
            });
            for (name, text) in &rigs {
                let rig = tedi_core::rig::Rig::parse(text.as_bytes(), m).map_err(|e| anyhow!("rig {name}: {e}"))?;
                let limits = tedi_core::limits::JointLimits::from_rig(&rig, m, tedi_core::limits::DEFAULT_MARGIN);
                variants.push(Variant {
                    name: format!("quantised core, {label}, rig-aware ({name})"),
                    source: Source::Fixed { model: m, schedule: i, limits: Some(Box::new(limits)) },
                    passes_per_frame: 1.0 / s.block as f64,
                    conv_macs_per_pass: pass,
                });
            }
        }
    }
    if let Some(w) = &window {
        let overlap = k / 2;
        for steps in [levels, k - overlap] {
            variants.push(Variant {
                name: format!("outpainting, {steps} steps, {} new frames per window", k - overlap),
                source: Source::Outpaint { bundle: w, overlap, steps },
                passes_per_frame: steps as f64 / (k - overlap) as f64,
                conv_macs_per_pass: pass,
            });
        }
    }

    if let Some(only) = &req.only {
        variants.retain(|v| v.name.contains(only.as_str()));
    }
    std::fs::create_dir_all(&req.out)?;
    let mut reports = Vec::new();
    let mut readies = Vec::new();
    for v in &variants {
        let t0 = Instant::now();
        let long = generate(v, &base, &primer, req.seed, req.frames)?;
        let secs = t0.elapsed().as_secs_f64();
        let div: Vec<Vec<f32>> = (0..req.rollouts as u64)
            .map(|r| generate(v, &base, &primer, req.seed + 1000 + r, 400).map(|r| r.raw))
            .collect::<Result<_>>()?;
        let decoded = eval::Decoded::new(skel, &long.raw, fps);
        let score = eval::score(skel, &long.raw, &decoded, &div, &reference, fps, req.frames as f64 / secs);
        // frame_jerk index i is frame i + 1.
        let mut jerk = vec![0.0];
        jerk.extend(eval::frame_jerk(skel, &decoded, fps));
        let seam = SeamJerk::of(&jerk, k / 2);
        let gaps: Vec<f64> = long.ready.windows(2).map(|w| (w[1] - w[0]) * 1e3).collect();
        let max_gap = gaps.iter().copied().fold(long.ready.first().copied().unwrap_or(0.0) * 1e3, f64::max);
        let mean_gap = long.ready.last().copied().unwrap_or(0.0) * 1e3 / long.ready.len().max(1) as f64;
        let alive = (req.alive_seeds > 0)
            .then(|| -> Result<Alive> {
                let mut a = Alive {
                    frames: req.alive_frames,
                    seeds: Vec::new(),
                    lowest_block_ratio: Vec::new(),
                    alive: 0,
                    collapsed: 0,
                };
                for seed in req.seed + 1..=req.seed + req.alive_seeds as u64 {
                    let r = generate(v, &base, &primer, seed, req.alive_frames)?;
                    let ratio = eval::lowest_block_ratio(skel, &r.raw, &reference, fps);
                    a.alive += usize::from(ratio >= ALIVE_RATIO);
                    a.collapsed += usize::from(ratio < COLLAPSED_RATIO);
                    a.seeds.push(seed);
                    a.lowest_block_ratio.push(ratio);
                }
                Ok(a)
            })
            .transpose()?;
        let alive_text = alive
            .as_ref()
            .map(|a| {
                format!(
                    ", other seeds: {}/{} collapsed, {} >= {ALIVE_RATIO} (median {:.2})",
                    a.collapsed,
                    a.seeds.len(),
                    a.alive,
                    a.median()
                )
            })
            .unwrap_or_default();
        println!(
            "{}: lowest block {:.2}{alive_text}, skating {:.2}x (root locked {:.2}x), diversity {:.3} m, FD {:.2}, seam/elsewhere jerk {:.2}, {:.0} frames/s",
            v.name,
            score.min_500_block_ratio_to_data,
            score.skating_ratio_to_data,
            score.skating_locked_ratio_to_data,
            score.diversity_m,
            score.frechet,
            seam.mean_ratio(),
            score.frames_per_second
        );
        if v.name.starts_with("outpainting") || v.name.starts_with("ramp-only") {
            let n = (long.raw.len() / c).min(1000);
            let m = features::decode(skel, &long.raw[..n * c], fps, RootStart::default());
            let rows = [StripRow {
                skeleton: skel,
                motion: &m,
                contacts: Some(features::contact_flags(features::layout(skel), &long.raw[..n * c])),
            }];
            let file = format!("rollout_1000_{}.png", slug(&v.name));
            std::fs::write(
                req.out.join(file),
                filmstrip_png(&rows, &FilmstripOptions { panels: 10, follow: true, ..Default::default() })?,
            )?;
        }
        readies.push(long.ready);
        reports.push(VariantReport {
            name: v.name.clone(),
            passes_per_frame: v.passes_per_frame,
            conv_macs_per_frame: v.passes_per_frame * v.conv_macs_per_pass as f64,
            score,
            seam_jerk: seam,
            max_frame_gap_ms: max_gap,
            mean_frame_gap_ms: mean_gap,
            alive,
        });
    }
    write_outputs(req, &reports, &readies, &reference, &primer_name)
}

fn slug(name: &str) -> String {
    let s: String =
        name.chars().map(|ch| if ch.is_ascii_alphanumeric() { ch.to_ascii_lowercase() } else { '-' }).collect();
    s.split('-').filter(|p| !p.is_empty()).collect::<Vec<_>>().join("-")
}

const COLORS: [(u8, u8, u8); 10] = [
    (40, 90, 200),
    (200, 50, 40),
    (40, 150, 60),
    (150, 60, 170),
    (230, 140, 20),
    (0, 170, 190),
    (120, 120, 0),
    (240, 90, 170),
    (90, 60, 30),
    (130, 130, 130),
];

fn color_name(i: usize) -> &'static str {
    ["blue", "red", "green", "purple", "orange", "cyan", "olive", "pink", "brown", "grey"][i % 10]
}

fn write_outputs(
    req: &CompareRequest,
    reports: &[VariantReport],
    readies: &[Vec<f64>],
    reference: &Reference,
    primer: &str,
) -> Result<()> {
    let out = &req.out;
    let data = &reference.data;
    let json = serde_json::json!({
        "frames": req.frames, "rollouts_for_diversity": req.rollouts, "seed": req.seed, "primer": primer,
        "data": data, "variants": reports,
    });
    std::fs::write(out.join("report.json"), serde_json::to_string_pretty(&json)?)?;
    let plot = |name: &str, series: &[Series], ymax: f64| -> Result<()> {
        let png = line_plot(series, 1000, 360, ymax).ok_or_else(|| anyhow!("plot {name}"))?;
        std::fs::write(out.join(name), png)?;
        Ok(())
    };
    let mut rv: Vec<Series> = reports
        .iter()
        .enumerate()
        .map(|(i, r)| Series { values: &r.score.stats.running_variance, color: COLORS[i % 10], reference: false })
        .collect();
    let data_rv = vec![data.mean_running_variance];
    rv.push(Series { values: &data_rv, color: (0, 0, 0), reference: true });
    let rv_max = reports
        .iter()
        .flat_map(|r| r.score.stats.running_variance.iter().copied())
        .fold(data.mean_running_variance, f64::max)
        * 1.1;
    plot("running_variance.png", &rv, rv_max)?;
    let seam: Vec<Series> = reports
        .iter()
        .enumerate()
        .map(|(i, r)| Series { values: &r.seam_jerk.by_phase, color: COLORS[i % 10], reference: false })
        .collect();
    let seam_max = reports.iter().flat_map(|r| r.seam_jerk.by_phase.iter().copied()).fold(0.0, f64::max) * 1.1;
    plot("seam_jerk.png", &seam, seam_max)?;
    let latency_frames = 160.min(readies.iter().map(Vec::len).min().unwrap_or(0));
    let lat: Vec<Vec<f64>> = readies.iter().map(|r| r[..latency_frames].to_vec()).collect();
    let lat_series: Vec<Series> =
        lat.iter().enumerate().map(|(i, r)| Series { values: r, color: COLORS[i % 10], reference: false }).collect();
    let lat_max = lat.iter().flat_map(|r| r.iter().copied()).fold(0.0, f64::max) * 1.05;
    plot("latency.png", &lat_series, lat_max)?;

    let mut md = String::new();
    let cmd = format!(
        "tedi-weights compare --model {}{}{}{} --dataset {} --out {} --frames {} --rollouts {} --seed {}{}{}",
        req.model.display(),
        req.ramp_only.as_ref().map(|p| format!(" --ramp-only {}", p.display())).unwrap_or_default(),
        req.window.as_ref().map(|p| format!(" --window {}", p.display())).unwrap_or_default(),
        req.blob.as_ref().map(|p| format!(" --blob {}", p.display())).unwrap_or_default(),
        req.dataset.display(),
        out.display(),
        req.frames,
        req.rollouts,
        req.seed,
        if req.alive_seeds > 0 {
            format!(" --alive-seeds {} --alive-frames {}", req.alive_seeds, req.alive_frames)
        } else {
            String::new()
        },
        req.only.as_ref().map(|o| format!(" --only \"{o}\"")).unwrap_or_default()
    );
    let _ = writeln!(md, "# Variants side by side\n\nCommand: `{cmd}`\n");
    let _ = writeln!(
        md,
        "Primer `{primer}` (validation clip), seed {}; {} frames per rollout, {} rollouts of 400 frames for diversity. Data: {} validation clips, {} frames.\n",
        req.seed, req.frames, req.rollouts, reference.clips, data.frames
    );
    let _ = writeln!(md, "| variant | lowest 500-frame running variance after frame 500 / data mean | other seeds: collapsed (lowest block < {COLLAPSED_RATIO}) / at least {ALIVE_RATIO}, median lowest block | foot skating (x data): network / root locked | contact fraction | accel mean m/s² | jerk mean m/s³ | diversity m | Fréchet | seam / elsewhere jerk, mean (peak) | passes per frame | conv MACs per frame | longest wait for a frame, ms | frames/s (this run) |");
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (i, r) in reports.iter().enumerate() {
        let (s, j) = (&r.score, &r.seam_jerk);
        let _ = writeln!(
            md,
            "| {} ({}) | {:.2} | {} | {:.2}x / {:.2}x | {:.2} | {:.1} | {:.0} | {:.3} | {:.2} | {:.2} ({:.2}) | {:.3} | {:.2} M | {:.1} | {:.0} |",
            r.name,
            color_name(i),
            s.min_500_block_ratio_to_data,
            r.alive.as_ref().map_or("-".to_string(), |a| format!("{} / {} of {} ({} frames), {:.2}", a.collapsed, a.alive, a.seeds.len(), a.frames, a.median())),
            s.skating_ratio_to_data,
            s.skating_locked_ratio_to_data,
            s.stats.contact_fraction,
            s.stats.accel_mean,
            s.stats.jerk_mean,
            s.diversity_m,
            s.frechet,
            j.mean_ratio(),
            j.seam_peak / j.elsewhere_peak.max(1e-12),
            r.passes_per_frame,
            r.conv_macs_per_frame / 1e6,
            r.max_frame_gap_ms,
            s.frames_per_second
        );
    }
    let _ = writeln!(
        md,
        "| validation data | {:.2} (mean {:.2e} m²) | - | 1x ({:.3} m/s) / {:.3} m/s locked | {:.2} | {:.1} | {:.0} | - | {:.2} (train vs validation) | - | - | - | - | - |",
        reference.block_min / data.mean_running_variance.max(1e-12),
        data.mean_running_variance,
        data.skating_mps,
        data.skating_locked_mps,
        data.contact_fraction,
        data.accel_mean,
        data.jerk_mean,
        reference.frechet_train_val
    );
    let _ = writeln!(md, "\n- Metrics as in `tedi-weights eval` (see `models/default/eval/report.md`).");
    let _ = writeln!(md, "- Seam jerk: per-frame jerk (mean over joints) of the stencils that straddle a window boundary (every {} frames, the outpainting window's new frames), against all other frames; for TEDi the same frames are measured, where nothing is stitched. Peak: the largest per-frame value in each set.", reports.first().map_or(0, |r| r.seam_jerk.period));
    let _ = writeln!(md, "- Longest wait: the largest gap between two consecutive frames becoming available (the first frame counts from the start), on this run's machine.");
    let _ = writeln!(md, "\n![running variance](running_variance.png)\n\nRunning variance over the {}-frame rollouts (x: window start, 0 to {} frames; y: 0 to {rv_max:.2e} m²), one line per variant in table order (colour in brackets); dashed black: data mean.\n", req.frames, req.frames);
    let _ = writeln!(md, "![seam jerk](seam_jerk.png)\n\nMean jerk by frame position within the {}-frame period (x: 0 to {}; y: 0 to {seam_max:.0} m/s³); position 0 is the first new frame of an outpainting window.\n", reports.first().map_or(0, |r| r.seam_jerk.period), reports.first().map_or(0, |r| r.seam_jerk.period) - 1);
    let _ = writeln!(md, "![latency](latency.png)\n\nWhen each of the first {latency_frames} frames became available (x: frame 0 to {latency_frames}; y: 0 to {lat_max:.2} s, wall clock on this machine); steps are bursts.\n");
    std::fs::write(out.join("report.md"), md)?;
    println!("wrote {}/report.md, report.json, running_variance.png, seam_jerk.png, latency.png", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn slugs_are_file_names() {
        assert_eq!(super::slug("outpainting, 64 steps, 32 new"), "outpainting-64-steps-32-new");
    }
}
