//! The streamer (paper §3.4) on a caller-supplied arena: a ring buffer of `window` frames,
//! `history` clean frames then `slots` blocks of `block` frames at increasing noise levels.
//! One [`Streamer::step`] is one network pass:
//! 1. x0 = net(buffer);
//! 2. every noisy frame moves one level down by the DDPM posterior (per position coefficients
//!    from the blob, noise from [`Gaussian`]); the first block reaches level 0 and is emitted;
//! 3. the ring start advances by one block (no copying): the emitted frames become the newest
//!    history frames, the oldest frames' storage takes fresh noise at the back;
//! 4. guides and the trajectory are written, noised to each frame's level, outside the
//!    `protect` blocks nearest emission (Algorithm 1).
//!
//! With joint limits set ([`Streamer::set_limits`], rig-aware sampling), step 1's clean frames
//! are projected into them ([`crate::limits`]) before step 2.
//!
//! The order of noise draws is the float sampler's (`tedi-weights`' `Sampler`), so the two can
//! be run on the same noise and compared.

use crate::arena::Regions;
use crate::blob::{Model, ScheduleView};
use crate::error::Error;
use crate::fixed::{clamp_i16, round_shift, Requant};
use crate::limits::JointLimits;
use crate::net::{forward, Stats};
use crate::noise::{Gaussian, NOISE_FRAC_BITS};
use crate::style::{StyleBlend, StyleMix};

pub const MAX_GUIDES: usize = 8;
/// Blocks nearest emission that guides and trajectories leave alone (as the float sampler).
pub const DEFAULT_PROTECT: usize = 4;

/// Frames (normalised, buffer format, frame-major) to appear from output frame `at` on.
#[derive(Clone, Copy, Debug)]
pub struct Guide<'g> {
    pub at: u64,
    pub frames: &'g [i16],
}

/// Root-channel targets (angular velocity, x and z displacement; buffer format), three per
/// output frame from `at` on.
#[derive(Clone, Copy, Debug)]
pub struct Trajectory<'g> {
    pub at: u64,
    pub root: &'g [i16],
}

/// Where a live guide's frames come from.
#[derive(Clone, Copy, Debug)]
pub enum GuideFrames<'c> {
    /// One frame (the model's channels), held for the guide's length.
    Held(&'c [i16]),
    /// The guide's length of frames, frame-major.
    Clip(&'c [i16]),
    /// Frames of the blob (a bundled primer), frame-major, from the first.
    Blob(crate::blob::I16s<'c>),
}

/// A guide given for one pass ([`Controls`]): `len` frames from output frame `at`.
///
/// - `joints: None`: whole frames, written noised to each slot's level outside the protected
///   blocks (paper Algorithm 1, as [`Streamer::add_guide`]): the motion plans toward them.
/// - `joints: Some(mask)`: only the rotation channels of the joints in `mask` (bit j for
///   joint j), imposed on the predicted clean frames of every noisy slot before the posterior
///   step (as the rig's limits are, which still apply after them): the emitted frames take
///   them exactly, but for `fade` frames at each end, where they blend with the network's.
#[derive(Clone, Copy, Debug)]
pub struct LiveGuide<'c> {
    pub at: u64,
    pub len: u32,
    pub frames: GuideFrames<'c>,
    pub joints: Option<u32>,
    /// Joint guides: frames at each end over which the imposition fades in and out
    /// linearly, so the motion enters and leaves the pose smoothly (the fade out follows the
    /// last frame).
    pub fade: u32,
}

impl LiveGuide<'_> {
    /// The frame after its last effect (its release included).
    pub fn end(&self) -> u64 {
        self.at + self.len as u64 + if self.joints.is_some() { self.fade as u64 } else { 0 }
    }

    /// Value of channel `ch` of guide frame `f` (`f < len`).
    fn value(&self, f: usize, c: usize, ch: usize) -> i16 {
        let v = match self.frames {
            GuideFrames::Held(x) => x.get(ch).copied(),
            GuideFrames::Clip(x) => x.get(f * c + ch).copied(),
            GuideFrames::Blob(x) => (f * c + ch < x.len()).then(|| x.get(f * c + ch)),
        };
        crate::guaranteed(v, 0)
    }

    /// Whether the guide has values for its whole length.
    fn fits(&self, c: usize) -> bool {
        let n = self.len as usize;
        match self.frames {
            GuideFrames::Held(x) => x.len() == c,
            GuideFrames::Clip(x) => x.len() == n * c,
            GuideFrames::Blob(x) => x.len() >= n * c,
        }
    }
}

