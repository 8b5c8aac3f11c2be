//! `tedi-sim stream`: the fixed-point core streaming on the host, written as BVH, JSON Lines
//! and pictures, optionally paced in real time and driving servos.
//!
//! A producer thread runs the core (`Streamer::next_frame` + `Decoder::decode`) into a bounded
//! channel; the consumer writes every frame as it arrives (so the files are complete up to the
//! last frame even after Ctrl-C) and, with `--servo`, ticks the core's servo `Driver` at the
//! rig's update rate. A stalled producer (no frame within the rig's watchdog time) sends the
//! servos home; on Ctrl-C the servos move home within their limits before the program exits
//! (a second Ctrl-C cuts homing short, `StreamOptions::cut_homing`).

use crate::drive::{check_groups, drive_servos};
use crate::model::{quantize_frames, skeleton, to_buffer, to_motion_frame, BlobBytes};
use crate::osc_out::{FrameOsc, OscOut};
use crate::picture::{append_frame, Decimated};
use crate::produce::{produce, Produced, Production};
use crate::servo::{self, LinkSpec};
use anyhow::{bail, Context, Result};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use tedi_core::blob::Model;
use tedi_core::limits::JointLimits;
use tedi_core::stream::Primer;
use tedi_motion::features;
use tedi_motion::footlock::{RootLock, DEFAULT_MAX_SLIDE_MPS};
use tedi_motion::math::{Mat3, Quat};
use tedi_motion::skeleton::{Motion, Skeleton};

/// Frames a [`StreamReport`] keeps of the stream (its root path and emitted frames); a longer
/// stream is written to its files as it goes and held in memory no further, so a run without
/// an end (`--frames 0`) stays within constant memory.
pub const REPORT_FRAMES: usize = 20_000;

pub const UPPER_BODY_RIG: &str = include_str!("../../rigs/upper-body.json");
pub const FULL_BODY_RIG: &str = include_str!("../../rigs/full-body-16.json");

#[derive(Clone, Debug)]
pub struct StreamOptions {
    pub out: PathBuf,
    /// Frames to stream; 0: until interrupted.
    pub frames: usize,
    pub seed: u64,
    /// Bundled primer name or a BVH file.
    pub primer: Option<String>,
    /// A blob file instead of the bundled default model.
    pub model: Option<PathBuf>,
    /// Frames per pass (selects the blob's schedule with this block).
    pub block: Option<usize>,
    /// `clip.bvh@FRAME`.
    pub guides: Vec<String>,
    /// `path.csv@FRAME`.
    pub trajectory: Option<String>,
    pub realtime: bool,
    /// A rig JSON file, or the bundled `upper-body` / `full-body-16`.
    pub rig: Option<String>,
    /// A servo link (see [`servo::parse_link`]).
    pub servo: Option<String>,
    /// The serial links' baud rate ([`servo::DEFAULT_BAUD`] when `None`).
    pub baud: Option<u32>,
    /// Seconds of motion in the GIF.
    pub gif_seconds: f64,
    pub pictures: bool,
    pub progress: bool,
    /// Fault injection: the producer stalls for this long before this frame (watchdog tests).
    pub producer_stall: Option<(usize, Duration)>,
    /// Fault injection on the servo link.
    pub link_faults: Option<servo::FaultPlan>,
    /// Rotate the BVH and JSON Lines every this many frames: `stream-000000.bvh`, ... each
    /// moved into `out` as soon as it is complete (an endless run's files stay bounded).
    pub max_file_frames: Option<usize>,
    /// With `max_file_frames`: keep only the newest this many segments in OUT (older ones
    /// are deleted as new ones arrive).
    pub keep_files: Option<usize>,
    /// With `max_file_frames`: delete the oldest segments while those in OUT take more than
    /// this many bytes (the newest is always kept).
    pub keep_bytes: Option<u64>,
    /// Write `pulses.csv`: every servo tick's pulses in microseconds, as sent to the link.
    pub pulse_log: bool,
    /// Frames the report keeps of the stream ([`REPORT_FRAMES`] by default).
    pub report_frames: usize,
    /// Re-integrate the root from planted feet in the written files (`tedi_motion::footlock`);
    /// off with a trajectory, whose root is the specification. Servo angles never change.
    pub root_lock: bool,
    /// Rig-aware sampling: with a rig, every pass projects its clean frames into the rig's
    /// soft limits (`tedi_core::limits`), so the servos are seldom clamped.
    pub rig_limits: bool,
    /// Live commands (`crate::commands::open`): a script file, `-` (stdin) or
    /// `tcp:HOST:PORT`.
    pub commands: Option<String>,
    /// OSC out (`crate::osc_out`): `udp:HOST:PORT` gets every frame and servo tick.
    pub osc_out: Option<String>,
    /// A style of the blob's table to stream in from the first frame (`None`: "any").
    pub style: Option<String>,
    /// Set while the servos home after a stop (a second Ctrl-C): homing ends at once, the
    /// servos held where they are or released, as the link allows.
    pub cut_homing: Option<std::sync::Arc<AtomicBool>>,
}

