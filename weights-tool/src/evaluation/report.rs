//! The model-level commands: sample and evaluate (`export.rs` packages a run).

use crate::bundle::Bundle;
use crate::eval;
use crate::plot::{line_plot, Series};
use crate::sampler::{Guide, Sampler, Trajectory};
use anyhow::{bail, Context, Result};
use std::fmt::Write as _;
use std::path::Path;
use tedi_core::ChannelKind;
use tedi_motion::dataset::{Dataset, Split};
use tedi_motion::features::{self, RootStart};
use tedi_motion::render::{filmstrip_png, FilmstripOptions, StripRow};
use tedi_motion::trajectory::{read_trajectory_csv, trajectory_root_channels};

fn parse_guide(spec: &str) -> Result<(String, usize)> {
    let (path, frame) =
        spec.rsplit_once('@').ok_or_else(|| anyhow::anyhow!("guide '{spec}' must be file.bvh@FRAME"))?;
    let frame = frame.parse().with_context(|| format!("guide '{spec}': FRAME must be a frame number"))?;
    Ok((path.to_string(), frame))
}

/// Streams `frames` frames with optional guides and trajectory; returns raw (denormalised)
/// features.
pub fn rollout(
    bundle: &Bundle,
    primer: &[f32],
    schedule: usize,
    seed: u64,
    frames: usize,
    guides: Vec<Guide>,
    trajectory: Option<Trajectory>,
) -> Result<Vec<f32>> {
    let controls = Controls { guides, trajectory, style: None };
    rollout_with(bundle, primer, schedule, seed, frames, controls)
}

/// What a rollout is steered by.
#[derive(Default)]
pub struct Controls {
    pub guides: Vec<Guide>,
    pub trajectory: Option<Trajectory>,
    /// A style mix ([`Bundle::style_mix`]); `None` streams "any".
    pub style: Option<Vec<f32>>,
}

/// [`rollout`] with every control, the style included.
pub fn rollout_with(
    bundle: &Bundle,
    primer: &[f32],
    schedule: usize,
    seed: u64,
    frames: usize,
    controls: Controls,
) -> Result<Vec<f32>> {
    let layout = *bundle.config.inference.get(schedule).ok_or_else(|| {
        anyhow::anyhow!("schedule {schedule} does not exist; the model has {}", bundle.config.inference.len())
    })?;
    let mut s = Sampler::new(&bundle.model, &bundle.config, layout, bundle.meta.channels, primer, seed)?;
    s.guides = controls.guides;
    s.trajectory = controls.trajectory;
    s.style = controls.style;
    s.coupling = Some((bundle.meta.normalization.clone(), features::layout(&bundle.meta.skeleton)));
    s.apply_controls();
    let mut out = s.run(frames);
    if out.iter().any(|v| !v.is_finite()) {
        bail!("the sampler produced non-finite values");
    }
    bundle.meta.normalization.denormalize(&mut out);
    Ok(out)
}

/// What to stream: length, seed, primer, schedule and controls.
pub struct SampleRequest {
    pub frames: usize,
    pub seed: u64,
    /// Bundled primer name or a BVH path; `None` takes the first bundled primer.
    pub primer: Option<String>,
    /// Index into the config's `inference` list; `None` takes the model's default.
    pub schedule: Option<usize>,
    /// `file.bvh@FRAME` specs.
    pub guides: Vec<String>,
    /// `path.csv@FRAME`.
    pub trajectory: Option<String>,
    /// Re-integrate the root from planted feet (`tedi_motion::footlock`) when no trajectory
    /// is given.
    pub root_lock: bool,
    /// A style of the model's table (`None`: "any").
    pub style: Option<String>,
}

/// Guides and trajectory of a request, normalised for the sampler.
pub fn controls(b: &Bundle, req: &SampleRequest) -> Result<(Vec<Guide>, Option<Trajectory>)> {
    let mut guides = Vec::new();
    for g in &req.guides {
        let (path, at) = parse_guide(g)?;
        let clip = tedi_motion::load_clip_on(Path::new(&path), &b.meta.skeleton)?;
        let (mut f, _) = features::encode(&b.meta.skeleton, &clip);
        b.meta.normalization.normalize(&mut f);
        guides.push(Guide { at, frames: f });
    }
    let trajectory = match &req.trajectory {
        None => None,
        Some(spec) => {
            let (path, at) = parse_guide(spec)?;
            let text = std::fs::read_to_string(&path).with_context(|| format!("reading trajectory {path}"))?;
            let points = read_trajectory_csv(&text).map_err(|e| anyhow::anyhow!("trajectory {path}: {e}"))?;
            let n = &b.meta.normalization;
            let root = trajectory_root_channels(&points)
                .iter()
                .flat_map(|r| (0..3).map(move |k| ((r[k] as f32) - n.mean[k]) / n.std[k]))
                .collect();
            Some(Trajectory { at, root })
        }
    };
    Ok((guides, trajectory))
}