/// Controls that hold for one call ([`Streamer::next_frame_with`]): a controller's own guides
/// and trajectory, which change while the stream runs (`crate::live`). They are written with
/// the streamer's own ([`Streamer::add_guide`]), after them; a trajectory here replaces the
/// streamer's.
#[derive(Clone, Copy, Debug, Default)]
pub struct Controls<'c> {
    pub guides: &'c [LiveGuide<'c>],
    pub trajectory: Option<Trajectory<'c>>,
}

/// What primes the buffer.
#[derive(Clone, Copy, Debug)]
pub enum Primer<'p> {
    /// A primer bundled in the blob, by index.
    Bundled(usize),
    /// `window x channels` normalised frames in the buffer format.
    Frames(&'p [i16]),
}

pub struct Streamer<'m, 'a, 'r, 'g> {
    model: &'m Model<'a>,
    sched: &'m ScheduleView<'a>,
    regions: Regions,
    arena: &'r mut [i16],
    start: usize,
    /// Output frame index of buffer position `history` (the next frame a pass emits).
    emitted: u64,
    /// Emitted frames not yet handed out by [`Streamer::next_frame`].
    pending: usize,
    noise: Gaussian,
    guides: heapless::Vec<Guide<'g>, MAX_GUIDES>,
    trajectory: Option<Trajectory<'g>>,
    limits: JointLimits,
    pub protect: usize,
    controls_due: bool,
    has_x0: bool,
    pub stats: Stats,
    /// Saturations in the posterior update and control writes (outside the network).
    pub sampler_saturations: u32,
    /// Joints of clean frames moved into the limits ([`Streamer::set_limits`]).
    pub projected_joints: u32,
    /// The style (mix) the passes condition on ([`Streamer::set_style`]).
    style: StyleBlend,
}

/// Writes the joint guides covering output frame `frame` into a clean frame `x0`: the rotation
/// channels (from `rot`, six a joint) of the joints in each guide's mask.
fn impose(guides: &[LiveGuide], frame: u64, rot: usize, joints: usize, c: usize, x0: &mut [i16]) {
    for g in guides.iter().filter(|g| frame >= g.at && frame < g.end()) {
        let Some(mask) = g.joints else { continue };
        let f = (frame - g.at) as usize;
        let (len, fade) = (g.len.max(1) as usize, g.fade as usize);
        // The guide's weight rises by 1/(fade+1) a frame to 1, and after its last frame falls
        // the same way (the last frame's values).
        // A guide held for less than its fade (a look cut short by the next) falls from the
        // weight it had reached, not from 1.
        let (src, w, n) = if f >= len {
            (len - 1, (len + fade - f).min(len) as i64, fade as i64 + 1)
        } else if f < fade {
            (f, f as i64 + 1, fade as i64 + 1)
        } else {
            (f, 1, 1)
        };
        for j in (0..joints.min(32)).filter(|j| mask & (1 << j) != 0) {
            for ch in rot + 6 * j..rot + 6 * j + 6 {
                if let Some(v) = x0.get_mut(ch) {
                    let t = g.value(src, c, ch) as i64;
                    *v = (*v as i64 + (t - *v as i64) * w / n) as i16;
                }
            }
        }
    }
}