impl Default for StreamOptions {
    fn default() -> Self {
        StreamOptions {
            out: PathBuf::from("out"),
            frames: 1800,
            seed: 1,
            primer: None,
            model: None,
            block: None,
            guides: Vec::new(),
            trajectory: None,
            realtime: false,
            rig: None,
            servo: None,
            baud: None,
            gif_seconds: 10.0,
            pictures: true,
            rig_limits: true,
            commands: None,
            osc_out: None,
            progress: true,
            producer_stall: None,
            link_faults: None,
            pulse_log: false,
            max_file_frames: None,
            keep_files: None,
            keep_bytes: None,
            report_frames: REPORT_FRAMES,
            root_lock: true,
            style: None,
            cut_homing: None,
        }
    }
}

#[derive(Clone, Debug, Default)]
pub struct ServoReport {
    pub link: String,
    pub ticks: u64,
    pub limit_hits: Vec<u32>,
    pub pulse_clamps: Vec<u32>,
    /// Ticks driven towards home because no frame had arrived within the watchdog time.
    pub watchdog_ticks: u64,
    pub link_errors: u64,
    /// Successful reopenings after consecutive failed sends.
    pub reconnects: u64,
    /// Per servo: largest |position| step (deg per tick) and |velocity| step seen.
    pub max_step_deg: Vec<f64>,
    pub max_accel_step_deg: Vec<f64>,
    pub positions_in_limits: bool,
    pub homed_at_end: bool,
    /// Homing was cut short (`StreamOptions::cut_homing`).
    pub homing_cut: bool,
}

#[derive(Clone, Debug, Default)]
pub struct StreamReport {
    pub frames: usize,
    pub generation_seconds: f64,
    pub frames_per_second: f64,
    pub missed_deadlines: usize,
    pub saturations: u64,
    /// Joints of predicted clean frames the rig's limits moved (`StreamOptions::rig_limits`).
    pub projected_joints: u64,
    /// The answers to the commands (the first `commands::MAX_KEPT_ANSWERS`), as written.
    pub answers: Vec<String>,
    pub files: Vec<PathBuf>,
    pub servo: Option<ServoReport>,
    /// Decoded root positions (x, y, z) of the first `report_frames` frames, for tests.
    pub root: Vec<[f64; 3]>,
    /// The first `report_frames` emitted frames in the buffer format, for tests.
    pub frames_q: Vec<Vec<i16>>,
}

/// `spec@FRAME`.
fn split_at_frame(spec: &str, what: &str) -> Result<(String, u64)> {
    let (path, at) =
        spec.rsplit_once('@').with_context(|| format!("{what} '{spec}' must be FILE@FRAME (e.g. clip.bvh@300)"))?;
    let at = at.parse::<u64>().with_context(|| format!("{what} '{spec}': frame '{at}' is not a whole number"))?;
    Ok((path.to_string(), at))
}

pub fn rig_json(spec: Option<&str>) -> Result<String> {
    match spec {
        None | Some("upper-body") => Ok(UPPER_BODY_RIG.to_string()),
        Some("full-body-16") => Ok(FULL_BODY_RIG.to_string()),
        Some(path) => tedi_motion::read_text_capped(Path::new(path), MAX_RIG_BYTES)
            .map_err(|e| anyhow::anyhow!("reading rig '{path}' (bundled rigs: upper-body, full-body-16): {e}")),
    }
}

