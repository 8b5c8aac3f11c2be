//! Data preparation: the `dataset`, `summary`, `roundtrip`, `render` and `contact-stats`
//! commands, shared by the `tedi-data` binary (this crate, no training stack) and
//! `tedi-weights`, which offers the same subcommands.

use crate::dataset::{self, Dataset, PreparedClip, SpeedVariant, Split};
use crate::features;
use crate::render::{filmstrip_png, FilmstripOptions, StripRow};
use crate::retarget::cli::{import, Import};
use crate::roundtrip;
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

#[derive(clap::Subcommand)]
pub enum DataCommand {
    /// Build a dataset file from a folder of BVH files (features at 30 fps, split, statistics).
    Dataset {
        /// Folder searched recursively for .bvh files; several `--input` make one dataset of
        /// one skeleton (each clip named after its folder: `FOLDER/clip.bvh`).
        #[arg(long, required = true)]
        input: Vec<PathBuf>,
        /// Output dataset file (e.g. data/cmu-dance.tedids).
        #[arg(long)]
        output: PathBuf,
        /// Fraction of frames (per sub-folder, or per style with --styles) held out for
        /// validation.
        #[arg(long, default_value_t = 0.1)]
        val_fraction: f64,
        /// And at least this many seconds of validation clips per sub-folder or style (where
        /// it has clips to spare: one always stays in training).
        #[arg(long, default_value_t = 0.0)]
        val_min_seconds: f64,
        /// A style labels file (`PREFIX STYLE` lines; a clip takes the style of the longest
        /// prefix of its name, e.g. `cmu-dance/salsa/ salsa`): every clip must be labelled, and
        /// the split is made per style. See data/styles.txt.
        #[arg(long)]
        styles: Option<PathBuf>,
        /// With several --input: a file whose name is already under an earlier --input (the
        /// same CMU take in another conversion) is skipped and listed; the first copy is kept.
        #[arg(long)]
        once_per_take: bool,
        /// Clips with fewer frames at 30 fps are skipped (and listed).
        #[arg(long, default_value_t = 30)]
        min_frames: usize,
        /// Keep every frame of each file (the reference pose frame 0 of the CMU conversions and
        /// cmu-dance, the DAZ conversion's ease-in, leading rest-pose frames) instead of
        /// dropping them; leading all-zero rows are dropped either way.
        #[arg(long)]
        keep_rest_frames: bool,
        /// Retarget every clip onto the model's skeleton first (`retarget`: any profile, feet
        /// kept planted, floor at y = 0; clips of the model's own family keep their rotations
        /// and only have feet and floor fixed).
        #[arg(long)]
        retarget: bool,
        /// With --retarget: copy rotations only, no foot correction.
        #[arg(long, requires = "retarget")]
        plain: bool,
        /// Also add every training clip played at these speeds (augmentation), e.g. 0.9,1.1;
        /// each in [0.5, 2] and not 1. Validation clips are never varied.
        #[arg(long, value_delimiter = ',')]
        speeds: Vec<f64>,
        /// A skeleton profile file (JSON: unit, root, contacts, heading joints, mirror naming,
        /// and a renaming to the model skeleton's joints) for files no built-in profile knows.
        #[arg(long)]
        profile: Option<PathBuf>,
    },
    /// Retarget a BVH of any humanoid skeleton onto the model's (names and bone lengths of
    /// models/default, metres), at the source's frame rate with every frame kept: rotations
    /// copied relative to the two reference poses, the root path scaled by the leg-length
    /// ratio, the floor at y = 0, planted feet kept planted. A file of the model's own family
    /// (cmu-dance, the DAZ conversion) keeps its rotations and only has its feet and floor fixed.
    Retarget {
        #[arg(long)]
        input: PathBuf,
        #[arg(long)]
        output: PathBuf,
        /// A skeleton profile file (JSON, as `dataset --profile`, with its `retarget` part).
        #[arg(long)]
        profile: Option<PathBuf>,
        /// Retarget onto this BVH's skeleton instead, its profile's reference frame (or frame 0)
        /// as its reference pose.
        #[arg(long)]
        target: Option<PathBuf>,
        /// Copy the rotations only: no foot correction.
        #[arg(long)]
        plain: bool,
        /// Also write OUTPUT's name with .png (source and output side by side, from the first
        /// kept frame) and .json (the report).
        #[arg(long)]
        report: bool,
        /// Poses in the filmstrip (1 to 64).
        #[arg(long, default_value_t = 8, value_parser = parse_panels)]
        panels: usize,
    },
    /// Print the summary of a dataset file.
    Summary { dataset: PathBuf },
    /// Measure the BVH -> features -> BVH round trip (joint-position error in metres).
    Roundtrip {
        /// BVH files or folders.
        inputs: Vec<PathBuf>,
        /// Use only every n-th file of each folder (sorted), for a quick sample.
        #[arg(long, default_value_t = 1)]
        every: usize,
        /// Also write the report as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Render a BVH as a stick-figure filmstrip PNG; with --roundtrip a second row shows the
    /// decoded round trip.
    Render {
        input: PathBuf,
        #[arg(long)]
        output: PathBuf,
        /// Poses in the filmstrip (1 to 64).
        #[arg(long, default_value_t = 8, value_parser = parse_panels)]
        panels: usize,
        /// First and last 30 fps frame to show (default: the whole clip).
        #[arg(long)]
        start: Option<usize>,
        #[arg(long)]
        end: Option<usize>,
        #[arg(long)]
        roundtrip: bool,
    },
    /// Histogram of contact-point speeds at 30 fps (to tune the contact threshold).
    ContactStats {
        inputs: Vec<PathBuf>,
        #[arg(long, default_value_t = 1)]
        every: usize,
    },
}

/// The most poses a filmstrip draws (each panel is a few hundred pixels wide).
pub const MAX_PANELS: usize = 64;

/// `--panels`: 1 to [`MAX_PANELS`].
fn parse_panels(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if (1..=MAX_PANELS).contains(&n) => Ok(n),
        _ => Err(format!("'{s}': a filmstrip has 1 to {MAX_PANELS} panels")),
    }
}

