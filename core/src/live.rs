//! Live commands: one JSON object a line, read while the stream runs (stdin, a TCP port, a
//! UART), each answered with one line, `{"ok":...}` or `{"error":"..."}` naming what was wrong.
//! A command that cannot be met is refused whole: nothing of it is applied. The reference for
//! users (fields, units, signs, answers) is `core/COMMANDS.md`.
//!
//! | command | fields | effect |
//! |---|---|---|
//! | `guide` | `clip` (a bundled primer), `from` (its first frame, 0), `frames` (24); or `joints`: `[{"joint": "lShldr", "z": -80, "y": 10, "x": 0}, ...]` (degrees, `R = Rz Ry Rx` from the joint's rest), held `hold` frames (60), faded in and out over `fade` (24); `at` frames from now (the earliest) | a clip: the motion plans toward it (paper Algorithm 1, outside the protected blocks); `joints`: those joints' rotations are imposed on the clean frames of every slot, so the emitted frames take them |
//! | `look` | `yaw`, `pitch` (degrees, `Rx(pitch) Ry(yaw)` shared over chest, neck and head), `hold` (60), `fade` (24), `at` | the attention overlay turns the head from the next frame ([`crate::attention`]); the same turn, written as a joints guide, takes over as the network's frames take it |
//! | `gaze` | `x`, `y`, `z` (a point, metres in the figure's frame), `hold`, `fade`, `at` | `look` at the yaw and pitch that aim the head at the point |
//! | `track` | `x`, `y`, `z`, `hold` (30) | the overlay alone follows the point (up to 30 a second), let go `hold` frames after the last |
//! | `path` | `points`: `[[x, z], ...]` metres from where the figure stands, in its own frame (z ahead), `speed` (0.8 m/s, at most 2) | the root follows the polyline from the earliest guide frame on, facing along it |
//! | `home` | | the servos go home within their limits and hold; the stream waits |
//! | `rest` | | the motion streams into a calm pose (the data's mean pose, standing still) over 30 frames, then holds |
//! | `resume` | | streaming again (after `home` or `rest`) |
//! | `seed` | `value` | the noise restarts from this seed |
//! | `status` | | the frame, the mode, the style, the guides and path frames pending |
//! | `style` | `name` (one of the blob's styles; `any`: unconditioned), `fade` (30 frames), `strength` (1: as trained; up to 1.99, further from "any": livelier styles hold better, calmer motion) | the stream blends from the style (mix) it has to this one over `fade` frames from the next pass on |
//!
//! Scripts may give any command a `frame`: the output frame at which the caller issues it
//! ([`Parsed::frame`]; `tedi-sim stream --commands`).
//!
//! Guides can only be written outside the protected blocks nearest emission
//! ([`Streamer::earliest_guide_frame`]): that bounds the latency of every command but `home`,
//! `seed` and `status`. An `at` that falls inside them is refused with the earliest frame.

use crate::attention::{aim_at, binary_of_q16_deg, mat_mul, rot_about, write_rotation, Attention, Shares};
use crate::blob::{Model, MAX_CHANNELS};
use crate::decode::{cos_q30, sin_q30};
use crate::error::Error;
use crate::fixed::{isqrt_u64, round_shift};
use crate::rig::atan2_binary;
use crate::stream::{Controls, GuideFrames, LiveGuide, Streamer, Trajectory};
use core::fmt::Write;

pub use crate::command::*;

/// What the figure does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Streaming,
    /// Streaming into the rest pose; held from this output frame on.
    Resting {
        hold_from: u64,
    },
    /// The last frame held, the stream waiting.
    Held,
    /// The servos at home, the stream waiting.
    Home,
}

impl Mode {
    fn name(&self) -> &'static str {
        match self {
            Mode::Streaming => "streaming",
            Mode::Resting { .. } => "resting",
            Mode::Held => "held",
            Mode::Home => "home",
        }
    }
}

#[derive(Clone, Copy, Debug)]
enum Source {
    /// `poses[slot]`, the rotation channels of the joints in the mask (`None`: all).
    Pose { slot: usize, joints: Option<u32> },
    /// A bundled primer's frames from `from`.
    Clip { primer: usize, from: usize },
}