pub fn sample(model: &Path, req: &SampleRequest, out: &Path, png: Option<&Path>) -> Result<()> {
    let b = Bundle::load(model)?;
    let names = b.primer_names();
    let primer_name =
        req.primer.clone().or_else(|| names.first().cloned()).ok_or_else(|| anyhow::anyhow!("no primers bundled"))?;
    let p = b.primer(&primer_name)?;
    let (guides, trajectory) = controls(&b, req)?;
    let (frames, schedule) = (req.frames, req.schedule.unwrap_or(b.meta.default_schedule));
    let t0 = std::time::Instant::now();
    let style = req.style.as_deref().map(|n| b.style_mix(n)).transpose()?;
    let raw = rollout_with(&b, &p, schedule, req.seed, frames, Controls { guides, trajectory, style })?;
    let secs = t0.elapsed().as_secs_f64();
    let mut m = features::decode(&b.meta.skeleton, &raw, b.meta.fps, RootStart::default());
    if req.root_lock && req.trajectory.is_none() {
        let planted = features::contact_flags(features::layout(&b.meta.skeleton), &raw);
        tedi_motion::footlock::lock_root(
            &b.meta.skeleton,
            &mut m,
            &planted,
            tedi_motion::footlock::DEFAULT_MAX_SLIDE_MPS,
        );
    }
    std::fs::write(out, b.meta.skeleton.to_bvh(&m).write())?;
    println!(
        "wrote {} ({frames} frames, primer {primer_name}, schedule {:?}) at {:.0} frames/s",
        out.display(),
        b.config.inference[schedule],
        frames as f64 / secs
    );
    if let Some(png) = png {
        let rows = [StripRow {
            skeleton: &b.meta.skeleton,
            motion: &m,
            contacts: Some(features::contact_flags(features::layout(&b.meta.skeleton), &raw)),
        }];
        std::fs::write(
            png,
            filmstrip_png(&rows, &FilmstripOptions { panels: 10, follow: true, ..Default::default() })?,
        )?;
    }
    Ok(())
}

/// Denoising error on ramp-noised windows of the training and of the validation clips: a model
/// that memorised its training clips reconstructs even nearly clean unseen frames badly.
#[derive(serde::Serialize)]
pub struct DenoisingGap {
    /// The schedule whose ramp noised the windows (the model's first).
    pub schedule: String,
    pub windows: usize,
    /// Noisy slots nearest emission (the lowest noise levels, after any clean history) counted
    /// as "nearly clean".
    pub clean_slots: usize,
    /// Mean squared x0 error in normalised units: [train, validation].
    pub nearly_clean_mse: [f64; 2],
    pub all_slots_mse: [f64; 2],
    /// The same for the noisy input itself (what copying the input would score), nearly clean slots.
    pub input_mse_nearly_clean: [f64; 2],
    /// The nearly clean slots' errors per kind of channel (root, positions, velocities, rotations,
    /// contacts): which part of a frame the network fails to reproduce.
    pub by_kind: Vec<KindGap>,
}

/// [`DenoisingGap`]'s nearly clean figures over the channels of one [`ChannelKind`].
#[derive(serde::Serialize)]
pub struct KindGap {
    pub kind: &'static str,
    pub channels: usize,
    /// Mean squared x0 error per channel of this kind: [train, validation].
    pub nearly_clean_mse: [f64; 2],
    pub input_mse_nearly_clean: [f64; 2],
}

/// Channel kinds as [`DenoisingGap::by_kind`] groups them (the three root kinds as one).
const KIND_GROUPS: [&str; 5] = ["root", "positions", "velocities", "rotations", "contacts"];

fn kind_group(kind: ChannelKind) -> usize {
    match kind {
        ChannelKind::RootAngularVelocity | ChannelKind::RootDisplacement | ChannelKind::RootHeight => 0,
        ChannelKind::Position => 1,
        ChannelKind::Velocity => 2,
        ChannelKind::Rotation6d => 3,
        ChannelKind::Contact => 4,
    }
}