/// The largest rig file read, bytes.
pub const MAX_RIG_BYTES: u64 = 1 << 20;
/// The largest command script or trajectory file read, bytes.
pub const MAX_SCRIPT_BYTES: u64 = 16 << 20;

/// The longest wall time between two progress lines of `stream`.
const STATUS_INTERVAL: Duration = Duration::from_secs(10);

/// The BVH and JSON Lines files being written: `stream.*`, or with `--max-file-frames` the
/// numbered segment `stream-NNNNNN.*`.
struct Segment {
    index: Option<u64>,
    frames: usize,
    jsonl: BufWriter<std::fs::File>,
    bvh: tedi_motion::bvh::BvhStream<BufWriter<std::fs::File>>,
    paths: [PathBuf; 2],
}

impl Segment {
    fn open(stage: &Path, index: Option<u64>, layout: &tedi_motion::bvh::Bvh) -> Result<Segment> {
        let stem = index.map_or("stream".to_string(), |i| format!("stream-{i:06}"));
        let (jp, bp) = (stage.join(format!("{stem}.jsonl")), stage.join(format!("{stem}.bvh")));
        let create = |p: &Path| std::fs::File::create(p).with_context(|| format!("creating {}", p.display()));
        let jsonl = BufWriter::new(create(&jp)?);
        let bvh = tedi_motion::bvh::BvhStream::new(BufWriter::new(create(&bp)?), layout)?;
        Ok(Segment { index, frames: 0, jsonl, bvh, paths: [jp, bp] })
    }

    /// Completes both files (the BVH's frame count written) and returns their paths.
    fn finish(mut self) -> Result<[PathBuf; 2]> {
        self.jsonl.flush().with_context(|| format!("writing {}", self.paths[0].display()))?;
        self.bvh.finish().with_context(|| format!("writing {}", self.paths[1].display()))?;
        Ok(self.paths)
    }
}

/// The servo loop's running counts, read by the status line.
#[derive(Default)]
pub(crate) struct ServoCounters {
    pub(crate) ticks: AtomicU64,
    pub(crate) limit_hits: AtomicU64,
    pub(crate) watchdog_ticks: AtomicU64,
    pub(crate) link_errors: AtomicU64,
}

fn quat_of(m: &[fixed::types::I2F30; 9]) -> [f64; 4] {
    let v = m.map(|x| x.to_num::<f64>());
    let q = Quat::from_mat3(&Mat3 { m: [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]] });
    [q.w, q.x, q.y, q.z]
}

pub fn run(opts: &StreamOptions, stop: &AtomicBool) -> Result<StreamReport> {
    // Live commands need the figure's clock: unpaced, the stream would run far ahead of them.
    let live = opts.commands.as_deref().is_some_and(crate::commands::is_live);
    let paced = StreamOptions { realtime: true, ..opts.clone() };
    let opts = if live && !opts.realtime { &paced } else { opts };
    // Every file is written into a staging folder inside OUT and moved into OUT only when the
    // run succeeds (an interrupted run included), all or nothing (`outdir::move_into_place`):
    // a run that fails, or produces nothing, leaves OUT as it was.
    let stage = opts.out.join(format!("{STAGE_PREFIX}{}", std::process::id()));
    for stale in remove_stale_stages(&opts.out) {
        if opts.progress {
            eprintln!("removed {}: the staging folder of a run that did not finish", stale.display());
        }
    }
    let moved = run_staged(opts, stop, &stage).and_then(|mut report| {
        report.files = crate::outdir::move_into_place(&stage, &opts.out, &report.files)?;
        Ok(report)
    });
    // The staging folder goes whatever happened (a failed move included); an error names the
    // user's own file in OUT, not its staging copy.
    let _ = std::fs::remove_dir_all(&stage);
    let mut report = moved.map_err(|e| {
        let text = format!("{e:#}");
        match text.contains(&*stage.to_string_lossy()) {
            true => anyhow::anyhow!(text.replace(&*stage.to_string_lossy(), &opts.out.to_string_lossy())),
            false => e,
        }
    })?;
    retain_segments(&mut report.files, opts.keep_files, opts.keep_bytes)?;
    Ok(report)
}