#[inline]
fn q30(c: i32, v: i32) -> i64 {
    c as i64 * v as i64
}

/// One slot's DDPM posterior step, the definition: `x_t <- clamp_i16(round_shift(c0 x0 + ct x_t
/// + sigma e, 30))` with `e` a fresh Q12 draw (none when `sigma` is 0), the coefficients Q30.
pub(crate) fn posterior_row_reference(
    xs: &mut [i16],
    x0: &[i16],
    [c0, ct, sg]: [i32; 3],
    g: &mut Gaussian,
    sat: &mut u32,
) {
    for (xt, &x0v) in xs.iter_mut().zip(x0) {
        let e = if sg != 0 { g.next_q12() } else { 0 };
        let v = round_shift(q30(c0, x0v as i32) + q30(ct, *xt as i32) + q30(sg, e as i32), 30);
        *xt = clamp_i16(v, sat);
    }
}

/// [`posterior_row_reference`]'s values, draws and clamp count, as the streamer runs it
/// (checked on the part by [`crate::check::check_posterior`]).
pub(crate) fn posterior_row(xs: &mut [i16], x0: &[i16], [c0, ct, sg]: [i32; 3], g: &mut Gaussian, sat: &mut u32) {
    if [c0, ct, sg].iter().any(|v| v.unsigned_abs() > 1 << 30) {
        return posterior_row_reference(xs, x0, [c0, ct, sg], g, sat);
    }
    // The usual case, the same values: with |coefficients| <= 2^30 the sum is below 2^47 and
    // the rounded shift below 2^17 (`tedi_kernels::posterior_noise`, assembly on Armv7E-M),
    // the generator's words drawn a chunk at a time (a loop of the generator alone keeps its
    // state in registers). The noiseless last level draws none: its words stay zero, times a
    // zero sigma.
    let mut words = [0u32; 32];
    let n = xs.len().min(x0.len());
    let (xs, x0) = (xs.get_mut(..n).unwrap_or(&mut []), x0.get(..n).unwrap_or(&[]));
    for (xs, x0) in xs.chunks_mut(words.len()).zip(x0.chunks(words.len())) {
        let words = words.get_mut(..xs.len()).unwrap_or(&mut []);
        if sg != 0 {
            g.fill_words(words);
        }
        match tedi_kernels::posterior_noise(xs, x0, words, [c0, ct, sg], &crate::noise::TAIL) {
            Ok(c) => *sat = sat.saturating_add(c),
            Err(e) => debug_assert!(false, "posterior: kernel refused {e:?}"),
        }
    }
}

impl<'m, 'a, 'r, 'g> Streamer<'m, 'a, 'r, 'g> {
    /// Arena elements (i16) this model needs: also `model.dims.arena_len`.
    pub fn arena_len(model: &Model) -> usize {
        Regions::of(&model.dims, model.schedules.iter().map(|s| s.block).max().unwrap_or(1)).total
    }

