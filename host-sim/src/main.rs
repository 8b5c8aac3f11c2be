//! `tedi-sim`: the host-side driver of the fixed-point core. `stream` is the main job (the
//! bundled default model to BVH, JSON Lines and pictures, optionally in real time and to
//! servos); `demo` shows the motion pipeline alone (a CMU clip to features and back).

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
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
enum RigAction {
    /// Parse a rig (a JSON file, or the bundled `upper-body` or `full-body-16`), print every
    /// servo's joint, axis, gain, limits, pulse range and speeds, then stream the model (B = 4,
    /// seed 1) through it with virtual servos and count each servo's limit hits and clamps, as the model streams unaware of the rig and with rig-aware sampling.
    Check {
        rig: String,
        #[arg(long)]
        model: Option<PathBuf>,
        /// Frames to stream (default one minute at 30 fps; 1 to 1,080,000, ten hours).
        #[arg(long, default_value_t = 1800, value_parser = clap::value_parser!(u64).range(1..=1_080_000))]
        frames: u64,
    },
}

// Parsed once per run: the size of `Stream`'s options costs nothing worth a box.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// A long fixed-point run with nothing but the core: saturations per layer, pose ranges,
    /// memory, running variance, determinism hash, wall time.
    Soak {
        #[arg(long, default_value_t = 1_000_000)]
        frames: u64,
        /// Frames per pass (1 or 4 with the default model).
        #[arg(long, default_value_t = 4)]
        block: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// A weight blob (from `tedi-weights quantize`) instead of the bundled model.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Print the report as one JSON object (for scripts) instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Stream motion from the fixed-point core (the bundled default model unless --model) to
    /// OUT/stream.bvh, OUT/stream.jsonl, OUT/stream.png and OUT/stream.gif.
    Stream {
        /// Output folder (created if missing).
        #[arg(default_value = "out")]
        out: PathBuf,
        /// Frames to stream (30 fps; default one minute; 0: until interrupted, in constant memory).
        #[arg(long, default_value_t = 1800)]
        frames: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// A bundled primer name (indian_08, martial_04, martial_07, salsa_09) or a BVH file.
        #[arg(long)]
        primer: Option<String>,
        /// A weight blob (from `tedi-weights quantize`) instead of the bundled model.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Frames per network pass (the blob must hold a schedule for it; default model: 1 or 4).
        #[arg(long)]
        block: Option<usize>,
        /// Guide clips, `clip.bvh@FRAME` (several allowed): the motion plans toward them.
        #[arg(long)]
        guide: Vec<String>,
        /// A root path, `path.csv@FRAME`: one `x,z` line in metres per 30 fps frame.
        #[arg(long)]
        trajectory: Option<String>,
        /// Pace frames at the model's rate and count missed deadlines.
        #[arg(long)]
        realtime: bool,
        /// Rig for --servo: a JSON file, or the bundled `upper-body` (default) or `full-body-16`.
        #[arg(long)]
        rig: Option<String>,
        /// Drive servos: `sim`, `maestro:/dev/ttyACM0[@DEVICE]`, `ssc32:/dev/ttyUSB0`,
        /// `pca9685:/dev/i2c-1[@0x40]`, `bottango:/dev/ttyUSB0` (Bottango's firmware),
        /// `bottango-tcp:HOST:PORT` (listen for Bottango's networked driver),
        /// `dynamixel:/dev/ttyUSB0[@BAUD][+release]`, `feetech:/dev/ttyUSB0[@BAUD][+release]`.
        /// Real links run in real time. Several links share a rig when each names its servos:
        /// `--servo dynamixel:/dev/ttyUSB0=0-5 --servo maestro:/dev/ttyACM0=head_pan,6-11`
        /// (several `sim` groups write `servos-1.csv`, `servos-2.csv`, ...).
        #[arg(long)]
        servo: Vec<String>,
        /// Baud rate of a serial servo link (maestro, ssc32, bottango: default 115200;
        /// dynamixel 57600, feetech 1000000). Refused when one update of the rig's servos at
        /// its rate would not fit.
        #[arg(long)]
        baud: Option<u32>,
        /// Rotate stream.bvh / stream.jsonl every N frames into stream-NNNNNN.bvh / .jsonl,
        /// each moved into OUT as soon as it is complete.
        #[arg(long)]
        max_file_frames: Option<usize>,
        /// With --max-file-frames: keep only the newest N segments in OUT (older ones deleted).
        #[arg(long)]
        keep_files: Option<usize>,
        /// With --max-file-frames: delete the oldest segments while those in OUT take more than
        /// N bytes (the newest is always kept).
        #[arg(long)]
        keep_bytes: Option<u64>,
        /// Write pulses.csv: every servo tick's pulses in microseconds, as sent.
        #[arg(long)]
        pulse_log: bool,
        /// Seconds of motion in the GIF.
        #[arg(long, default_value_t = 10.0)]
        gif_seconds: f64,
        /// Write the network's own root path: no root locking to planted feet (which the
        /// files get by default unless a trajectory is given; a live path's frames keep the
        /// path's steps; servo angles are the same).
        #[arg(long)]
        no_root_lock: bool,
        /// Stream as the model would without the rig: no projection of the clean frames into
        /// the rig's soft limits (the servos clamp instead).
        #[arg(long)]
        no_rig_limits: bool,
        /// A style of the model's (`any`, unconditioned, by default; the bundled model's are
        /// listed by `tedi-sim joints`): the stream is in it from the first frame. The live
        /// `style` command switches it.
        #[arg(long)]
        style: Option<String>,
        /// Live commands, one JSON object a line (guide, look, path, home, rest, resume, seed,
        /// status, style; see tedi_core::live): a script file (a line's "frame" is when it is
        /// issued), `-` for stdin, or `tcp:127.0.0.1:PORT` to listen on (port 0: a free one,
        /// printed). Each gets an answer line on stdout (the client's socket for TCP). Stdin and
        /// TCP stream in real time (as --realtime)
        #[arg(long)]
        commands: Option<String>,
        /// OSC in: `udp:HOST:PORT` to listen on (e.g. `udp:0.0.0.0:9000`); every live command as
        /// `/tedi/COMMAND` with its positional arguments, then name/value pairs
        /// (`/tedi/look 30.0 -10.0 "hold" 90`), each answered to its sender with `/tedi/ok` or
        /// `/tedi/error` (`core/src/osc.rs`). Not with --commands.
        #[arg(long)]
        osc_in: Option<String>,
        /// OSC out: `udp:HOST:PORT` gets every emitted frame (`/tedi/frame`, `/tedi/root`,
        /// `/tedi/joint/NAME` quaternions) and, with --servo, every servo tick
        /// (`/tedi/servo/NAME` angle and pulse) as a bundle (`host-sim/src/osc_out.rs`)
        #[arg(long)]
        osc_out: Option<String>,
    },
    /// The model's joints (index, name, parent): the names a rig servo's `joint` takes.
    Joints {
        /// A weight blob instead of the bundled model.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Also draw which way each main joint's x, y and z twists go into this PNG (the
        /// table of rigs/README.md as a picture).
        #[arg(long)]
        picture: Option<PathBuf>,
    },
    /// Rig tools: `rig check RIG` prints each servo's mapping and how often a minute of the
    /// model's stream hits its limits.
    Rig {
        #[command(subcommand)]
        action: RigAction,
    },
    /// Encode a clip (bundled CMU salsa by default) to TEDi features, decode it back, and write
    /// the decoded and mirrored motion as BVH plus a filmstrip PNG (original / decoded / mirrored).
    Demo {
        /// Output folder (created if missing).
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// A BVH file of one of the known skeletons instead of the bundled clip.
        #[arg(long)]
        input: Option<PathBuf>,
        /// Poses in the filmstrip (1 to 64).
        #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..=64))]
        panels: u64,
    },
}