/// [`DenoisingGap`] with the model's first schedule, `windows` windows per split (un-mirrored,
/// normalised with the model's statistics). The history slots of a schedule with H > 0 hold
/// clean frames the network's output there is not used for, so the nearly clean slots are the
/// first noisy ones after them.
pub fn denoising_gap(b: &Bundle, ds: &Dataset, windows: usize, seed: u64) -> Result<DenoisingGap> {
    use rand::SeedableRng;
    let cfg = &b.config;
    let layout =
        cfg.inference.first().copied().ok_or_else(|| anyhow::anyhow!("the model has no inference schedule"))?;
    let (k, c) = (cfg.model.window, b.meta.channels);
    let first_noisy = layout.history.min(k);
    let clean_slots = 8.min(k - first_noisy);
    let nearly_clean = first_noisy..first_noisy + clean_slots;
    let fl = features::layout(&b.meta.skeleton);
    if fl.channels() != c {
        bail!("the model has {c} channels, its skeleton's features {}", fl.channels());
    }
    let group_of: Vec<usize> = (0..c).map(|ch| fl.kind(ch).map_or(0, kind_group)).collect();
    let mut out = DenoisingGap {
        schedule: layout.label(),
        windows,
        clean_slots,
        nearly_clean_mse: [0.0; 2],
        all_slots_mse: [0.0; 2],
        input_mse_nearly_clean: [0.0; 2],
        by_kind: KIND_GROUPS
            .iter()
            .enumerate()
            .map(|(g, &kind)| KindGap {
                kind,
                channels: group_of.iter().filter(|&&x| x == g).count(),
                nearly_clean_mse: [0.0; 2],
                input_mse_nearly_clean: [0.0; 2],
            })
            .collect(),
    };
    for (i, split) in [Split::Train, Split::Val].into_iter().enumerate() {
        let sampler = crate::train::WindowSampler::new(ds, split, k)?;
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut all = 0.0;
        // Squared x0 errors of every slot; those of the nearly clean slots, [x0, noisy input],
        // also summed per kind.
        let mut near_kind = [[0.0f64; 2]; KIND_GROUPS.len()];
        for w in 0..windows as u64 {
            // The model's normalisation, whatever dataset the windows come from.
            let mut clean = sampler.raw_window(&mut rng, false);
            b.meta.normalization.normalize(&mut clean);
            // The sampler noises its primer by the ramp: exactly the input wanted here.
            let s = Sampler::new(&b.model, cfg, layout, c, &clean, seed.wrapping_add(w))?;
            let x0 = s.predict();
            for t in 0..k {
                let sq = |a: &[f32], ch: usize| (a[t * c + ch] as f64 - clean[t * c + ch] as f64).powi(2);
                for ch in 0..c {
                    let err = sq(&x0, ch);
                    all += err;
                    if nearly_clean.contains(&t) {
                        let g = &mut near_kind[group_of[ch]];
                        g[0] += err;
                        g[1] += sq(&s.buffer, ch);
                    }
                }
            }
        }
        let n = windows.max(1) as f64;
        let slots = n * clean_slots as f64;
        out.all_slots_mse[i] = all / (n * (k * c) as f64);
        out.nearly_clean_mse[i] = near_kind.iter().map(|g| g[0]).sum::<f64>() / (slots * c as f64);
        out.input_mse_nearly_clean[i] = near_kind.iter().map(|g| g[1]).sum::<f64>() / (slots * c as f64);
        for (kg, [err, inp]) in out.by_kind.iter_mut().zip(near_kind) {
            let count = slots * kg.channels.max(1) as f64;
            kg.nearly_clean_mse[i] = err / count;
            kg.input_mse_nearly_clean[i] = inp / count;
        }
    }
    Ok(out)
}

#[derive(serde::Serialize)]
struct ScheduleReport {
    schedule: crate::config::InferenceSchedule,
    #[serde(flatten)]
    score: eval::Score,
    /// The headline metrics of every seed (the first is `score`'s), when more than one ran.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    seeds: Vec<SeedScore>,
}

/// One seed's headline metrics (see [`eval::Score`]).
#[derive(Clone, Debug, Default, serde::Serialize)]
struct SeedScore {
    seed: u64,
    min_500_block_ratio_to_data: f64,
    skating_ratio_to_data: f64,
    skating_locked_ratio_to_data: f64,
    support_skating_ratio_to_data: f64,
    root_speed_mps: f64,
    slide_mps: f64,
    root_height_min: f64,
    root_below_data_fraction: f64,
    diversity_m: f64,
    frechet: f64,
    mean_variance_ratio_to_data: f64,
    frechet_ratio_to_data: f64,
    diversity_ratio_to_data: f64,
    hip_p5: f64,
    wrist_p95: f64,
    angle_range_ratio_mean: f64,
    angle_range_ratio_min: f64,
    angle_range_lowest_joint: String,
    path_straightness: f64,
    jerk_ratio_to_data: f64,
    novelty_ratio_to_validation: f64,
}