    /// A streamer on `arena`, primed with `primer` noised by the schedule's ramp.
    ///
    /// # Errors
    /// [`Error::NoSuchSchedule`], [`Error::ArenaTooSmall`] (fewer than
    /// [`Streamer::arena_len`] elements), [`Error::NoSuchPrimer`], [`Error::PrimerLength`].
    pub fn new(
        model: &'m Model<'a>,
        schedule: usize,
        arena: &'r mut [i16],
        primer: Primer,
        seed: u64,
    ) -> Result<Self, Error> {
        let sched = model.schedule(schedule)?;
        let regions = Regions::of(&model.dims, model.schedules.iter().map(|s| s.block).max().unwrap_or(1));
        if arena.len() < regions.total {
            return Err(Error::ArenaTooSmall { needed: regions.total, provided: arena.len() });
        }
        let (k, c) = (model.dims.window, model.dims.channels);
        let mut s = Streamer {
            model,
            sched,
            regions,
            arena,
            start: 0,
            emitted: 0,
            pending: 0,
            noise: Gaussian::new(seed),
            guides: heapless::Vec::new(),
            trajectory: None,
            limits: JointLimits::new(),
            protect: DEFAULT_PROTECT,
            controls_due: true,
            has_x0: false,
            stats: Stats::default(),
            sampler_saturations: 0,
            projected_joints: 0,
            style: StyleBlend::default(),
        };
        let frames = match primer {
            Primer::Bundled(i) => {
                model.primers.get(i).ok_or(Error::NoSuchPrimer { index: i, available: model.primers.len() })?.frames
            }
            Primer::Frames(f) => {
                if f.len() != k * c {
                    return Err(Error::PrimerLength { found: f.len(), expected: k * c });
                }
                // Copy first, noise below: one code path for both sources.
                if let Some(dst) = s.arena.get_mut(s.regions.ring..s.regions.ring + k * c) {
                    dst.copy_from_slice(f);
                }
                crate::blob::I16s::default()
            }
        };
        let mut sat = 0;
        for p in 0..k {
            let (a, n) = (sched.noise_a.get(p), sched.noise_s.get(p));
            for ch in 0..c {
                let i = s.regions.ring + p * c + ch;
                let x = if frames.is_empty() { s.arena.get(i).copied().unwrap_or(0) } else { frames.get(p * c + ch) };
                let e = s.noise.next_q12();
                let v = round_shift(q30(a, x as i32) + q30(n, e as i32), 30);
                if let Some(dst) = s.arena.get_mut(i) {
                    *dst = clamp_i16(v, &mut sat);
                }
            }
        }
        s.sampler_saturations = sat;
        Ok(s)
    }

    fn sched(&self) -> &'m ScheduleView<'a> {
        self.sched
    }

    pub fn block(&self) -> usize {
        self.sched().block
    }

    /// Index of the next frame [`Streamer::next_frame`] returns.
    pub fn next_index(&self) -> u64 {
        self.emitted - self.pending as u64
    }

    /// Adds a guide (Algorithm 1): its frames are written, noised to each slot's level,
    /// outside the protected blocks from the next pass on.
    ///
    /// # Errors
    /// [`Error::GuideLength`] (not a whole number of frames of the model's channels),
    /// [`Error::GuideOutOfRange`] (it ends before the next frame), [`Error::TooManyGuides`].
    pub fn add_guide(&mut self, g: Guide<'g>) -> Result<(), Error> {
        let c = self.model.dims.channels;
        if g.frames.is_empty() || g.frames.len() % c != 0 {
            return Err(Error::GuideLength { values: g.frames.len(), channels: c });
        }
        let n = g.frames.len() / c;
        let end = g.at.checked_add(n as u64);
        if end.is_none_or(|e| e <= self.emitted) {
            return Err(Error::GuideOutOfRange { at: g.at, frames: n, next_frame: self.emitted });
        }
        // Guides that are entirely in the past free their slot.
        self.guides.retain(|h| h.at + (h.frames.len() / c) as u64 > self.emitted);
        self.guides.push(g).map_err(|_| Error::TooManyGuides { max: MAX_GUIDES })
    }

    /// Sets (or clears) the root trajectory.
    ///
    /// # Errors
    /// [`Error::TrajectoryLength`] (not three values per frame), [`Error::GuideOutOfRange`]
    /// (its frame range overflows).
    pub fn set_trajectory(&mut self, t: Option<Trajectory<'g>>) -> Result<(), Error> {
        if let Some(t) = &t {
            if t.root.is_empty() || t.root.len() % 3 != 0 {
                return Err(Error::TrajectoryLength { values: t.root.len() });
            }
            if t.at.checked_add((t.root.len() / 3) as u64).is_none() {
                return Err(Error::GuideOutOfRange { at: t.at, frames: t.root.len() / 3, next_frame: self.emitted });
            }
        }
        self.trajectory = t;
        Ok(())
    }

