//! The core's side of `tedi-sim stream`: a thread that runs the streamer with the live
//! controller and decodes each frame for the writer.

use crate::commands::Commands;
use crate::stream::StreamOptions;
use anyhow::Result;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::Instant;
use tedi_core::blob::Model;
use tedi_core::decode::{Decoder, Pose};
use tedi_core::limits::JointLimits;
use tedi_core::live::{Live, Mode};
use tedi_core::stream::{Guide, Primer, Streamer, Trajectory};

/// Frame messages from the producer.
pub(crate) struct Produced {
    pub(crate) index: u64,
    pub(crate) frame: Vec<i16>,
    pub(crate) pose: Pose,
    /// The `home` command: the servos go home and hold.
    pub(crate) home: bool,
    /// The gaze servos' angles (`Live::gaze_lead`).
    pub(crate) gaze: [i64; 2],
    /// A live path gives this frame's root, or the frame is held (root locking carries it
    /// unchanged).
    pub(crate) root_given: bool,
}

/// The core's side of the stream: frames from the streamer, decoded, sent to the writer until
/// `frames` are made, the receiver hangs up or `stop` is set, issuing the commands due before
/// each frame to the live controller (`tedi_core::live`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn produce(
    model: &Model,
    (schedule, style): (usize, usize),
    primer: Primer,
    guides: &[(u64, Vec<i16>)],
    trajectory: Option<&(u64, Vec<i16>)>,
    (limits, shares): (&JointLimits, tedi_core::attention::Shares),
    mut commands: Option<Commands>,
    opts: &StreamOptions,
    stop: &AtomicBool,
    saturations: &AtomicU64,
    tx: mpsc::SyncSender<Produced>,
) -> Result<Production> {
    let c = model.dims.channels;
    let mut arena = vec![0i16; Streamer::arena_len(model)];
    let mut st = Streamer::new(model, schedule, &mut arena, primer, opts.seed).map_err(|e| anyhow::anyhow!("{e}"))?;
    st.set_limits(limits.clone());
    st.set_style(style, 0).map_err(|e| anyhow::anyhow!("--style: {e}"))?;
    for (at, f) in guides {
        st.add_guide(Guide { at: *at, frames: f }).map_err(|e| anyhow::anyhow!("guide: {e}"))?;
    }
    if let Some((at, root)) = trajectory {
        st.set_trajectory(Some(Trajectory { at: *at, root })).map_err(|e| anyhow::anyhow!("trajectory: {e}"))?;
    }
    let mut dec = Decoder::new();
    let mut secs = 0f64;
    let mut live = Box::new(Live::new());
    live.set_attention(shares);
    let mut answers = Vec::new();
    let frames = if opts.frames == 0 { usize::MAX } else { opts.frames };
    for i in 0..frames {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        if let Some((at, d)) = opts.producer_stall {
            if i == at {
                std::thread::sleep(d);
            }
        }
        if let Some(cmds) = &mut commands {
            cmds.due(
                i as u64,
                |line| {
                    let mut a = String::new();
                    match tedi_core::live::parse(line) {
                        Ok(p) => {
                            live.handle(&p.command, &mut st, model, &mut a);
                        }
                        Err(r) => Live::refuse(&r, &mut a),
                    }
                    a
                },
                &mut answers,
            );
        }
        let mut frame = vec![0i16; c];
        let root_given = live.path_covers(st.next_index());
        let t0 = Instant::now();
        let f = live.next_frame(&mut st, model, &mut frame).map_err(|e| anyhow::anyhow!("{e}"))?;
        let pose = dec.decode(model, &frame);
        // A held frame (home, rest) stands still: its root is given too.
        let root_given = root_given || matches!(live.mode(), Mode::Held | Mode::Home);
        secs += t0.elapsed().as_secs_f64();
        saturations.store(st.stats.total_saturations() + st.sampler_saturations as u64, Ordering::Relaxed);
        let gaze = live.gaze_lead();
        if tx.send(Produced { index: f.index, frame, pose, home: f.home, gaze, root_given }).is_err() {
            break;
        }
    }
    Ok(Production {
        seconds: secs,
        saturations: st.stats.total_saturations() + st.sampler_saturations as u64,
        projected_joints: st.projected_joints as u64,
        answers,
    })
}

/// What the producer reports.
pub(crate) struct Production {
    /// Spent in the core.
    pub(crate) seconds: f64,
    pub(crate) saturations: u64,
    pub(crate) projected_joints: u64,
    pub(crate) answers: Vec<String>,
}