pub use crate::outdir::{remove_stale_stages, retain_segments, STAGE_PREFIX};

/// The options that need no file to be refused.
fn check_options(opts: &StreamOptions) -> Result<()> {
    if !(opts.gif_seconds.is_finite() && opts.gif_seconds > 0.0 && opts.gif_seconds <= 600.0) {
        bail!("--gif-seconds must be a number of seconds in (0, 600], got {}", opts.gif_seconds);
    }
    if opts.max_file_frames == Some(0) {
        bail!("--max-file-frames must be at least 1 (leave it out for one file of each kind)");
    }
    if (opts.keep_files.is_some() || opts.keep_bytes.is_some()) && opts.max_file_frames.is_none() {
        bail!("--keep-files and --keep-bytes keep the newest rotated segments: give --max-file-frames too");
    }
    if opts.keep_files == Some(0) || opts.keep_bytes == Some(0) {
        bail!("--keep-files and --keep-bytes must be at least 1 (the newest segment is always kept)");
    }
    if opts.rig.is_some() && opts.servo.is_none() {
        bail!("--rig chooses the rig that --servo drives: give --servo too (`--servo sim` for virtual servos)");
    }
    Ok(())
}

/// The blob schedule for `--block` (the first one without it).
fn schedule_for(opts: &StreamOptions, model: &Model) -> Result<usize> {
    match opts.block {
        Some(b) => model.schedule_for_block(b).map_err(|e| {
            let have: Vec<usize> = model.schedules.iter().map(|s| s.block).collect();
            anyhow::anyhow!("{e}; this blob has frames per pass {have:?}")
        }),
        None => Ok(0),
    }
}

/// The blob's style index for `--style` (0, "any", without it).
fn style_for(opts: &StreamOptions, model: &Model) -> Result<usize> {
    let Some(name) = &opts.style else { return Ok(0) };
    match &model.styles {
        Some(t) => t.index(name).ok_or_else(|| {
            let names: Vec<&str> = t.names().collect();
            anyhow::anyhow!("--style {name}: not one of this model's styles ({})", names.join(", "))
        }),
        None if name == "any" => Ok(0),
        None => bail!("--style {name}: this model has no styles (only any; a model trained with model.styles has)"),
    }
}

/// A BVH file's features on the model's skeleton.
fn encode_file(path: &Path, skel: &Skeleton) -> Result<Vec<f32>> {
    let m = tedi_motion::load_clip_on(path, skel)?;
    Ok(features::encode(skel, &m).0)
}

/// `--primer` as buffer frames when it is a file (`None`: a bundled primer).
fn primer_frames(opts: &StreamOptions, model: &Model, skel: &Skeleton) -> Result<Option<Vec<i16>>> {
    let (k, c) = (model.dims.window, model.dims.channels);
    match &opts.primer {
        None => Ok(None),
        Some(p) if model.primer_index(p).is_some() => Ok(None),
        Some(p) => {
            let path = Path::new(p);
            if !path.exists() {
                let names: Vec<&str> = model.primers.iter().map(|p| p.name()).collect();
                bail!("primer '{p}' is neither a bundled primer ({names:?}) nor a file");
            }
            let raw = encode_file(path, skel)?;
            if raw.len() < k * c {
                bail!("primer '{p}' has {} frames at 30 fps; the model needs {k}", raw.len() / c);
            }
            Ok(Some(quantize_frames(model, &raw[..k * c])))
        }
    }
}

/// `--guide` clips as (first frame, buffer frames).
fn guide_frames(opts: &StreamOptions, model: &Model, skel: &Skeleton) -> Result<Vec<(u64, Vec<i16>)>> {
    let mut guides = Vec::new();
    for g in &opts.guides {
        let (path, at) = split_at_frame(g, "guide")?;
        let raw = encode_file(Path::new(&path), skel).with_context(|| format!("guide {g}"))?;
        if opts.frames > 0 && at >= opts.frames as u64 {
            bail!("guide {g} starts at frame {at}, but the stream has only {} frames", opts.frames);
        }
        guides.push((at, quantize_frames(model, &raw)));
    }
    Ok(guides)
}