    /// Switches the style the passes condition on (an index of the blob's style table, 0 is
    /// "any": unstyled), blending linearly from the mix as it stands to `style` over `fade`
    /// output frames (at most 65,535) from the next frame a pass emits (0: at once). Returns
    /// that frame.
    ///
    /// # Errors
    /// [`Error::NoSuchStyle`] when the blob has no such style (or no style table).
    pub fn set_style(&mut self, style: usize, fade: u32) -> Result<u64, Error> {
        // "any" (0) is every blob's, a style table or not.
        let available = self.model.styles.as_ref().map_or(0, |t| t.len());
        if style >= available.max(1) {
            return Err(Error::NoSuchStyle { index: style, available });
        }
        self.set_style_mix(StyleMix::pure(style), fade)
    }

    /// [`Streamer::set_style`] to any mix of the blob's styles (a blend of several, or one at
    /// a strength other than one, [`StyleMix::strong`]).
    ///
    /// # Errors
    /// [`Error::NoSuchStyle`] when the mix weighs a style the blob does not have.
    pub fn set_style_mix(&mut self, to: StyleMix, fade: u32) -> Result<u64, Error> {
        let available = self.model.styles.as_ref().map_or(0, |t| t.len());
        if let Some(index) = to.weights.iter().rposition(|&w| w != 0).filter(|&i| i > 0) {
            if index >= available {
                return Err(Error::NoSuchStyle { index, available });
            }
        }
        let from = self.style.mix_at(self.emitted);
        let fade = fade.min(u16::MAX as u32);
        self.style = StyleBlend { from, to, start: self.emitted, fade };
        Ok(self.emitted)
    }

    /// The style mix the next pass conditions on.
    pub fn style_mix(&self) -> StyleMix {
        self.style.mix_at(self.emitted)
    }

    /// The style last asked for ([`Streamer::set_style`]; 0, "any", before any; of a mix, the
    /// one weighed most).
    pub fn style(&self) -> usize {
        self.style.to.dominant()
    }

