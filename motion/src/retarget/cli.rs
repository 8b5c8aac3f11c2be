//! `tedi-data retarget`, and retargeting as `dataset` reads files.

use super::report::Report;
use super::{retarget, Options, Retargeted, Target};
use crate::bvh::Bvh;
use crate::profile::Profile;
use crate::render::{filmstrip_png, FilmstripOptions, StripRow};
use crate::skeleton::{resample, MODEL_FPS};
use crate::{read_text_capped, MAX_BVH_BYTES};
use anyhow::{anyhow, bail, Context, Result};
use std::path::{Path, PathBuf};

/// Parses a BVH file, its size checked first; errors name the file.
pub fn read_bvh(path: &Path) -> Result<Bvh> {
    let text = read_text_capped(path, MAX_BVH_BYTES).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Bvh::parse(&text).map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// Retargets one file; errors name it.
pub fn retarget_file(
    path: &Path,
    profile: Option<&'static Profile>,
    target: &Target,
    opts: Options,
) -> Result<Retargeted> {
    let bvh = read_bvh(path)?;
    retarget(&bvh, profile, target, opts).map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// The retargeting target: the model's skeleton, or a BVH file's.
pub fn target_from(path: Option<&Path>) -> Result<Target> {
    match path {
        None => Target::model().map_err(|e| anyhow!(e)),
        Some(p) => Target::from_bvh(&read_bvh(p)?, None).map_err(|e| anyhow!("target {}: {e}", p.display())),
    }
}

fn sibling(output: &Path, ext: &str) -> PathBuf {
    output.with_extension(ext)
}

/// Writes `bytes` to `path` through a file beside it, so a failed write leaves what was there.
pub fn write_whole(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating the folder of {}", path.display()))?;
    }
    let name = path.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.partial-{}", std::process::id()));
    let written = std::fs::write(&tmp, bytes).and_then(|_| std::fs::rename(&tmp, path));
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        bail!("writing {}: {e}", path.display());
    }
    Ok(())
}

/// Source and output side by side at 30 fps from the first kept frame, contacts drawn.
pub fn filmstrip(r: &Retargeted, panels: usize) -> Result<Vec<u8>> {
    let first = r.drops.first_kept();
    let n = r.motion.num_frames();
    if first >= n {
        bail!("no frame is kept to draw");
    }
    let src = resample(&r.source_motion.slice(first, n), MODEL_FPS);
    let out = resample(&r.motion.slice(first, n), MODEL_FPS);
    let rows = [
        StripRow {
            skeleton: &r.source_skeleton,
            motion: &src,
            contacts: Some(super::feet::labels(&r.source_skeleton, &src)),
        },
        StripRow { skeleton: &r.skeleton, motion: &out, contacts: Some(super::feet::labels(&r.skeleton, &out)) },
    ];
    Ok(filmstrip_png(&rows, &FilmstripOptions { panels, ..Default::default() })?)
}

/// The `retarget` command.
pub fn run(
    input: &Path,
    output: &Path,
    profile: Option<&Path>,
    target: Option<&Path>,
    plain: bool,
    report: bool,
    panels: usize,
) -> Result<()> {
    if !(1..=64).contains(&panels) {
        bail!("--panels takes 1 to 64, got {panels}");
    }
    let profile = profile.map(Profile::from_file).transpose()?;
    let target = target_from(target)?;
    let r = retarget_file(input, profile, &target, Options { feet: !plain })?;
    let bvh = r.skeleton.to_bvh(&r.motion);
    write_whole(output, bvh.write().as_bytes())?;
    let rep = Report::of(&r);
    println!(
        "{} -> {} ({} frames at {} fps, every frame kept)",
        input.display(),
        output.display(),
        rep.frames,
        rep.fps
    );
    for line in rep.lines() {
        println!("  {line}");
    }
    if report {
        let png = sibling(output, "png");
        write_whole(&png, &filmstrip(&r, panels)?)?;
        let json = sibling(output, "json");
        write_whole(&json, serde_json::to_string_pretty(&rep)?.as_bytes())?;
        println!("  wrote {} (source above, output below) and {}", png.display(), json.display());
    }
    Ok(())
}

/// How `dataset` reads a clip.
pub enum Import<'a> {
    /// Every frame of the file (`--keep-rest-frames`: the default model's dataset), but for
    /// leading all-zero rows.
    KeepAll,
    /// The leading frames [`super::Drops`] names dropped: reference pose, zero rows, ease-in.
    Clean,
    /// Retargeted onto `target` first (feet corrected unless `feet` is false), then as `Clean`.
    Retarget { target: &'a Target, feet: bool },
}

/// A clip as `dataset` takes it: the skeleton, the motion at 30 fps played `speed` times as
/// fast, and the leading source frames dropped.
pub struct Imported {
    pub skeleton: crate::skeleton::Skeleton,
    pub motion: crate::skeleton::Motion,
    pub drops: super::Drops,
    /// The profile the file was read with, and its terms.
    pub source: &'static str,
    pub licence: crate::profile::Licence,
}

/// Reads one clip for a dataset; all-zero rows inside it refuse it, naming the file.
pub fn import(path: &Path, speed: f64, profile: Option<&'static Profile>, how: &Import) -> Result<Imported> {
    if !(speed.is_finite() && speed > 0.0) {
        bail!("speed must be a positive number, got {speed}");
    }
    let bvh = read_bvh(path)?;
    let named = |e: String| anyhow!("{}: {e}", path.display());
    let (skeleton, motion, drops, source) = match how {
        Import::Retarget { target, feet } => {
            let r = retarget(&bvh, profile, target, Options { feet: *feet }).map_err(named)?;
            (r.skeleton, r.motion, r.drops, (r.profile, r.licence))
        }
        _ => {
            let (s, m, p) = super::read_source(&bvh, profile).map_err(named)?;
            let mut drops = super::find_drops(&bvh, &m, p).map_err(named)?;
            if matches!(how, Import::KeepAll) {
                drops = super::Drops { zero_rows: drops.zero_rows, ..Default::default() };
                // Only a run of zero rows from frame 0 is dropped: the reference frame is kept.
                let lead = drops.zero_rows.iter().enumerate().take_while(|(i, &f)| *i == f).count();
                drops.zero_rows.truncate(lead);
            }
            (s, m, drops, (p.name, p.licence))
        }
    };
    let first = drops.first_kept().min(motion.num_frames());
    let kept = motion.slice(first, motion.num_frames());
    // Sampling at MODEL_FPS / speed and calling the result MODEL_FPS plays it `speed` times as fast.
    let mut motion = resample(&kept, MODEL_FPS / speed);
    motion.fps = MODEL_FPS;
    Ok(Imported { skeleton, motion, drops, source: source.0, licence: source.1 })
}