/// `--trajectory` as (first frame, root channels in the buffer format).
fn trajectory_frames(opts: &StreamOptions, model: &Model) -> Result<Option<(u64, Vec<i16>)>> {
    let Some(spec) = &opts.trajectory else { return Ok(None) };
    let (path, at) = split_at_frame(spec, "trajectory")?;
    let text = tedi_motion::read_text_capped(Path::new(&path), MAX_SCRIPT_BYTES)
        .map_err(|e| anyhow::anyhow!("reading trajectory {path}: {e}"))?;
    let points =
        tedi_motion::trajectory::read_trajectory_csv(&text).map_err(|e| anyhow::anyhow!("trajectory {path}: {e}"))?;
    let end = at + points.len() as u64;
    if opts.frames > 0 && end > opts.frames as u64 {
        bail!(
            "trajectory {path} covers frames {at}..{end} but the stream has only {} frames (use --frames {end} or a shorter path)",
            opts.frames
        );
    }
    let root = tedi_motion::trajectory::trajectory_root_channels(&points);
    Ok(Some((at, root.iter().flat_map(|r| (0..3).map(|ch| to_buffer(model, ch, r[ch]))).collect())))
}

/// One `stream.jsonl` line.
fn frame_line(p: &Produced, root: [f64; 3], joint_names: &[String], fps: f64) -> serde_json::Value {
    let mut joints = serde_json::Map::new();
    for (name, m) in joint_names.iter().zip(&p.pose.rotations) {
        joints.insert(name.clone(), serde_json::json!(quat_of(m)));
    }
    serde_json::json!({
        "frame": p.index,
        "time": p.index as f64 / fps,
        "root": root,
        "heading_deg": p.pose.heading as f64 / 4294967296.0 * 360.0,
        "contacts": p.pose.contacts.iter().collect::<Vec<_>>(),
        "rotations": joints,
    })
}