    /// The name of the style last asked for ("any" without a style table).
    pub fn style_name(&self) -> &'a str {
        self.model.styles.as_ref().map_or("any", |t| t.name(self.style()))
    }

    /// Whether a style blend is still under way at the next pass.
    pub fn style_blending(&self) -> bool {
        !self.style.done_at(self.emitted)
    }

    /// Sets the joint limits every pass projects its clean frames into (an empty set: none).
    pub fn set_limits(&mut self, limits: JointLimits) {
        self.limits = limits;
    }

    /// The joint limits set ([`Streamer::set_limits`]).
    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// The motion buffer as it stands (`window x channels`, buffer format, frame-major, in
    /// logical order: the history first, then the noisy blocks from the nearest to emission
    /// on). After a pass it is exactly what the next pass reads (guides and the trajectory
    /// written); before the first pass, the first pass writes them itself.
    ///
    /// # Errors
    /// [`Error::OutputTooShort`] when `out` holds fewer than `window x channels` values.
    pub fn buffer(&self, out: &mut [i16]) -> Result<(), Error> {
        let (k, c) = (self.model.dims.window, self.model.dims.channels);
        if out.len() < k * c {
            return Err(Error::OutputTooShort { needed: k * c, provided: out.len() });
        }
        for (t, dst) in out.chunks_exact_mut(c).take(k).enumerate() {
            let row = self.regions.ring + ((self.start + t) % k) * c;
            if let Some(src) = self.arena.get(row..row + c) {
                dst.copy_from_slice(src);
            }
        }
        Ok(())
    }

    /// One network pass: emits `block` frames into `out` (buffer format, frame-major) and
    /// returns how many.
    ///
    /// # Errors
    /// [`Error::OutputTooShort`] when `out` holds fewer than `block x channels` values.
    pub fn step(&mut self, out: &mut [i16]) -> Result<usize, Error> {
        let (b, c) = (self.sched.block, self.model.dims.channels);
        if out.len() < b * c {
            return Err(Error::OutputTooShort { needed: b * c, provided: out.len() });
        }
        self.pass(&Controls::default());
        let src = self.regions.pending;
        if let (Some(o), Some(p)) = (out.get_mut(..b * c), self.arena.get(src..src + b * c)) {
            o.copy_from_slice(p);
        }
        self.pending = 0;
        Ok(b)
    }

    /// The pass itself; the emitted block goes to the arena's pending area.
    fn pass(&mut self, extra: &Controls) {
        let (k, c) = (self.model.dims.window, self.model.dims.channels);
        let sched = self.sched;
        let (h, b) = (sched.history, sched.block);
        if self.controls_due {
            self.apply_controls(extra);
            self.controls_due = false;
        }
        let regions = self.regions;
        let start = self.start;
        let noise = &mut self.noise;
        let limits = &self.limits;
        let emitted = self.emitted;
        let joints = self.model.dims.joints;
        let rot = crate::layout::FeatureLayout::new(joints, self.model.dims.contacts).rotations();
        let mut sat = 0u32;
        let mut moved = 0u32;
        let mut projected = [0i16; crate::blob::MAX_CHANNELS];
        let mix = self.style.mix_at(emitted);
        forward(self.model, sched, Some(&mix), &regions, self.arena, start, &mut self.stats, |t, x0, arena| {
            if let (Some(dst), Some(src)) =
                (arena.get_mut(regions.x0_root + 3 * t..regions.x0_root + 3 * t + 3), x0.get(..3))
            {
                dst.copy_from_slice(src);
            }
            if t < h {
                return;
            }
            let (c0, ct, sg) = (sched.post_c0.get(t), sched.post_ct.get(t), sched.post_sigma.get(t));
            let row = regions.ring + ((start + t) % k) * c;
            // The generator in a local for the row, so its state stays in registers.
            let mut g = noise.clone();
            let frame = emitted + (t - h) as u64;
            let imposed = extra.guides.iter().any(|g| g.joints.is_some() && frame >= g.at && frame < g.end());
            let x0 = match projected.get_mut(..x0.len()) {
                Some(p) if imposed || !limits.is_empty() => {
                    p.copy_from_slice(x0);
                    if imposed {
                        impose(extra.guides, frame, rot, joints, c, p);
                    }
                    moved = moved.saturating_add(limits.project(p, &mut sat));
                    &*p
                }
                _ => x0,
            };
            if let Some(xs) = arena.get_mut(row..row + c) {
                posterior_row(xs, x0, [c0, ct, sg], &mut g, &mut sat);
            }
            *noise = g;
        });
        self.has_x0 = true;
        self.projected_joints = self.projected_joints.saturating_add(moved);
        // A trajectory is the specification of the root: emitted frames take it exactly (the
        // level-0 case of writing targets noised to each frame's level).
        if let Some(t) = extra.trajectory.as_ref().or(self.trajectory.as_ref()) {
            for f in 0..b {
                let frame = self.emitted + f as u64;
                let n = (t.root.len() / 3) as u64;
                if frame >= t.at && frame < t.at + n {
                    let i = ((frame - t.at) as usize) * 3;
                    let row = regions.ring + ((start + h + f) % k) * c;
                    if let (Some(dst), Some(src)) = (self.arena.get_mut(row..row + 3), t.root.get(i..i + 3)) {
                        dst.copy_from_slice(src);
                    }
                }
            }
        }
        // Keep the emitted block (logical positions h..h+b) before its storage is reused.
        for f in 0..b {
            let src = regions.ring + ((start + h + f) % k) * c;
            let dst = regions.pending + f * c;
            // The pending area lies after the ring, so the two never overlap.
            if src + c <= self.arena.len() && dst + c <= self.arena.len() {
                self.arena.copy_within(src..src + c, dst);
            }
        }
        // Rotate by one block; the storage of the oldest block takes fresh N(0, 1) noise.
        let frac = self.model.dims.buffer_frac_bits;
        for f in 0..b {
            let row = regions.ring + ((start + f) % k) * c;
            for ch in 0..c {
                let e = self.noise.next_q12() as i64;
                let v = if frac <= NOISE_FRAC_BITS {
                    round_shift(e, NOISE_FRAC_BITS - frac)
                } else {
                    e << (frac - NOISE_FRAC_BITS)
                };
                if let Some(x) = self.arena.get_mut(row + ch) {
                    *x = clamp_i16(v, &mut sat);
                }
            }
        }
        self.start = (start + b) % k;
        self.emitted += b as u64;
        self.pending = b;
        self.sampler_saturations = self.sampler_saturations.saturating_add(sat);
        self.apply_controls(extra);
    }

    /// The next output frame (a pass runs when the last block is used up); returns its index.
    ///
    /// # Errors
    /// [`Error::OutputTooShort`] when `out` holds fewer than `channels` values.
    pub fn next_frame(&mut self, out: &mut [i16]) -> Result<u64, Error> {
        self.next_frame_with(&Controls::default(), out)
    }

    /// [`Streamer::next_frame`] with `controls` for the pass it may run.
    ///
    /// # Errors
    /// [`Error::OutputTooShort`] when `out` holds fewer than `channels` values;
    /// [`Error::GuideLength`] when a live guide's frames do not cover its length,
    /// [`Error::TrajectoryLength`] when the trajectory is not three values a frame (nothing is
    /// run then).
    pub fn next_frame_with(&mut self, controls: &Controls, out: &mut [i16]) -> Result<u64, Error> {
        let c = self.model.dims.channels;
        if out.len() < c {
            return Err(Error::OutputTooShort { needed: c, provided: out.len() });
        }
        if self.pending == 0 {
            if let Some(g) = controls.guides.iter().find(|g| !g.fits(c)) {
                return Err(Error::GuideLength { values: g.len as usize * c, channels: c });
            }
            if let Some(t) = &controls.trajectory {
                if t.root.is_empty() || t.root.len() % 3 != 0 {
                    return Err(Error::TrajectoryLength { values: t.root.len() });
                }
            }
            self.pass(controls);
        }
        let b = self.block();
        let f = b - self.pending;
        let src = self.regions.pending + f * c;
        if let (Some(o), Some(s)) = (out.get_mut(..c), self.arena.get(src..src + c)) {
            o.copy_from_slice(s);
        }
        self.pending -= 1;
        Ok(self.emitted - self.pending as u64 - 1)
    }

    /// The first output frame a guide may still change: guides are written outside the
    /// protected blocks (the `protect` blocks nearest emission), from the next pass on.
    pub fn earliest_guide_frame(&self) -> u64 {
        // Written at the end of the next pass, after its emission moved the buffer on by one
        // block (before the first pass, by the first pass itself first).
        let b = self.block() as u64;
        let written_at = if self.controls_due { self.emitted } else { self.emitted + b };
        written_at + self.protect as u64 * b
    }

    /// Restarts the noise generator from `seed` (the next draws are `Gaussian::new(seed)`'s).
    pub fn reseed(&mut self, seed: u64) {
        self.noise = Gaussian::new(seed);
    }

    /// Writes guides and trajectory targets into the noisy frames outside the protected blocks.
    fn apply_controls(&mut self, extra: &Controls) {
        let (k, c) = (self.model.dims.window, self.model.dims.channels);
        let sched = self.sched;
        let (h, b) = (sched.history, sched.block);
        let first = h + self.protect * b;
        let j = self.model.dims.joints;
        let vel = crate::layout::FeatureLayout::new(j, self.model.dims.contacts).velocities();
        let mut sat = 0u32;
        // Guides skip the protected blocks (the network smooths the join); the trajectory is
        // written into every noisy frame, and exactly into emitted ones (see `pass`).
        for p in h..k {
            let frame = self.emitted + (p - h) as u64;
            let (sa, sn) = (sched.noise_a.get(p), sched.noise_s.get(p));
            let row = self.regions.ring + ((self.start + p) % k) * c;
            for g in self.guides.iter().filter(|_| p >= first) {
                let n = (g.frames.len() / c) as u64;
                if frame >= g.at && frame < g.at + n {
                    let src = ((frame - g.at) as usize) * c;
                    for ch in 0..c {
                        let e = self.noise.next_q12();
                        let x = crate::guaranteed(g.frames.get(src + ch).copied(), 0);
                        if let Some(dst) = self.arena.get_mut(row + ch) {
                            *dst = clamp_i16(round_shift(q30(sa, x as i32) + q30(sn, e as i32), 30), &mut sat);
                        }
                    }
                }
            }
            // Joint guides are imposed on the clean frames instead (see `pass`).
            for g in extra.guides.iter().filter(|g| p >= first && g.joints.is_none()) {
                if frame < g.at || frame >= g.at + g.len as u64 {
                    continue;
                }
                let f = (frame - g.at) as usize;
                for ch in 0..c {
                    let e = self.noise.next_q12();
                    let x = g.value(f, c, ch);
                    if let Some(dst) = self.arena.get_mut(row + ch) {
                        *dst = clamp_i16(round_shift(q30(sa, x as i32) + q30(sn, e as i32), 30), &mut sat);
                    }
                }
            }
            if let Some(t) = extra.trajectory.as_ref().or(self.trajectory.as_ref()) {
                let n = (t.root.len() / 3) as u64;
                if frame >= t.at && frame < t.at + n {
                    let i = ((frame - t.at) as usize) * 3;
                    let target = |ch: usize| crate::guaranteed(t.root.get(i + ch).copied(), 0) as i32;
                    // Joint velocities (root space) contain the root's own displacement: shift
                    // them by the change imposed on it, against the last x0 of this frame (one
                    // block further back in that pass), as the float sampler does.
                    let prev = self.regions.x0_root + 3 * (p + b);
                    if self.has_x0 && p + b < k {
                        let px = crate::guaranteed(self.arena.get(prev + 1).copied(), 0) as i32;
                        let pz = crate::guaranteed(self.arena.get(prev + 2).copied(), 0) as i32;
                        for jj in 0..j {
                            let rx = Requant {
                                multiplier: self.model.coupling.get(4 * jj),
                                shift: self.model.coupling.get(4 * jj + 1),
                            };
                            let rz = Requant {
                                multiplier: self.model.coupling.get(4 * jj + 2),
                                shift: self.model.coupling.get(4 * jj + 3),
                            };
                            let dx = rx.apply(target(1) - px).clamp(i32::MIN as i64, i32::MAX as i64) as i32;
                            let dz = rz.apply(target(2) - pz).clamp(i32::MIN as i64, i32::MAX as i64) as i32;
                            for (off, d) in [(0, dx), (2, dz)] {
                                if let Some(v) = self.arena.get_mut(row + vel + 3 * jj + off) {
                                    *v = clamp_i16(*v as i64 + round_shift(q30(sa, d), 30), &mut sat);
                                }
                            }
                        }
                    }
                    for ch in 0..3 {
                        let e = self.noise.next_q12();
                        if let Some(dst) = self.arena.get_mut(row + ch) {
                            *dst = clamp_i16(round_shift(q30(sa, target(ch)) + q30(sn, e as i32), 30), &mut sat);
                        }
                    }
                }
            }
        }
        self.sampler_saturations = self.sampler_saturations.saturating_add(sat);
    }
}