impl SeedScore {
    fn of(seed: u64, s: &eval::Score) -> SeedScore {
        SeedScore {
            seed,
            min_500_block_ratio_to_data: s.min_500_block_ratio_to_data,
            skating_ratio_to_data: s.skating_ratio_to_data,
            skating_locked_ratio_to_data: s.skating_locked_ratio_to_data,
            support_skating_ratio_to_data: s.support_skating_ratio_to_data,
            root_speed_mps: s.stats.root_speed_mps,
            slide_mps: s.stats.slide_mps,
            root_height_min: s.stats.root_height_min,
            root_below_data_fraction: s.root_below_data_fraction,
            diversity_m: s.diversity_m,
            frechet: s.frechet,
            mean_variance_ratio_to_data: s.mean_variance_ratio_to_data,
            frechet_ratio_to_data: s.frechet_ratio_to_data,
            diversity_ratio_to_data: s.diversity_ratio_to_data,
            hip_p5: s.stats.hip_p5,
            wrist_p95: s.stats.wrist_p95,
            angle_range_ratio_mean: s.angle_range_ratio_mean,
            angle_range_ratio_min: s.angle_range_ratio_min,
            angle_range_lowest_joint: s.angle_range_lowest_joint.clone(),
            path_straightness: s.stats.path_straightness,
            jerk_ratio_to_data: s.jerk_ratio_to_data,
            novelty_ratio_to_validation: s.novelty_ratio_to_validation,
        }
    }
}

/// The joint named most often as the lowest angle-range ratio over `seeds`.
fn most_often_lowest(seeds: &[SeedScore]) -> String {
    let mut names: Vec<&str> = seeds.iter().map(|s| s.angle_range_lowest_joint.as_str()).collect();
    names.sort_unstable();
    let mut best = ("", 0);
    for group in names.chunk_by(|a, b| a == b) {
        if group.len() > best.1 {
            best = (group[0], group.len());
        }
    }
    best.0.to_string()
}

/// `mean (min-max)` of `f` over `seeds`.
fn spread(seeds: &[SeedScore], f: impl Fn(&SeedScore) -> f64, digits: usize) -> String {
    let v: Vec<f64> = seeds.iter().map(f).collect();
    let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
    let (lo, hi) = v.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    format!("{mean:.digits$} ({lo:.digits$}-{hi:.digits$})")
}

/// One Markdown table row: the schedule's label, then `cells`.
fn schedule_row(md: &mut String, sc: &crate::config::InferenceSchedule, cells: &[String]) {
    let _ =
        writeln!(md, "| H={}, {}x{}{} | {} |", sc.history, sc.slots, sc.block, sc.sampler_label(), cells.join(" | "));
}