/// `stream.png` (panels over the whole run) and `stream.gif` (its last seconds), into `stage`.
fn run_staged(opts: &StreamOptions, stop: &AtomicBool, stage: &Path) -> Result<StreamReport> {
    check_options(opts)?;
    let blob = BlobBytes::load(opts.model.as_deref())?;
    let model = blob.parse()?;
    let skel = skeleton(&model)?;
    let schedule = schedule_for(opts, &model)?;
    let style = style_for(opts, &model)?;
    let primer_frames = primer_frames(opts, &model, &skel)?;
    let primer = match (&primer_frames, &opts.primer) {
        (Some(f), _) => Primer::Frames(f),
        (None, Some(p)) => Primer::Bundled(model.primer_index(p).unwrap_or(0)),
        (None, None) => Primer::Bundled(0),
    };
    let guides = guide_frames(opts, &model, &skel)?;
    let trajectory = trajectory_frames(opts, &model)?;
    let rig_text = rig_json(opts.rig.as_deref())?;
    let (rig, groups) = match &opts.servo {
        Some(text) => {
            let rig = crate::rig_check::parse_rig(&rig_text, opts.rig.as_deref().unwrap_or("upper-body"), &model)?;
            let groups = servo::parse_links(text, &rig)?;
            check_groups(&groups, &rig, opts.baud)?;
            (Some(rig), groups)
        }
        None if opts.baud.is_some() => {
            bail!("--baud sets a serial servo link's rate: give --servo maestro:DEV or ssc32:DEV")
        }
        None => (None, Vec::new()),
    };
    let commands = opts.commands.as_deref().map(crate::commands::open).transpose()?;
    let shares = match &rig {
        Some(r) => tedi_core::attention::Shares::for_rig(r, &model),
        None => tedi_core::attention::Shares::default_for(&model),
    };
    let limits = match &rig {
        Some(r) if opts.rig_limits => JointLimits::from_rig(r, &model, tedi_core::limits::DEFAULT_MARGIN),
        _ => JointLimits::new(),
    };
    std::fs::create_dir_all(stage).with_context(|| format!("creating {}", stage.display()))?;
    let mut report = StreamReport::default();
    let fps = model.dims.fps.max(1) as f64;
    let empty = || Motion { fps, root_pos: Vec::new(), rotations: Vec::new() };
    // The frame being written (root locking looks back through its own state, not the motion).
    let mut motion = empty();
    let layout = skel.to_bvh(&empty());
    let mut segment = Segment::open(stage, opts.max_file_frames.map(|_| 0), &layout)?;
    // What the pictures need, bounded: the GIF's last seconds, the filmstrip's decimated run.
    let gif_frames = (opts.gif_seconds * fps).ceil() as usize;
    let (mut gif_motion, mut gif_contacts) = (empty(), Vec::new());
    let mut strip = Decimated::new(fps);
    let joint_names: Vec<String> = model.joints.iter().map(|j| j.name().to_string()).collect();

    // Paced runs (`--realtime`, every real servo link) buffer a few frames only.
    let paced = opts.realtime || groups.iter().any(|g| g.spec != LinkSpec::Sim);
    let (tx, rx) = mpsc::sync_channel::<Produced>(if paced { 4 } else { 64 });
    // The core's saturations so far, and the servo loop's counters, for the status line.
    let saturated = AtomicU64::new(0);
    let counters = ServoCounters::default();
    let frames = opts.frames;
    let production = std::thread::scope(|scope| -> Result<Production> {
        let producer = scope.spawn(|| {
            produce(
                &model,
                (schedule, style),
                primer,
                &guides,
                trajectory.as_ref(),
                (&limits, shares),
                commands,
                opts,
                stop,
                &saturated,
                tx,
            )
        });
        let t_start = Instant::now();
        let mut last_status = t_start;
        // A trajectory is the root's specification: no root locking then; a live path's frames
        // are carried unlocked (`Produced::root_given`).
        let mut osc_frames = opts.osc_out.as_deref().map(OscOut::open).transpose()?;
        let mut lock = (opts.root_lock && trajectory.is_none()).then(|| RootLock::new(DEFAULT_MAX_SLIDE_MPS));
        let mut consume = |p: Produced, report: &mut StreamReport| -> Result<()> {
            motion.root_pos.clear();
            motion.rotations.clear();
            to_motion_frame(&p.pose, &mut motion);
            let planted: Vec<bool> = p.pose.contacts.iter().copied().collect();
            match &mut lock {
                Some(lock) if p.root_given => lock.carry(&skel, &mut motion, 0, &planted),
                Some(lock) => lock.apply(&skel, &mut motion, 0, &planted),
                None => {}
            }
            let root = motion.root_pos.first().map_or([0.0; 3], |r| r.to_array());
            if let Some(o) = &mut osc_frames {
                let joints: Vec<(&str, [f64; 4])> =
                    joint_names.iter().zip(&p.pose.rotations).map(|(n, m)| (n.as_str(), quat_of(m))).collect();
                let heading_deg = p.pose.heading as f64 / 4294967296.0 * 360.0;
                let time = p.index as f64 / fps;
                o.frame(&FrameOsc { index: p.index, time, root, heading_deg, contacts: &planted, joints: &joints });
            }
            writeln!(segment.jsonl, "{}", frame_line(&p, root, &joint_names, fps))
                .with_context(|| format!("writing {}", segment.paths[0].display()))?;
            segment
                .bvh
                .push(&skel.bvh_frame(&motion, 0))
                .with_context(|| format!("writing {}", segment.paths[1].display()))?;
            segment.frames += 1;
            if let Some(max) = opts.max_file_frames {
                if segment.frames >= max {
                    // A full segment goes into OUT at once, by rename; the next one starts.
                    let next = Segment::open(stage, segment.index.map(|i| i + 1), &layout)?;
                    for f in std::mem::replace(&mut segment, next).finish()? {
                        let dest = opts.out.join(f.file_name().unwrap_or_default());
                        std::fs::rename(&f, &dest).with_context(|| format!("moving {} into place", dest.display()))?;
                        report.files.push(dest);
                    }
                    retain_segments(&mut report.files, opts.keep_files, opts.keep_bytes)?;
                }
            }
            if opts.pictures {
                append_frame(&mut gif_motion, &motion);
                gif_contacts.push(planted.clone());
                // The last `gif_frames`: dropped from the front in batches, so each frame is
                // moved a bounded number of times.
                if gif_motion.num_frames() >= 2 * gif_frames.max(1) {
                    let drop = gif_motion.num_frames() - gif_frames;
                    let j = gif_motion.num_joints();
                    gif_motion.root_pos.drain(..drop);
                    gif_motion.rotations.drain(..drop * j);
                    gif_contacts.drain(..drop);
                }
                strip.push(&motion, &planted);
            }
            if report.frames < opts.report_frames {
                report.root.push(root);
                report.frames_q.push(p.frame);
            }
            report.frames += 1;
            // Every tenth of the run, and at least every 10 s of wall time (a long run shows it
            // is alive between its tenths).
            let tenth = frames > 0 && report.frames % (frames / 10).max(1) == 0;
            if opts.progress && (tenth || last_status.elapsed() >= STATUS_INTERVAL) {
                last_status = Instant::now();
                let of = if frames > 0 { format!(" / {frames}") } else { String::new() };
                let servos = match &rig {
                    Some(_) => {
                        let c = |a: &AtomicU64| a.load(Ordering::Relaxed);
                        format!(
                            "; servos: {} ticks, {} limit hits, {} watchdog ticks, {} link errors",
                            c(&counters.ticks),
                            c(&counters.limit_hits),
                            c(&counters.watchdog_ticks),
                            c(&counters.link_errors)
                        )
                    }
                    None => String::new(),
                };
                eprintln!(
                    "  {}{of} frames ({:.0} frames/s wall, {} saturations{servos})",
                    report.frames,
                    report.frames as f64 / t_start.elapsed().as_secs_f64(),
                    saturated.load(Ordering::Relaxed)
                );
            }
            Ok(())
        };
        match &rig {
            Some(rig) => {
                let r = drive_servos(&groups, rig, opts, stage, fps, &rx, stop, &counters, &mut report, &mut consume)?;
                report.servo = Some(r);
            }
            None => {
                for p in rx.iter() {
                    if opts.realtime {
                        let deadline = t_start + Duration::from_secs_f64((p.index + 1) as f64 / fps);
                        let now = Instant::now();
                        if now > deadline {
                            report.missed_deadlines += 1;
                        } else {
                            std::thread::sleep(deadline - now);
                        }
                    }
                    consume(p, &mut report)?;
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                }
            }
        }
        drop(rx);
        producer.join().map_err(|_| anyhow::anyhow!("the streaming thread panicked"))?
    })?;
    if segment.frames > 0 || opts.max_file_frames.is_none() {
        report.files.extend(segment.finish()?);
    }
    report.generation_seconds = production.seconds;
    report.frames_per_second = report.frames as f64 / production.seconds.max(1e-9);
    report.saturations = production.saturations;
    report.projected_joints = production.projected_joints;
    report.answers = production.answers;
    if report.frames == 0 {
        if !stop.load(Ordering::Relaxed) {
            bail!("no frames were produced");
        }
        // A signal before the first frame (a servo link's soft start holds home for a second)
        // ends the run as any interrupt does, and OUT keeps the files it had: nothing replaces
        // them.
        report.files.clear();
        return Ok(report);
    }
    if opts.pictures {
        let block = model.schedules.get(schedule).map_or(0, |s| s.block);
        let caption = format!(
            "TEDI STREAM: {} FRAMES ({:.1} S), SEED {}, B = {block}, STYLE {}",
            report.frames,
            report.frames as f64 / fps,
            opts.seed,
            opts.style.as_deref().unwrap_or("any")
        );
        let strip_step = strip.step as f64 / fps;
        let pics = crate::picture::StreamPictures { skel: &skel, gif_motion: &gif_motion, gif_contacts, caption };
        report.files.extend(crate::picture::write_stream_pictures(
            stage,
            &pics,
            (&strip.motion, strip.contacts, strip_step),
            opts.gif_seconds,
        )?);
    }
    Ok(report)
}
