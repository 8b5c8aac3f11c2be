//! `tedi-sim`: the host-side driver. Until the model and the fixed-point streamer exist, its
//! `demo` runs the motion pipeline the streamer will feed: a bundled CMU clip through TEDi's
//! per-frame features and back, written as BVH and pictured as a filmstrip.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use tedi_motion::features;
use tedi_motion::render::{filmstrip_png, FilmstripOptions, StripRow};
use tedi_motion::skeleton::mirror;

/// The bundled clip: the first 4 s of CMU salsa 01 (see data/fixtures/cmu/README.md).
const BUNDLED_CLIP: &str = include_str!("../../data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh");

#[derive(Parser)]
#[command(name = "tedi-sim", version, about = "TEDi host simulator")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Encode a clip (bundled CMU salsa by default) to TEDi features, decode it back, and write
    /// the decoded and mirrored motion as BVH plus a filmstrip PNG (original / decoded / mirrored).
    Demo {
        /// Output folder (created if missing).
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// A BVH file of one of the known skeletons instead of the bundled clip.
        #[arg(long)]
        input: Option<PathBuf>,
        #[arg(long, default_value_t = 8)]
        panels: usize,
    },
}

fn main() {
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Demo { out, input, panels } => demo(out, input, panels),
    }
}

fn demo(out: PathBuf, input: Option<PathBuf>, panels: usize) -> Result<()> {
    let t0 = std::time::Instant::now();
    let (name, clip) = match &input {
        Some(p) => (p.display().to_string(), tedi_motion::load_clip(p)?),
        None => (
            "bundled CMU salsa 01 (first 4 s)".to_string(),
            tedi_motion::clip_from_text(BUNDLED_CLIP).map_err(anyhow::Error::msg)?,
        ),
    };
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let skel = &clip.skeleton;
    let layout = features::layout(skel);
    println!("clip      {name}");
    println!("skeleton  {} ({} model joints, {} contact points)", skel.profile, skel.num_joints(), skel.contacts.len());
    println!("frames    {} at 30 fps, {} feature channels per frame", clip.motion.num_frames(), layout.channels());

    let (rt, decoded_text) = tedi_motion::roundtrip::round_trip(&clip).map_err(anyhow::Error::msg)?;
    std::fs::write(out.join("decoded.bvh"), &decoded_text)?;
    println!("roundtrip BVH -> features -> BVH joint-position error: mean {:.2e} m, max {:.2e} m", rt.mean_m, rt.max_m);

    let mirrored = mirror(skel, &clip.motion);
    std::fs::write(out.join("mirrored.bvh"), skel.to_bvh(&mirrored).write())?;

    let (feat, start) = features::encode(skel, &clip.motion);
    let decoded = features::decode(skel, &feat, clip.motion.fps, start);
    let flags = |f: &[f32]| features::contact_flags(layout, f);
    let (mfeat, _) = features::encode(skel, &mirrored);
    let rows = [
        StripRow { skeleton: skel, motion: &clip.motion, contacts: Some(flags(&feat)) },
        StripRow { skeleton: skel, motion: &decoded, contacts: Some(flags(&feat)) },
        StripRow { skeleton: skel, motion: &mirrored, contacts: Some(flags(&mfeat)) },
    ];
    let png = filmstrip_png(&rows, &FilmstripOptions { panels, ..Default::default() })?;
    std::fs::write(out.join("filmstrip.png"), png)?;
    println!(
        "wrote     {0}/decoded.bvh, {0}/mirrored.bvh, {0}/filmstrip.png (rows: original, decoded, mirrored) in {1:.2} s",
        out.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}