/// `primer`: a bundled primer name or a BVH path; `None` takes the first bundled primer.
/// `seeds` > 1 also scores seeds `seed + 1 ..` and reports the spread of the headline metrics
/// (single-seed figures of one model move by +-15%, see `models/default/eval`).
#[allow(clippy::too_many_arguments)]
pub fn eval(
    model: &Path,
    dataset: &Path,
    out: &Path,
    frames: usize,
    rollouts: usize,
    seed: u64,
    seeds: usize,
    primer_choice: Option<&str>,
    style: Option<&str>,
) -> Result<()> {
    if seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    let b = Bundle::load(model)?;
    let mut ds = Dataset::load(dataset)?;
    let mix = style.map(|name| b.style_mix(name)).transpose()?;
    // Style fidelity against the whole dataset's styles, fitted before its clips are narrowed.
    let fidelity = match style.filter(|&n| n != tedi_motion::styles::ANY) {
        Some(name) => crate::style_fidelity::StyleClassifier::fit(&ds, &b.meta.skeleton, b.meta.fps).map(|c| {
            let own = c.validation_share(&ds, &b.meta.skeleton, b.meta.fps, name);
            (c, name.to_string(), own)
        }),
        None => None,
    };
    if let Some((_, name, Some(own))) = &fidelity {
        println!("style fidelity of the data's own validation windows of '{name}': {:.0}%", 100.0 * own);
    }
    let mut fidelities: Vec<(String, f64)> = Vec::new();
    if let Some(name) = style.filter(|&n| n != tedi_motion::styles::ANY) {
        // That style's clips alone: the reference the stream is scored against.
        ds.header.clips.retain(|c| c.style.as_deref() == Some(name));
        if !ds.header.clips.iter().any(|c| c.split == Split::Val) {
            bail!(
                "{} has no validation clip of style '{name}' (its styles: {})",
                dataset.display(),
                if ds.header.styles.is_empty() { "none".to_string() } else { ds.header.styles.join(", ") }
            );
        }
    }
    let skel = &b.meta.skeleton;
    let fps = b.meta.fps;
    std::fs::create_dir_all(out)?;
    let reference = eval::Reference::new(&ds, skel, fps);
    let data = &reference.data;
    let window = b.config.model.window;
    // With a style and no primer asked for: the start of that style's first validation clip.
    let style_primer = match (style, primer_choice) {
        (Some(name), None) if name != tedi_motion::styles::ANY => {
            ds.header.clips.iter().find(|c| c.split == Split::Val && c.frames >= window).map(|c| {
                let mut f = ds.clip_features(c)[..window * b.meta.channels].to_vec();
                b.meta.normalization.normalize(&mut f);
                (format!("{} (first {window} frames)", c.name), f)
            })
        }
        _ => None,
    };
    let (primer_name, primer) = match style_primer {
        Some(p) => p,
        None => {
            let name = match primer_choice {
                Some(p) => p.to_string(),
                None => b.primer_names().first().cloned().ok_or_else(|| anyhow::anyhow!("no primers bundled"))?,
            };
            let primer = b.primer(&name)?;
            (name, primer)
        }
    };
    let styled = |seed: u64, si: usize, n: usize| {
        rollout_with(&b, &primer, si, seed, n, Controls { style: mix.clone(), ..Default::default() })
    };
    let mut reports = Vec::new();
    let mut first_rollout = None;
    let score_seed = |si: usize, seed: u64| -> Result<(Vec<f32>, eval::Score)> {
        let t0 = std::time::Instant::now();
        let raw = styled(seed, si, frames)?;
        let fps_achieved = frames as f64 / t0.elapsed().as_secs_f64();
        let div_rollouts: Vec<Vec<f32>> =
            (0..rollouts as u64).map(|r| styled(seed + 1000 + r, si, 400)).collect::<Result<_>>()?;
        let decoded = eval::Decoded::new(skel, &raw, fps);
        let score = eval::score(skel, &raw, &decoded, &div_rollouts, &reference, fps, fps_achieved);
        Ok((raw, score))
    };
    for (si, sch) in b.config.inference.iter().enumerate() {
        let (raw, score) = score_seed(si, seed)?;
        if let Some((c, name, _)) = &fidelity {
            let windows = crate::style_fidelity::style_features(skel, &eval::Decoded::new(skel, &raw, fps), fps);
            if let Some(share) = c.share(&windows, name) {
                println!(
                    "schedule {}: style fidelity {:.0}% of windows classified '{name}'",
                    sch.label(),
                    100.0 * share
                );
                fidelities.push((sch.label(), share));
            }
        }
        println!(
            "schedule {sch:?}: running variance min after frame 500 {:.2e} (data mean {:.2e}), skating {:.3} m/s (data {:.3}), diversity {:.3} m, FD {:.3}, {:.0} frames/s",
            score.min_running_variance_after_500, data.mean_running_variance, score.stats.skating_mps, data.skating_mps, score.diversity_m, score.frechet, score.frames_per_second
        );
        let mut seed_scores = vec![SeedScore::of(seed, &score)];
        {
            for extra in 1..seeds as u64 {
                let (_, s) = score_seed(si, seed + extra)?;
                println!(
                    "  seed {}: lowest block {:.2}, skating {:.2}x, diversity {:.3} m, FD {:.2}",
                    seed + extra,
                    s.min_500_block_ratio_to_data,
                    s.skating_ratio_to_data,
                    s.diversity_m,
                    s.frechet
                );
                seed_scores.push(SeedScore::of(seed + extra, &s));
            }
        }
        if si == b.meta.default_schedule {
            first_rollout = Some(raw);
        }
        reports.push(ScheduleReport { schedule: *sch, score, seeds: seed_scores });
    }
    let (data_block_min, data_min, data_fd) = (reference.block_min, reference.min, reference.frechet_train_val);
    let gap = denoising_gap(&b, &ds, 64, seed)?;
    println!(
        "denoising x0 error, nearly clean slots: train {:.3}, validation {:.3} (noisy input itself {:.3} / {:.3})",
        gap.nearly_clean_mse[0], gap.nearly_clean_mse[1], gap.input_mse_nearly_clean[0], gap.input_mse_nearly_clean[1]
    );
    let json = serde_json::json!({
        "model": model.display().to_string(), "dataset": dataset.display().to_string(), "frames": frames,
        "rollouts_for_diversity": rollouts, "seed": seed, "seeds": seeds, "primer": primer_name, "style": style,
        "style_fidelity": fidelities.iter().map(|(l, v)| serde_json::json!({"schedule": l, "share": v})).collect::<Vec<_>>(),
        "style_fidelity_of_validation_data": fidelity.as_ref().and_then(|f| f.2),
        "data": reference.data, "data_frechet_train_vs_validation": data_fd, "schedules": reports,
        "denoising_gap": gap,
    });
    std::fs::write(out.join("report.json"), serde_json::to_string_pretty(&json)?)?;
    // Running-variance plot: one line per schedule, dashed line at the data's mean.
    let colors = [(40, 90, 200), (200, 50, 40), (40, 150, 60), (150, 60, 170), (120, 120, 0)];
    let mut series: Vec<Series> = reports
        .iter()
        .enumerate()
        .map(|(i, r)| Series {
            values: &r.score.stats.running_variance,
            color: colors[i % colors.len()],
            reference: false,
        })
        .collect();
    let data_rv = vec![data.mean_running_variance];
    series.push(Series { values: &data_rv, color: (0, 0, 0), reference: true });
    let ymax = reports
        .iter()
        .flat_map(|r| r.score.stats.running_variance.iter().copied())
        .fold(data.mean_running_variance, f64::max)
        * 1.1;
    if let Some(png) = line_plot(&series, 1000, 360, ymax) {
        std::fs::write(out.join("running_variance.png"), png)?;
    }
    if let Some(raw) = &first_rollout {
        let c = b.meta.channels;
        let n = (raw.len() / c).min(1000);
        let m = features::decode(skel, &raw[..n * c], fps, RootStart::default());
        let rows = [StripRow {
            skeleton: skel,
            motion: &m,
            contacts: Some(features::contact_flags(features::layout(skel), &raw[..n * c])),
        }];
        std::fs::write(
            out.join("rollout_1000.png"),
            filmstrip_png(&rows, &FilmstripOptions { panels: 10, follow: true, ..Default::default() })?,
        )?;
        std::fs::write(out.join("rollout_1000.bvh"), skel.to_bvh(&m).write())?;
    }
    let mut md = String::new();
    let _ = writeln!(md, "# Evaluation of `{}`\n", model.display());
    let primer_arg = if primer_choice.is_some() { format!(" --primer {primer_name}") } else { String::new() };
    let seeds_arg = format!(" --seeds {seeds}");
    let _ = writeln!(md, "Command: `tedi-weights eval --model {} --dataset {} --out {} --frames {frames} --rollouts {rollouts} --seed {seed}{seeds_arg}{primer_arg}`\n", model.display(), dataset.display(), out.display());
    let _ = writeln!(
        md,
        "Primer: `{primer_name}` ({}). Data: {} validation clips, {} frames.\n",
        if b.primer_names().contains(&primer_name) { "bundled validation clip" } else { "given file" },
        reference.clips,
        data.frames
    );
    let last_seed = seed + seeds as u64 - 1;
    let _ = writeln!(md, "\n## Scorecard\n\nSeeds {seed}-{last_seed}: mean (min-max) over each seed's {frames}-frame rollout; \"x data\" is the figure over the validation data's own (Fréchet: its training against validation windows, {data_fd:.2}; diversity: between its clips, {:.3} m). Each line is explained below the tables.\n", reference.diversity_between_clips);
    let _ = writeln!(md, "| schedule | lowest 500-frame block / data | mean running var. / data | Fréchet x data | diversity m (x data) | foot skating x data | support-point skating x data | hip 5th pct. m (data {:.2}) | wrist 95th pct. m (data {:.2}) | joint-angle range x data: mean, lowest (joint) | root-path straightness (data {:.2}) | jerk x data | novelty x validation |", data.hip_p5, data.wrist_p95, data.path_straightness);
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &reports {
        let v = &r.seeds;
        let cells = [
            spread(v, |s| s.min_500_block_ratio_to_data, 2),
            spread(v, |s| s.mean_variance_ratio_to_data, 2),
            spread(v, |s| s.frechet_ratio_to_data, 1),
            format!("{} ({})", spread(v, |s| s.diversity_m, 3), spread(v, |s| s.diversity_ratio_to_data, 2)),
            spread(v, |s| s.skating_ratio_to_data, 2),
            spread(v, |s| s.support_skating_ratio_to_data, 2),
            spread(v, |s| s.hip_p5, 2),
            spread(v, |s| s.wrist_p95, 2),
            format!(
                "{}, {} ({})",
                spread(v, |s| s.angle_range_ratio_mean, 2),
                spread(v, |s| s.angle_range_ratio_min, 2),
                most_often_lowest(v)
            ),
            spread(v, |s| s.path_straightness, 2),
            spread(v, |s| s.jerk_ratio_to_data, 2),
            spread(v, |s| s.novelty_ratio_to_validation, 2),
        ];
        schedule_row(&mut md, &r.schedule, &cells);
    }
    let _ = writeln!(
        md,
        "| data (validation) | {:.2} | 1 | 1 ({data_fd:.2}) | {:.3} (1) | 1 | 1 | {:.2} | {:.2} | 1, 1 | {:.2} | 1 | 1 ({:.2}) |",
        data_block_min / data.mean_running_variance.max(1e-12),
        reference.diversity_between_clips,
        data.hip_p5,
        data.wrist_p95,
        data.path_straightness,
        reference.val_nearest_median
    );
    let _ = writeln!(md, "\n## Seed {seed} in detail\n");
    let _ = writeln!(md, "| schedule (history, slots x block) | lowest 500-frame mean of running var. after frame 500 / data mean | min running var. after frame 500 / data mean | foot skating m/s (x data) | sustained slide m/s (x data) | contact fraction | with root locking m/s (x data) | support-point skating m/s (x data) | root travel m/s | lowest hip m (frames below the data's lowest) | accel mean / max m/s² | jerk mean / max m/s³ | diversity m | Fréchet | frames/s |");
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &reports {
        let (s, r_sched, r) = (&r.score.stats, r.schedule, &r.score);
        let _ = writeln!(
            md,
            "| H={}, {}x{}{} | {:.2} | {:.2} | {:.3} ({:.2}x) | {:.3} ({:.2}x) | {:.2} | {:.3} ({:.2}x) | {:.3} ({:.2}x) | {:.3} | {:.2} ({:.2}%) | {:.1} / {:.0} | {:.0} / {:.0} | {:.3} | {:.2} | {:.0} |",
            r_sched.history,
            r_sched.slots,
            r_sched.block,
            r_sched.sampler_label(),
            r.min_500_block_ratio_to_data,
            r.min_ratio_to_data,
            s.skating_mps,
            r.skating_ratio_to_data,
            s.slide_mps,
            s.slide_mps / data.slide_mps.max(1e-12),
            s.contact_fraction,
            s.skating_locked_mps,
            r.skating_locked_ratio_to_data,
            s.support_skating_mps,
            r.support_skating_ratio_to_data,
            s.root_speed_mps,
            s.root_height_min,
            100.0 * r.root_below_data_fraction,
            s.accel_mean,
            s.accel_max,
            s.jerk_mean,
            s.jerk_max,
            r.diversity_m,
            r.frechet,
            r.frames_per_second
        );
    }
    let _ = writeln!(
        md,
        "| data (validation) | {:.2} (mean {:.2e} m²) | {:.3} | {:.3} | {:.3} | {:.2} | {:.3} (the data locked the same way) | {:.3} | {:.3} | {:.2} | {:.1} / {:.0} | {:.0} / {:.0} | - | {:.2} (train vs validation) | - |",
        data_block_min / data.mean_running_variance.max(1e-12),
        data.mean_running_variance,
        data_min / data.mean_running_variance.max(1e-12),
        data.skating_mps, data.slide_mps, data.contact_fraction, data.skating_locked_mps, data.support_skating_mps, data.root_speed_mps, data.root_height_min, data.accel_mean, data.accel_max, data.jerk_mean, data.jerk_max, data_fd
    );
    if seeds > 1 {
        let _ = writeln!(md, "\nOver seeds {seed}-{} (the table above is seed {seed}): mean (min-max) of each seed's {frames}-frame rollout.\n", seed + seeds as u64 - 1);
        let _ = writeln!(md, "| schedule | lowest 500-frame block / data mean | foot skating x data | sustained slide m/s (data {:.3}) | with root locking x data | support-point skating x data | root travel m/s (data {:.3}) | lowest hip m (% frames below the data's {:.2}) | diversity m | Fréchet |", data.slide_mps, data.root_speed_mps, data.root_height_min);
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
        for r in &reports {
            let v = &r.seeds;
            let cells = [
                spread(v, |s| s.min_500_block_ratio_to_data, 2),
                spread(v, |s| s.skating_ratio_to_data, 2),
                spread(v, |s| s.slide_mps, 3),
                spread(v, |s| s.skating_locked_ratio_to_data, 2),
                spread(v, |s| s.support_skating_ratio_to_data, 2),
                spread(v, |s| s.root_speed_mps, 3),
                format!(
                    "{} ({})",
                    spread(v, |s| s.root_height_min, 2),
                    spread(v, |s| 100.0 * s.root_below_data_fraction, 2)
                ),
                spread(v, |s| s.diversity_m, 3),
                spread(v, |s| s.frechet, 2),
            ];
            schedule_row(&mut md, &r.schedule, &cells);
        }
    }
    let _ = writeln!(
        md,
        "\nDenoising error (mean squared x0 error, normalised units, {} ramp-noised windows per split, schedule {}): train {:.3} / validation {:.3} over the {} nearly clean slots (the noisy input itself: {:.3} / {:.3}); train {:.3} / validation {:.3} over all slots. The gap between training and validation shows how much the network relies on having seen a clip (memorisation); errors above the noisy input's mean nearly clean frames come back with less detail than they went in.",
        gap.windows,
        gap.schedule,
        gap.nearly_clean_mse[0],
        gap.nearly_clean_mse[1],
        gap.clean_slots,
        gap.input_mse_nearly_clean[0],
        gap.input_mse_nearly_clean[1],
        gap.all_slots_mse[0],
        gap.all_slots_mse[1]
    );
    let by_kind: Vec<String> = gap
        .by_kind
        .iter()
        .map(|g| {
            format!(
                "{} ({} channels) {:.3} / {:.3} (input {:.3} / {:.3})",
                g.kind,
                g.channels,
                g.nearly_clean_mse[0],
                g.nearly_clean_mse[1],
                g.input_mse_nearly_clean[0],
                g.input_mse_nearly_clean[1]
            )
        })
        .collect();
    let _ = writeln!(md, "Nearly clean slots by kind of channel, train / validation: {}.", by_kind.join("; "));
    if let Some((_, name, own)) = &fidelity {
        let rows: Vec<String> = fidelities.iter().map(|(l, v)| format!("{l} {:.0}%", 100.0 * v)).collect();
        let own = own.map_or("no validation window".to_string(), |v| format!("{:.0}%", 100.0 * v));
        let _ = writeln!(
            md,
            "\nStyle fidelity (seed {seed}): the share of the stream's 32-frame windows that a nearest-centroid classifier on the dataset's training windows of its {} styles assigns to '{name}': {}; the data's own validation windows of '{name}': {own}.",
            b.meta.styles.len(),
            rows.join(", ")
        );
    }
    let _ = writeln!(md, "\n- Running variance: mean over root-space joint coordinates of the variance within 50-frame windows (stride 10), on decoded motion; the paper's collapse test (Fig. 6).");
    let _ = writeln!(md, "- Foot skating: mean horizontal speed of contact points in frames labelled in contact (generated: the model's own labels). Sustained slide: the same over {0}-frame spans labelled in contact throughout (displacement over the span / its duration), which leaves out frame-to-frame jitter and measures drift; contact fraction: the share of (frame, contact point) pairs labelled in contact. With root locking: the same after `tedi_motion::footlock` re-integrates the root from planted contact points (what `sample` and `tedi-sim stream` write unless a trajectory is given or `--no-root-lock`); limb rotations, and so servo angles, are unchanged. Support-point skating: the horizontal speed of the lowest contact point, frame to frame while the same point stays the lowest; it reads no contact label, so it scores a stream that labels few or many contacts the same way as the data. Root travel: the root's horizontal displacement over {0}-frame spans / their duration; a stream that travels more moves its feet more, planted or not, so read the skating figures beside it.", eval::SLIDE_SPAN);
    let _ = writeln!(md, "- Lowest hip: the lowest world height of the root joint over the rollout, and the share of its frames below the lowest height of the validation data ({:.2} m); a stream can skate less by sinking, which this shows.", data.root_height_min);
    let _ = writeln!(md, "- Diversity: mean pairwise distance of root-space joint positions between {rollouts} rollouts from one primer, frames 300-400.");
    let _ = writeln!(md, "- Fréchet: between Gaussian fits of 32-frame window features (per joint: mean height, positional spread, mean speed) of generated and validation motion; in the scorecard over the data's own (training against validation windows).");
    let _ = writeln!(md, "- Scorecard: liveliness is the lowest 500-frame block and the mean of the running variance over the data's mean. Diversity is over the data's own spread: the same distance between the validation clips' middle {} frames. Depth: the 5th percentile of the hip's (root joint's) world height; amplitude: the 95th percentile of the wrists' world height ({}), and per joint (other than the root, and those the data turn less than {} degrees) the 95th percentile of its local rotation's angle from the data's mean rotation, over the data's (mean over joints, and the lowest with the joint most often lowest over the seeds). Root-path straightness: net horizontal travel over {} frames (2 s) / the path length over them sampled every {} frames, mean over spans that travel at least {} m (1: a straight line; a zigzag or a small loop is lower). Jerk: mean over frames and joints, over the data's. Novelty: the median distance of each 32-frame window (the Fréchet features, each divided by its spread over the training windows) to its nearest window of the training clips and their mirror images, over the validation windows' own median ({:.2}); below 1 the stream is nearer what training saw than unseen dance is, which a stream that copies its training clips shows.", eval::DIVERSITY_FRAMES, eval::WRIST_JOINTS.join(", "), eval::MIN_ANGLE_RANGE_DEG, eval::PATH_SPAN, eval::SLIDE_SPAN, eval::PATH_MIN_M, reference.val_nearest_median);
    let _ = writeln!(md, "\n![running variance](running_variance.png)\n\nRunning variance over the {frames}-frame rollouts (x: window start, 0 to {frames} frames; y: 0 to {ymax:.2e} m²); one line per schedule in table order (blue, red, green, purple), dashed black: data mean.\n");
    let _ = writeln!(
        md,
        "![rollout](rollout_1000.png)\n\nFirst 1,000 frames of the rollout with the model's default schedule, 10 equally spaced frames (camera follows the root; orange: feet labelled in contact)."
    );
    std::fs::write(out.join("report.md"), md)?;
    println!("wrote {}/report.json, report.md, running_variance.png, rollout_1000.png", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_spread_is_mean_then_range() {
        let seeds: Vec<SeedScore> = [2.4, 2.1, 2.7]
            .iter()
            .enumerate()
            .map(|(i, &x)| SeedScore {
                seed: i as u64 + 1,
                skating_ratio_to_data: x,
                angle_range_lowest_joint: ["rHand", "head", "rHand"][i].to_string(),
                ..Default::default()
            })
            .collect();
        assert_eq!(spread(&seeds, |s| s.skating_ratio_to_data, 2), "2.40 (2.10-2.70)");
        assert_eq!(most_often_lowest(&seeds), "rHand");
    }
}