/// Runs one data-preparation command.
///
/// # Errors
/// Whatever the command meets: unreadable or malformed files (named), bad options.
pub fn run(cmd: DataCommand) -> Result<()> {
    match cmd {
        DataCommand::Dataset {
            input,
            output,
            val_fraction,
            val_min_seconds,
            styles,
            once_per_take,
            min_frames,
            keep_rest_frames,
            retarget,
            plain,
            speeds,
            profile,
        } => {
            if retarget && keep_rest_frames {
                bail!("--retarget drops the reference and ease-in frames; it cannot be used with --keep-rest-frames");
            }
            let profile = profile.as_deref().map(crate::skeleton::Profile::from_file).transpose()?;
            if !(0.0..1.0).contains(&val_fraction) {
                bail!("--val-fraction must be in [0, 1), got {val_fraction}");
            }
            if !(val_min_seconds.is_finite() && (0.0..=3600.0).contains(&val_min_seconds)) {
                bail!("--val-min-seconds must be in [0, 3600], got {val_min_seconds}");
            }
            let labels = styles.as_deref().map(crate::styles::StyleLabels::from_file).transpose()?;
            if let Some(bad) = speeds.iter().find(|&&v| !(0.5..=2.0).contains(&v) || v == 1.0) {
                bail!("--speeds takes speeds in [0.5, 2] other than 1, got {bad}");
            }
            if let Some((i, v)) = speeds.iter().enumerate().find(|(i, v)| speeds[..*i].contains(v)) {
                bail!("--speeds lists {v} twice (position {})", i + 1);
            }
            let mut files = dataset::find_bvh_files_in(&input)?;
            let mut skipped_takes = Vec::new();
            if once_per_take {
                if input.len() < 2 {
                    bail!("--once-per-take compares the files of several --input folders; one was given");
                }
                skipped_takes = dataset::once_per_take(&mut files);
            }
            let target = if retarget { Some(crate::retarget::cli::target_from(None)?) } else { None };
            let how = match &target {
                Some(t) => Import::Retarget { target: t, feet: !plain },
                None if keep_rest_frames => Import::KeepAll,
                None => Import::Clean,
            };
            let pb = progress(files.len(), "reading");
            let (mut clips, mut variants) = (Vec::new(), Vec::new());
            // The clip and its speed variants lose the same leading rest pose; only the clip's
            // frames are counted, so the message reports frames of the source files.
            let trim = |motion| {
                if keep_rest_frames {
                    (motion, 0)
                } else {
                    crate::skeleton::drop_leading_rest_frames(&motion)
                }
            };
            let (mut dropped, mut reference, mut zero_rows, mut ease_in) = (0, 0, 0, 0);
            let mut sources: Vec<dataset::SourceLicence> = Vec::new();
            let mut source_of: Vec<(String, usize)> = Vec::new();
            for (name, path) in &files {
                pb.inc(1);
                let c = import(path, 1.0, profile, &how)?;
                let at = match sources.iter().position(|s| s.profile == c.source) {
                    Some(i) => i,
                    None => {
                        sources.push(dataset::SourceLicence {
                            profile: c.source.to_string(),
                            terms: c.licence.terms.to_string(),
                            commercial: c.licence.commercial,
                            clips: 0,
                        });
                        sources.len() - 1
                    }
                };
                source_of.push((name.clone(), at));
                reference += c.drops.reference.len();
                zero_rows += c.drops.zero_rows.len();
                ease_in += c.drops.ease_in.len();
                if !c.drops.zero_rows.is_empty() {
                    pb.println(format!(
                        "{name}: dropped leading all-zero rows (source frames {:?})",
                        c.drops.zero_rows
                    ));
                }
                let (motion, n) = trim(c.motion);
                dropped += n;
                clips.push(PreparedClip { name: name.clone(), skeleton: c.skeleton, motion });
                for &speed in &speeds {
                    let v = import(path, speed, profile, &how)?;
                    let motion = trim(v.motion).0;
                    variants.push(SpeedVariant { of: name.clone(), speed, skeleton: v.skeleton, motion });
                }
            }
            if reference + zero_rows + ease_in > 0 {
                println!(
                    "dropped at the source rate: {reference} reference-pose frames, {zero_rows} all-zero rows, {ease_in} ease-in frames (--keep-rest-frames keeps all but the zero rows)"
                );
            }
            if dropped > 0 {
                println!("dropped {dropped} leading rest-pose frames at 30 fps (--keep-rest-frames keeps them)");
            }
            pb.finish_and_clear();
            let rule = dataset::SplitRule {
                val_fraction,
                val_min_frames: (val_min_seconds * crate::skeleton::MODEL_FPS).ceil() as usize,
                by_style: labels.is_some(),
                sources_prefixed: input.len() > 1,
            };
            if let Some(l) = &labels {
                let names: Vec<&str> = clips.iter().map(|c| c.name.as_str()).collect();
                for (line, prefix) in l.unused(&names) {
                    println!("note: line {line} of the style labels ('{prefix}') labels no clip");
                }
            }
            let options = dataset::BuildOptions { split: rule, min_frames, styles: labels.as_ref() };
            let mut ds = dataset::build_with(clips, variants, &options)?;
            ds.header.skipped.extend(skipped_takes);
            ds.header.skipped.sort();
            // Clips the dataset kept (not those skipped as too short), each counted once.
            for (name, at) in &source_of {
                if ds.header.clips.iter().any(|c| &c.name == name) {
                    sources[*at].clips += 1;
                }
            }
            sources.retain(|s| s.clips > 0);
            ds.header.sources = sources;
            if let Some(parent) = output.parent().filter(|p| !p.as_os_str().is_empty()) {
                std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
            }
            ds.save(&output)?;
            print_summary(&ds, &output);
        }
        DataCommand::Retarget { input, output, profile, target, plain, report, panels } => {
            crate::retarget::cli::run(&input, &output, profile.as_deref(), target.as_deref(), plain, report, panels)?;
        }
        DataCommand::Summary { dataset } => {
            let ds = Dataset::load(&dataset)?;
            print_summary(&ds, &dataset);
        }
        DataCommand::Roundtrip { inputs, every, json } => {
            let files = collect_files(&inputs, every)?;
            let pb = progress(files.len(), "roundtrip");
            let mut rows = Vec::new();
            for (name, path) in &files {
                let clip = crate::load_clip(path)?;
                let (r, _) = roundtrip::round_trip(&clip).map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
                rows.push((name.clone(), r));
                pb.inc(1);
            }
            pb.finish_and_clear();
            let mut total = 0.0;
            let mut count = 0usize;
            let mut worst: f64 = 0.0;
            for (name, r) in &rows {
                println!("{name:50} {:5} frames  mean {:.3e} m  max {:.3e} m", r.frames, r.mean_m, r.max_m);
                total += r.mean_m * (r.frames * r.joints) as f64;
                count += r.frames * r.joints;
                worst = worst.max(r.max_m);
            }
            let mean = total / count.max(1) as f64;
            println!(
                "{} clips: mean {:.3e} m, max {:.3e} m over all 30 fps frames and model joints",
                rows.len(),
                mean,
                worst
            );
            if let Some(j) = json {
                let v = serde_json::json!({
                    "clips": rows.iter().map(|(n, r)| serde_json::json!({"name": n, "result": r})).collect::<Vec<_>>(),
                    "mean_m": mean, "max_m": worst,
                });
                std::fs::write(&j, serde_json::to_string_pretty(&v)?)
                    .with_context(|| format!("writing {}", j.display()))?;
            }
        }
        DataCommand::Render { input, output, panels, start, end, roundtrip: with_rt } => {
            let clip = crate::load_clip(&input)?;
            let n = clip.motion.num_frames();
            let (s, e) = (start.unwrap_or(0), end.map_or(n, |e| (e + 1).min(n)));
            if s >= e {
                let last = end.map_or(String::from("the last frame"), |e| format!("--end {e}"));
                bail!("--start {s} is after {last}: no frame to draw (the clip has frames 0..{n} at 30 fps)");
            }
            let skel = &clip.skeleton;
            let (feat, rs) = features::encode(skel, &clip.motion);
            let c = features::layout(skel).channels();
            let contacts = features::contact_flags(features::layout(skel), &feat[s * c..e * c]);
            let original = clip.motion.slice(s, e);
            let decoded = features::decode(skel, &feat, clip.motion.fps, rs).slice(s, e);
            let mut rows = vec![StripRow { skeleton: skel, motion: &original, contacts: Some(contacts.clone()) }];
            if with_rt {
                rows.push(StripRow { skeleton: skel, motion: &decoded, contacts: Some(contacts) });
            }
            let png = filmstrip_png(&rows, &FilmstripOptions { panels, ..Default::default() })?;
            std::fs::write(&output, png).with_context(|| format!("writing {}", output.display()))?;
            println!("wrote {} ({} rows, {panels} panels, frames {s}..{})", output.display(), rows.len(), e - 1);
        }
        DataCommand::ContactStats { inputs, every } => {
            let files = collect_files(&inputs, every)?;
            contact_stats(&files)?;
        }
    }
    Ok(())
}