#[derive(Clone, Copy, Debug)]
struct Slot {
    at: u64,
    len: u32,
    source: Source,
    /// The `rest` command's guide.
    rest: bool,
    /// A `look` or `gaze` guide (a later turn cuts its hold short).
    look: bool,
    /// Joint guides: frames of fade in and out.
    fade: u32,
}

/// One output frame of [`Live::next_frame`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Frame {
    /// Output frames so far (holds count: the index is the figure's clock).
    pub index: u64,
    /// The stream's frame index (held frames repeat it).
    pub stream_index: u64,
    /// Whether the servos should be home (the `home` command).
    pub home: bool,
}

/// The controller: the live guides, the path and the mode, in fixed storage (no heap), so a
/// `static` can hold it on a microcontroller.
pub struct Live {
    slots: heapless::Vec<Slot, MAX_LIVE_GUIDES>,
    poses: [[i16; MAX_CHANNELS]; MAX_LIVE_GUIDES],
    path: [i16; 3 * MAX_PATH_FRAMES],
    path_frames: usize,
    path_at: u64,
    mode: Mode,
    held: [i16; MAX_CHANNELS],
    has_held: bool,
    out_frames: u64,
    stream_index: u64,
    attention: Attention,
    /// The last turn's target as reached within the limits, and whether they cut it short
    /// (for its answer).
    reach: ([i64; 2], bool),
}

impl Default for Live {
    fn default() -> Self {
        Live::new()
    }
}

/// Degrees (f32 from the JSON) to a binary angle; exact conversions only, so every target
/// gets the same bits.
fn binary_deg(d: f32) -> u32 {
    binary_of_q16_deg(crate::rig::q16(d))
}

/// The buffer value of channel `ch` whose raw value is nearest 0 (a root channel of a figure
/// standing still: what remains turns or moves it by less than half the channel's step).
fn still(model: &Model, ch: usize) -> i16 {
    let mut sat = 0;
    let x = crate::decode::to_channel(model, ch, 0, &mut sat);
    let raw = |v: i16| crate::decode::Decoder::raw_q16_of(model, ch, v).abs();
    [x.saturating_sub(1), x, x.saturating_add(1)].into_iter().min_by_key(|&v| raw(v)).unwrap_or(x)
}

impl Live {
    pub const fn new() -> Live {
        Live {
            slots: heapless::Vec::new(),
            poses: [[0; MAX_CHANNELS]; MAX_LIVE_GUIDES],
            path: [0; 3 * MAX_PATH_FRAMES],
            path_frames: 0,
            path_at: 0,
            mode: Mode::Streaming,
            held: [0; MAX_CHANNELS],
            has_held: false,
            out_frames: 0,
            stream_index: 0,
            attention: Attention::new(),
            reach: ([0, 0], false),
        }
    }

    /// How a turn (`look`, `gaze`, `track`) is shared between joints: [`Shares::for_rig`] on a
    /// figure, [`Shares::default_for`] otherwise. None set: the turns are refused.
    pub fn set_attention(&mut self, shares: Shares) {
        self.attention.set_shares(shares);
    }

    /// The gaze servos' angles at the last frame ([`Attention::gaze_lead`]).
    pub fn gaze_lead(&self) -> [i64; 2] {
        self.attention.gaze_lead()
    }

    /// Output frame `f`'s time, microseconds.
    fn time_us(model: &Model, f: u64) -> i64 {
        (f as i64).saturating_mul(1_000_000) / model.dims.fps.max(1) as i64
    }

    /// The output frame stream frame `f` will be emitted as (holds aside).
    fn out_frame_of(&self, st: &Streamer, f: u64) -> u64 {
        self.out_frames + f.saturating_sub(st.next_index())
    }

    /// Ends the hold of earlier `look` and `gaze` guides at stream frame `at` (they fade out
    /// from there; the overlay makes up the difference); those not begun by then go.
    fn cut_looks(&mut self, at: u64) {
        for s in self.slots.iter_mut().filter(|s| s.look && s.at < at) {
            s.len = s.len.min((at - s.at) as u32).max(1);
        }
        self.slots.retain(|s| !(s.look && s.at >= at));
    }