fn main() {
    tedi_motion::stdout::exit_quietly_when_stdout_closes();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Demo { out, input, panels } => demo(out, input, panels as usize),
        Command::Joints { model, picture } => {
            print!("{}", tedi_sim::rigtool::joints(model.as_deref())?);
            if let Some(path) = picture {
                let blob = tedi_sim::model::BlobBytes::load(model.as_deref())?;
                let skel = tedi_sim::model::skeleton(&blob.parse()?)?;
                std::fs::write(&path, tedi_sim::picture::axes_png(&skel)?)
                    .with_context(|| format!("writing {}", path.display()))?;
                println!("wrote {}", path.display());
            }
            Ok(())
        }
        Command::Rig { action: RigAction::Check { rig, model, frames } } => {
            print!("{}", tedi_sim::rigtool::check(Some(&rig), model.as_deref(), frames as usize)?);
            Ok(())
        }
        Command::Soak { frames, block, seed, model, json } => {
            let r = tedi_sim::soak::run(model.as_deref(), frames, block, seed, true)?;
            if json {
                println!("{}", r.to_json(block, seed));
                return Ok(());
            }
            println!(
                "{} frames (B = {block}, seed {seed}) in {:.1} s: {:.0} frames/s",
                r.frames,
                r.seconds,
                r.frames as f64 / r.seconds
            );
            println!("saturations per layer {:?}, in the sampler {}", r.layer_saturations, r.sampler_saturations);
            println!(
                "root height {:.3}..{:.3} m; worst rotation orthonormality error {:.2e}",
                r.root_height.0, r.root_height.1, r.worst_orthonormality
            );
            println!(
                "running variance (m^2): mean {:.3e}, lowest 500-frame block {:.3e} ({:.0}% of the mean), first tenth {:.3e}, last tenth {:.3e}",
                r.variance_mean,
                r.variance_lowest_block,
                100.0 * r.variance_lowest_block / r.variance_mean.max(1e-12),
                r.variance_first_tenth,
                r.variance_last_tenth
            );
            println!(
                "resident memory {} KiB after a tenth, {} KiB at the end; frame hash {:016x}",
                r.rss_kib.0, r.rss_kib.1, r.hash
            );
            Ok(())
        }
        Command::Stream {
            out,
            frames,
            seed,
            primer,
            model,
            block,
            guide,
            trajectory,
            realtime,
            rig,
            servo,
            baud,
            max_file_frames,
            keep_files,
            keep_bytes,
            pulse_log,
            gif_seconds,
            no_root_lock,
            no_rig_limits,
            style,
            commands,
            osc_in,
            osc_out,
        } => {
            let commands = match (commands, osc_in) {
                (Some(_), Some(_)) => anyhow::bail!("give either --commands or --osc-in: one command source a run"),
                (None, Some(o)) => match o.strip_prefix("udp:") {
                    Some(_) => Some(format!("osc:{o}")),
                    None => anyhow::bail!("--osc-in {o}: expected udp:HOST:PORT"),
                },
                (c, None) => c,
            };
            let opts = tedi_sim::stream::StreamOptions {
                out,
                frames,
                seed,
                primer,
                model,
                block,
                guides: guide,
                trajectory,
                realtime,
                rig,
                // Several --servo: groups of the rig's servos, each LINK=SERVOS.
                servo: (!servo.is_empty()).then(|| servo.join(";")),
                baud,
                max_file_frames,
                keep_files,
                keep_bytes,
                pulse_log,
                gif_seconds,
                root_lock: !no_root_lock,
                rig_limits: !no_rig_limits,
                commands,
                osc_out,
                style,
                // The report's frames are for tests; the command line needs none of them.
                report_frames: 0,
                ..Default::default()
            };
            let stop: &'static AtomicBool = Box::leak(Box::new(AtomicBool::new(false)));
            let cut = std::sync::Arc::new(AtomicBool::new(false));
            let mut opts = opts;
            opts.cut_homing = Some(cut.clone());
            // SIGINT (Ctrl-C), SIGTERM (`systemctl stop`, `kill`) and SIGHUP (a dropped ssh
            // session) all end the stream the same way: servos home within their limits, files
            // finished, then exit status 130. A second signal cuts homing short (the files are
            // still finished); a third exits at once.
            let signals = std::sync::atomic::AtomicU32::new(0);
            ctrlc::set_handler(move || match signals.fetch_add(1, Ordering::Relaxed) {
                0 => stop.store(true, Ordering::Relaxed),
                1 => {
                    eprintln!("second signal: homing cut short (a third exits at once)");
                    cut.store(true, Ordering::Relaxed);
                }
                _ => {
                    eprintln!("third signal: exiting at once (files and servos as they are)");
                    std::process::exit(INTERRUPTED);
                }
            })
            .context("installing the SIGINT/SIGTERM/SIGHUP handler")?;
            let r = tedi_sim::stream::run(&opts, stop)?;
            let interrupted = stop.load(Ordering::Relaxed);
            println!(
                "streamed {} frames in {:.2} s of generation: {:.0} frames/s ({:.1}x real time at 30 fps); {} saturations",
                r.frames,
                r.generation_seconds,
                r.frames_per_second,
                r.frames_per_second / 30.0,
                r.saturations
            );
            if opts.servo.is_some() && opts.rig_limits {
                println!(
                    "rig-aware sampling: {} joints of predicted clean frames moved into the rig's limits",
                    r.projected_joints
                );
            }
            if opts.realtime {
                println!("real time: {} missed frame deadlines", r.missed_deadlines);
            }
            if let Some(s) = &r.servo {
                println!(
                    "servos ({}): {} ticks, limit hits {:?}, pulse clamps {:?}, watchdog ticks {}, link errors {}, homed at end: {}",
                    s.link, s.ticks, s.limit_hits, s.pulse_clamps, s.watchdog_ticks, s.link_errors, s.homed_at_end
                );
            }
            for f in &r.files {
                println!("wrote {}", f.display());
            }
            if interrupted {
                let servos = match &r.servo {
                    Some(s) if s.homing_cut => {
                        "homing cut short (servos held where they were, or released with +release), "
                    }
                    Some(_) => "servos sent home, ",
                    None => "",
                };
                let of = if opts.frames > 0 { format!(" of {}", opts.frames) } else { String::new() };
                if r.frames == 0 {
                    println!(
                        "interrupted by a signal before the first frame: {servos}{} left as it was",
                        opts.out.display()
                    );
                } else {
                    println!("interrupted by a signal after {}{of} frames: {servos}files complete", r.frames);
                }
                std::process::exit(INTERRUPTED);
            }
            Ok(())
        }
    }
}

/// The exit status of a stream ended by SIGINT, SIGTERM or SIGHUP (128 + SIGINT, as shells
/// report an interrupted command).
const INTERRUPTED: i32 = 130;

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
