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