    /// `look` and `gaze`: the overlay turns towards `target` (Q16 degrees) from the next frame
    /// (or `at`), and the same turn is written as a joints guide that takes over.
    #[inline(never)]
    fn look_at<'c>(
        &mut self,
        st: &Streamer,
        model: &Model,
        target: [i64; 2],
        (hold, fade, at): (u32, u32, Option<u32>),
    ) -> Result<(u64, u64), Problem<'c>> {
        let shares = *self.attention.shares();
        if shares.is_empty() {
            return Err(Problem::Text("the model has no joint named head"));
        }
        let start = Self::start(st, at).map_err(Problem::Protected)?;
        let (reached, limited) = self.attention.reach(target, st.limits());
        // Everything that can refuse first: a refused look changes nothing.
        let slot = self.free_slot().map_err(Problem::Text)?;
        if at.is_some() && self.attention.waiting() {
            return Err(Problem::Text("another look waits for its frame (one at a time)"));
        }
        self.cut_looks(start);
        let pose = self.poses.get_mut(slot).ok_or(Problem::Text("no slot"))?;
        let mut sat = 0;
        for s in shares.iter().filter(|s| s.yaw != 0 || s.pitch != 0) {
            let (y, p) = (round_shift(reached[0] * s.yaw, 15), round_shift(reached[1] * s.pitch, 15));
            let m = mat_mul(&rot_about(b'x', binary_of_q16_deg(p)), &rot_about(b'y', binary_of_q16_deg(y)));
            write_rotation(model, pose, s.joint, &m, &mut sat);
        }
        let _ = self.slots.push(Slot {
            at: start,
            len: hold,
            source: Source::Pose { slot, joints: Some(shares.mask()) },
            rest: false,
            look: true,
            fade,
        });
        let release = Self::time_us(model, self.out_frame_of(st, start + hold as u64));
        match at {
            None => self.attention.turn(Self::time_us(model, self.out_frames), reached, release),
            Some(_) => self.attention.turn_later(Self::time_us(model, self.out_frame_of(st, start)), reached, release),
        }
        self.reach = (reached, limited);
        Ok((start, start + hold as u64))
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Whether a live path gives the root of stream frame `frame` (the root is then the
    /// path's specification: a writer that re-integrates the root from planted feet leaves
    /// those frames' steps alone).
    pub fn path_covers(&self, frame: u64) -> bool {
        self.path_frames > 0 && frame >= self.path_at && frame < self.path_at + self.path_frames as u64
    }

    /// Live guides pending (not yet past).
    pub fn guides(&self) -> usize {
        self.slots.len()
    }

    /// A free pose slot, or the refusal.
    fn free_slot(&self) -> Result<usize, &'static str> {
        if self.slots.is_full() {
            return Err("too many guides pending (at most 4)");
        }
        (0..MAX_LIVE_GUIDES)
            .find(|i| !self.slots.iter().any(|s| matches!(s.source, Source::Pose { slot, .. } if slot == *i)))
            .ok_or("too many guides pending (at most 4)")
    }

    /// The guide's first frame: `at` frames from now, refused inside the protected blocks.
    fn start(st: &Streamer, at: Option<u32>) -> Result<u64, u64> {
        let earliest = st.earliest_guide_frame();
        match at {
            None => Ok(earliest),
            Some(a) => {
                let f = st.next_index() + a as u64;
                if f < earliest {
                    Err(earliest)
                } else {
                    Ok(f)
                }
            }
        }
    }

    /// Applies one command and writes its answer line (with its newline) to `answer`.
    /// Returns whether it was applied.
    pub fn handle<W: Write>(&mut self, cmd: &Command, st: &mut Streamer, model: &Model, answer: &mut W) -> bool {
        let name = cmd.name();
        let r = self.apply(cmd, st, model);
        let _ = match r {
            Ok((at, until)) => {
                if name == "status" {
                    self.write_status(st, answer)
                } else if matches!(name, "look" | "gaze" | "track") {
                    let ([y, p], limited) = self.reach;
                    let _ = write!(answer, "{{\"ok\":\"{name}\",\"from\":{at},\"until\":{until},\"yaw\":");
                    let _ = write_tenths(answer, y);
                    let _ = write!(answer, ",\"pitch\":");
                    let _ = write_tenths(answer, p);
                    writeln!(answer, "{}}}", if limited { ",\"limited\":true" } else { "" })
                } else if at == u64::MAX {
                    writeln!(answer, "{{\"ok\":\"{name}\",\"mode\":\"{}\"}}", self.mode.name())
                } else {
                    writeln!(answer, "{{\"ok\":\"{name}\",\"from\":{at},\"until\":{until}}}")
                }
            }
            Err(Problem::Text(p)) => writeln!(answer, "{{\"error\":\"{name}: {p}\"}}"),
            Err(Problem::Protected(e)) => writeln!(
                answer,
                "{{\"error\":\"{name}: at falls inside the protected blocks; the earliest frame is {e}\",\"earliest\":{e}}}"
            ),
            Err(Problem::Name(p, n)) => {
                writeln!(answer, "{{\"error\":\"{}\"}}", Refusal { command: name, problem: p, name: Some(n) })
            }
            Err(Problem::Style(n)) => {
                let refusal = Refusal { command: name, problem: "no style named", name: Some(n) };
                let _ = write!(answer, "{{\"error\":\"{refusal}; this model has");
                if let Some(t) = &model.styles {
                    t.names().enumerate().for_each(|(i, n)| {
                        let _ = write!(answer, "{} {n}", if i == 0 { ":" } else { "," });
                    });
                }
                writeln!(answer, "\"}}")
            }
        };
        r.is_ok()
    }

    /// Writes a refusal of a line that did not parse.
    pub fn refuse<W: Write>(refusal: &Refusal, answer: &mut W) {
        let _ = writeln!(answer, "{{\"error\":\"{refusal}\"}}");
    }

    fn write_status<W: Write>(&self, st: &Streamer, w: &mut W) -> core::fmt::Result {
        let left = (self.path_at + self.path_frames as u64).saturating_sub(st.next_index().max(self.path_at));
        writeln!(
            w,
            "{{\"ok\":\"status\",\"frame\":{},\"stream_frame\":{},\"mode\":\"{}\",\"style\":\"{}\",\"guides\":{},\"path_frames_left\":{},\"earliest_guide\":{}}}",
            self.out_frames,
            st.next_index(),
            self.mode.name(),
            st.style_name(),
            self.slots.len(),
            if self.path_frames > 0 { left } else { 0 },
            st.earliest_guide_frame()
        )
    }

    /// `Ok((from, until))` of the frames it acts on (`u64::MAX` for a mode change).
    fn apply<'c>(&mut self, cmd: &Command<'c>, st: &mut Streamer, model: &Model) -> Result<(u64, u64), Problem<'c>> {
        let c = model.dims.channels;
        match cmd {
            Command::Clip { clip, from, frames, at } => {
                let primer = model.primer_index(clip).ok_or(Problem::Name("no bundled clip named", clip))?;
                let len = model.primers.get(primer).map_or(0, |p| p.frames.len() / c.max(1));
                if *from as usize + *frames as usize > len {
                    return Err(Problem::Text("from + frames reaches past the clip (64 frames)"));
                }
                if self.slots.is_full() {
                    return Err(Problem::Text("too many guides pending (at most 4)"));
                }
                let start = Self::start(st, *at).map_err(Problem::Protected)?;
                let _ = self.slots.push(Slot {
                    at: start,
                    len: *frames,
                    source: Source::Clip { primer, from: *from as usize },
                    rest: false,
                    look: false,
                    fade: 0,
                });
                Ok((start, start + *frames as u64))
            }
            Command::Joints { joints, hold, fade, at } => {
                // Everything checked before anything is written.
                let mut mask = 0u32;
                for r in joints {
                    let j = model.joints.iter().position(|m| m.name() == r.joint);
                    let j = j.filter(|&j| j > 0 && j < 32).ok_or(Problem::Name("no joint to guide named", r.joint))?;
                    mask |= 1 << j;
                }
                let slot = self.free_slot().map_err(Problem::Text)?;
                let start = Self::start(st, *at).map_err(Problem::Protected)?;
                let pose = self.poses.get_mut(slot).ok_or(Problem::Text("no slot"))?;
                for r in joints {
                    let j = model.joints.iter().position(|m| m.name() == r.joint).unwrap_or(0);
                    let m = mat_mul(
                        &mat_mul(&rot_about(b'z', binary_deg(r.z)), &rot_about(b'y', binary_deg(r.y))),
                        &rot_about(b'x', binary_deg(r.x)),
                    );
                    write_rotation(model, pose, j, &m, &mut 0);
                }
                let _ = self.slots.push(Slot {
                    at: start,
                    len: *hold,
                    source: Source::Pose { slot, joints: Some(mask) },
                    rest: false,
                    look: false,
                    fade: *fade,
                });
                Ok((start, start + *hold as u64))
            }
            Command::Look { yaw, pitch, hold, fade, at } => {
                let q16 = crate::rig::q16;
                self.look_at(st, model, [q16(*yaw), q16(*pitch)], (*hold, *fade, *at))
            }
            Command::Gaze { point, hold, fade, at } => {
                let target = self.aim(model, point)?;
                self.look_at(st, model, target, (*hold, *fade, *at))
            }
            Command::Track { point, hold } => {
                let target = self.aim(model, point)?;
                let (reached, limited) = self.attention.reach(target, st.limits());
                let next = st.next_index();
                self.cut_looks(next);
                let now = self.out_frames;
                let release = Self::time_us(model, now + *hold as u64);
                self.attention.turn(Self::time_us(model, now), reached, release);
                self.reach = (reached, limited);
                Ok((next, next + *hold as u64))
            }
            Command::Path { points, speed } => {
                let start = st.earliest_guide_frame();
                let n = self.plan_path(model, points, *speed)?;
                self.path_at = start;
                self.path_frames = n;
                Ok((start, start + n as u64))
            }
            Command::Rest => {
                let slot = self.free_slot().map_err(Problem::Text)?;
                let start = st.earliest_guide_frame();
                let pose = self.poses.get_mut(slot).ok_or(Problem::Text("no slot"))?;
                // The data's mean pose (normalised zeros), standing still (zero root motion).
                pose.fill(0);
                for (ch, x) in pose.iter_mut().enumerate().take(3) {
                    *x = still(model, ch);
                }
                let _ = self.slots.push(Slot {
                    at: start,
                    len: REST_FRAMES,
                    source: Source::Pose { slot, joints: None },
                    rest: true,
                    look: false,
                    fade: 0,
                });
                let hold_from = self.out_frames + (start + REST_FRAMES as u64).saturating_sub(st.next_index());
                self.mode = Mode::Resting { hold_from };
                Ok((start, start + REST_FRAMES as u64))
            }
            Command::Home => {
                self.mode = Mode::Home;
                Ok((u64::MAX, 0))
            }
            Command::Resume => {
                if self.mode == Mode::Streaming {
                    return Err(Problem::Text("already streaming"));
                }
                if matches!(self.mode, Mode::Resting { .. }) {
                    // The rest guide goes: the stream carries on as it was.
                    self.slots.retain(|s| !s.rest);
                }
                self.mode = Mode::Streaming;
                Ok((u64::MAX, 0))
            }
            Command::Seed(v) => {
                st.reseed(*v);
                Ok((st.next_index(), st.next_index()))
            }
            Command::Status => Ok((0, 0)),
            Command::Style { name, fade, strength } => {
                // "any" is every model's (the unconditioned network); other names need a table.
                let i = match &model.styles {
                    Some(t) => t.index(name).ok_or(Problem::Style(name))?,
                    None if *name == "any" => 0,
                    None => return Err(Problem::Text("this model has no styles (only any)")),
                };
                // An exact conversion (Q15 of an f32 within 0..1.99), the same bits on every part.
                let w = crate::rig::q16(*strength) >> 1;
                let mix = crate::style::StyleMix::strong(i, w.clamp(0, u16::MAX as i64) as u16);
                let from = st.set_style_mix(mix, *fade).map_err(|_| Problem::Style(name))?;
                Ok((from, from + *fade as u64))
            }
        }
    }

    /// The turn that aims the head at `point` (metres, the figure's frame).
    fn aim<'c>(&self, model: &Model, point: &[f32; 3]) -> Result<[i64; 2], Problem<'c>> {
        let head = model.joints.iter().position(|m| m.name() == "head").filter(|&j| j > 0);
        let head = head.ok_or(Problem::Text("the model has no joint named head"))?;
        let q16 = crate::rig::q16;
        Ok(aim_at(model, head, [q16(point[0]), q16(point[1]), q16(point[2])]))
    }

    /// Resamples the polyline from the figure (0, 0, facing +z) through `points` at `speed`
    /// into root channels (`tedi_motion::trajectory::trajectory_root_channels`'s, in integers);
    /// returns the frames.
    fn plan_path<'c>(&mut self, model: &Model, points: &[[f32; 2]], speed: f32) -> Result<usize, Problem<'c>> {
        let q16 = crate::rig::q16;
        let fps = model.dims.fps.max(1) as i64;
        let step = (q16(speed) / fps).max(1); // Q16 metres per frame
        let mut pts: heapless::Vec<(i64, i64), { MAX_WAYPOINTS + 1 }> = heapless::Vec::new();
        let _ = pts.push((0, 0));
        for p in points {
            let _ = pts.push((q16(p[0]), q16(p[1])));
        }
        let seg_len = |a: (i64, i64), b: (i64, i64)| isqrt_u64(((b.0 - a.0).pow(2) + (b.1 - a.1).pow(2)) as u64) as i64;
        let segments = || pts.windows(2).filter_map(|w| if let [a, b] = *w { Some((a, b)) } else { None });
        let total: i64 = segments().map(|(a, b)| seg_len(a, b)).sum();
        let n = (total / step + 2) as usize;
        if n > MAX_PATH_FRAMES {
            return Err(Problem::Text("too long: at this speed the path needs more than 600 frames (20 s)"));
        }
        // Positions along the polyline at k * step.
        let at = |s: i64| -> (i64, i64) {
            let mut left = s;
            for (a, b) in segments() {
                let l = seg_len(a, b);
                if left <= l && l > 0 {
                    return (a.0 + (b.0 - a.0) * left / l, a.1 + (b.1 - a.1) * left / l);
                }
                left -= l;
            }
            pts.last().copied().unwrap_or((0, 0))
        };
        let mut sat = 0;
        // The turn per frame the angular-velocity channel holds (nine tenths of its i16 range,
        // within half a turn): a corner is turned over several frames at that rate, while the
        // position follows the polyline exactly (the figure side-steps through the turn).
        let turn = |x: i16| {
            let raw = crate::decode::Decoder::raw_q16_of(model, 0, x).clamp(-205_887, 205_887) * 9 / 10;
            crate::decode::binary_angle(raw) as i32
        };
        let (max_left, max_right) = (turn(i16::MIN), turn(i16::MAX));
        let (mut heading, mut prev) = (0u32, (0i64, 0i64));
        for k in 0..n {
            let p = at(k as i64 * step);
            let (dx, dz) = if k == 0 { (0, 0) } else { (p.0 - prev.0, p.1 - prev.1) };
            prev = p;
            // atan2(dx, dz): the heading from +z towards +x; held through stops (< 0.1 mm).
            let want = if dx.abs() + dz.abs() > 7 { atan2_binary(dx, dz) as u32 } else { heading };
            let w = if k == 0 { 0 } else { (want.wrapping_sub(heading) as i32).clamp(max_left, max_right) };
            // Binary angle to Q16 radians: w 2 pi 2^16 / 2^32, 2 pi 2^16 = 411775; the heading
            // then advances by what the decoder will read back from the channel.
            let w_ch = crate::decode::to_channel(model, 0, round_shift(w as i64 * 411_775, 32), &mut sat);
            heading =
                heading.wrapping_add(crate::decode::binary_angle(crate::decode::Decoder::raw_q16_of(model, 0, w_ch)));
            let (s, c) = (sin_q30(heading), cos_q30(heading));
            let raw = [round_shift(c * dx - s * dz, 30), round_shift(s * dx + c * dz, 30)];
            if let Some(x) = self.path.get_mut(3 * k) {
                *x = w_ch;
            }
            for (ch, v) in raw.iter().enumerate() {
                if let Some(x) = self.path.get_mut(3 * k + 1 + ch) {
                    *x = crate::decode::to_channel(model, 1 + ch, *v, &mut sat);
                }
            }
        }
        if sat > 0 {
            return Err(Problem::Text("too fast: a step does not fit the root channels"));
        }
        Ok(n)
    }

    /// The next output frame: streamed with the live guides and path, or the held frame.
    ///
    /// # Errors
    /// The streamer's ([`Streamer::next_frame_with`]).
    pub fn next_frame(&mut self, st: &mut Streamer, model: &Model, out: &mut [i16]) -> Result<Frame, Error> {
        let c = model.dims.channels;
        let index = self.out_frames;
        if let Mode::Resting { hold_from } = self.mode {
            if index >= hold_from {
                self.mode = Mode::Held;
            }
        }
        let holding = matches!(self.mode, Mode::Held | Mode::Home);
        if holding && self.has_held {
            if let (Some(o), Some(h)) = (out.get_mut(..c), self.held.get(..c)) {
                o.copy_from_slice(h);
            }
            // Held still: no turning, no steps (the root channels' values nearest raw 0).
            for (ch, v) in out.iter_mut().enumerate().take(3) {
                *v = still(model, ch);
            }
            if self.mode == Mode::Held {
                let t = Self::time_us(model, index);
                self.attention.apply(model, t, out, st.limits());
            }
        } else {
            let mut guides: heapless::Vec<LiveGuide, MAX_LIVE_GUIDES> = heapless::Vec::new();
            for s in &self.slots {
                let pose = |i: usize| self.poses.get(i).and_then(|p| p.get(..c)).unwrap_or(&[]);
                let frames = match s.source {
                    Source::Pose { slot, .. } => GuideFrames::Held(pose(slot)),
                    Source::Clip { primer, from } => GuideFrames::Blob(
                        model.primers.get(primer).map(|p| p.frames.skip(from * c)).unwrap_or_default(),
                    ),
                };
                let joints = match s.source {
                    Source::Pose { joints, .. } => joints,
                    Source::Clip { .. } => None,
                };
                let _ = guides.push(LiveGuide { at: s.at, len: s.len, frames, joints, fade: s.fade });
            }
            let trajectory = (self.path_frames > 0)
                .then(|| Trajectory { at: self.path_at, root: self.path.get(..3 * self.path_frames).unwrap_or(&[]) });
            let controls = Controls { guides: &guides, trajectory };
            self.stream_index = st.next_frame_with(&controls, out)?;
            if let (Some(h), Some(o)) = (self.held.get_mut(..c), out.get(..c)) {
                h.copy_from_slice(o);
                self.has_held = true;
            }
            // The turn goes on the emitted frame only: the held copy and the buffer stay the
            // network's.
            let t = Self::time_us(model, index);
            self.attention.apply(model, t, out, st.limits());
            // Guides and a path wholly in the past free their storage.
            let next = st.next_index();
            self.slots.retain(|s| s.at + s.len as u64 + s.fade as u64 > next);
            if self.path_frames > 0 && self.path_at + self.path_frames as u64 <= next {
                self.path_frames = 0;
            }
        }
        self.out_frames += 1;
        Ok(Frame { index, stream_index: self.stream_index, home: self.mode == Mode::Home })
    }
}

/// Q16 degrees as degrees with one decimal.
fn write_tenths<W: Write>(w: &mut W, v: i64) -> core::fmt::Result {
    let t = round_shift(v * 10, 16);
    write!(w, "{}{}.{}", if t < 0 { "-" } else { "" }, t.abs() / 10, t.abs() % 10)
}

/// Why [`Live::handle`] refused a command.
enum Problem<'c> {
    Text(&'static str),
    /// `at` inside the protected blocks; the earliest frame allowed.
    Protected(u64),
    Name(&'static str, &'c str),
    /// A style the blob does not have.
    Style(&'c str),
}