fn collect_files(inputs: &[PathBuf], every: usize) -> Result<Vec<(String, PathBuf)>> {
    if inputs.is_empty() {
        bail!("no input files or folders given");
    }
    let every = every.max(1);
    let mut out = Vec::new();
    for i in inputs {
        if i.is_dir() {
            let files = dataset::find_bvh_files(i)?;
            out.extend(files.into_iter().step_by(every));
        } else if i.is_file() {
            out.push((i.display().to_string(), i.clone()));
        } else {
            bail!("{} is neither a file nor a folder", i.display());
        }
    }
    Ok(out)
}

fn progress(n: usize, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(n as u64);
    pb.set_style(
        ProgressStyle::with_template("{msg:>10} [{bar:40}] {pos}/{len} {elapsed_precise} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

/// Window length and speed below which `summary` counts a training window as idle.
const IDLE_WINDOW: usize = 64;
const IDLE_MPS: f64 = 0.15;

fn print_summary(ds: &Dataset, path: &Path) {
    let h = &ds.header;
    let frames = ds.data.len() / h.channels.max(1);
    let (tc, tf) = ds.split_counts(Split::Train);
    let (vc, vf) = ds.split_counts(Split::Val);
    let size = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    println!("dataset {} ({:.1} MB)", path.display(), size as f64 / 1e6);
    println!(
        "  profile     {} ({} joints, {} contact points)",
        h.profile,
        h.skeleton.num_joints(),
        h.skeleton.contacts.len()
    );
    println!(
        "  channels    {} = 4 root + {}x3 positions + {}x3 velocities + {}x6 rotations + {} contacts",
        h.channels,
        h.skeleton.num_joints(),
        h.skeleton.num_joints(),
        h.skeleton.num_joints(),
        h.skeleton.contacts.len()
    );
    println!("  clips       {} ({} train, {} validation), {} skipped", h.clips.len(), tc, vc, h.skipped.len());
    println!(
        "  frames      {} at {} fps = {:.2} min ({} train = {:.2} min, {} validation = {:.2} min)",
        frames,
        h.fps,
        frames as f64 / h.fps / 60.0,
        tf,
        tf as f64 / h.fps / 60.0,
        vf,
        vf as f64 / h.fps / 60.0
    );
    let l = features::layout(&h.skeleton);
    let c = h.channels;
    let rate = |k: usize| {
        let on = (0..frames).filter(|&f| ds.data[f * c + l.contact_labels() + k] > 0.5).count();
        100.0 * on as f64 / frames.max(1) as f64
    };
    let rates: Vec<String> =
        h.skeleton.contacts.iter().enumerate().map(|(k, p)| format!("{} {:.0}%", p.name, rate(k))).collect();
    println!("  contacts    below {} m/s: {}", h.contact_speed_threshold, rates.join(", "));
    // How much of what training draws is idle stance, uniformly and with `train.motion_power`.
    let activity = dataset::window_activity(ds, Split::Train, IDLE_WINDOW);
    if !activity.is_empty() {
        let share = |p: f64| 100.0 * dataset::idle_share(&activity, p, IDLE_MPS);
        println!(
            "  idle        {IDLE_WINDOW}-frame training windows slower than {IDLE_MPS} m/s (mean joint + root speed): {:.1}% of uniform draws, {:.1}% with motion_power 0.5, {:.1}% with 1",
            share(0.0),
            share(0.5),
            share(1.0)
        );
    }
    for style in &h.styles {
        let minutes = |split: Split| {
            let f: usize =
                h.clips.iter().filter(|c| c.split == split && c.style.as_ref() == Some(style)).map(|c| c.frames).sum();
            f as f64 / h.fps / 60.0
        };
        let (t, v) = (minutes(Split::Train), minutes(Split::Val));
        let short = if t + v < 1.0 { "  (under a minute: merge it with another?)" } else { "" };
        println!("  style       {style:12} {t:5.2} min train, {:5.1} s validation{short}", v * 60.0);
    }
    for s in &h.sources {
        let use_ = match s.commercial {
            Some(true) => "commercial use allowed",
            Some(false) => "NON-COMMERCIAL: a model trained on this dataset must say so",
            None => "licence not stated",
        };
        println!("  source      {} ({} clips): {}; {use_}", s.profile, s.clips, s.terms);
    }
    let val: Vec<&str> = h.clips.iter().filter(|c| c.split == Split::Val).map(|c| c.name.as_str()).collect();
    println!("  validation  {}", val.join(" "));
    for (n, why) in &h.skipped {
        println!("  skipped     {n}: {why}");
    }
}

/// Speed histogram of the contact points and agreement of speed thresholds with a height proxy
/// ("near the floor": within 5 cm of that point's 5th-percentile height in the clip).
fn contact_stats(files: &[(String, PathBuf)]) -> Result<()> {
    let mut hist = [0usize; 21];
    let thresholds: Vec<f64> = (1..=20).map(|i| i as f64 * 0.05).collect();
    // Per threshold: true positives, false positives, false negatives.
    let mut tally = vec![(0usize, 0usize, 0usize); thresholds.len()];
    let mut total = 0usize;
    for (_, path) in files {
        let clip = crate::load_clip(path)?;
        let skel = &clip.skeleton;
        let pts: Vec<Vec<crate::math::Vec3>> = (0..clip.motion.num_frames())
            .map(|f| skel.contact_positions(&skel.forward_kinematics(&clip.motion, f)))
            .collect();
        for k in 0..skel.contacts.len() {
            let mut heights: Vec<f64> = pts.iter().map(|p| p[k].y).collect();
            heights.sort_by(f64::total_cmp);
            let floor = heights.get(heights.len() / 20).copied().unwrap_or(0.0);
            for f in 1..pts.len() {
                let v = pts[f][k].distance(pts[f - 1][k]) * clip.motion.fps;
                hist[((v / 0.05) as usize).min(20)] += 1;
                total += 1;
                let near = pts[f][k].y < floor + 0.05;
                for (t, th) in tally.iter_mut().zip(&thresholds) {
                    match (v < *th, near) {
                        (true, true) => t.0 += 1,
                        (true, false) => t.1 += 1,
                        (false, true) => t.2 += 1,
                        _ => {}
                    }
                }
            }
        }
    }
    println!(
        "contact-point speed at 30 fps over {} files ({total} samples); threshold in use: {} m/s",
        files.len(),
        features::CONTACT_SPEED_THRESHOLD
    );
    let peak = hist.iter().copied().max().unwrap_or(1).max(1);
    for (i, h) in hist.iter().enumerate() {
        let label =
            if i == 20 { ">=1.00".to_string() } else { format!("{:.2}-{:.2}", i as f64 * 0.05, (i + 1) as f64 * 0.05) };
        println!("{label:>10} m/s {:6.2}% {}", 100.0 * *h as f64 / total.max(1) as f64, "#".repeat(60 * h / peak));
    }
    println!("threshold  precision  recall  F1   (against 'within 5 cm of the floor')");
    for (t, th) in tally.iter().zip(&thresholds) {
        let p = t.0 as f64 / (t.0 + t.1).max(1) as f64;
        let r = t.0 as f64 / (t.0 + t.2).max(1) as f64;
        println!("{th:9.2}  {p:9.3}  {r:6.3}  {:.3}", 2.0 * p * r / (p + r).max(1e-12));
    }
    Ok(())
}
