//! The attention overlay: a head turn that starts at the next emitted frame and hands over
//! to the network's guide without a jump.
//!
//! **What it does.** A turn `x = (yaw, pitch)` (Q16 degrees; yaw positive to the figure's left,
//! pitch positive down, as `look`) is shared over a chain of joints ([`Shares`]). While the
//! overlay holds a turn, joint `j`'s twist about x (pitch) and then about y (yaw) are set to
//! `(1 - b) own + b s_j x` by post-multiplying its local rotation with a rotation about that
//! axis (which changes that twist by exactly the difference, [`crate::rig::twist_deg`]): `b`
//! is the overlay's hold on the joints, 1 while a turn is held, falling back to 0 when it is
//! let go. Everything else of the stream stays as the network made it: the other joints, the
//! head's roll, a joint's axis with no share. The emitted frame is then projected into the
//! rig's twist ranges ([`JointLimits::project`]), so the limits hold whatever the turn.
//!
//! **How it moves.** Critically damped second order, `x'' = ω² (T - x) - 2 ω x'`, evaluated in
//! closed form at any time (frames or servo ticks: the same curve):
//! `x(τ) = T + (d + (v₀ + ω d) τ) e^(-ωτ)`, `d = x₀ - T`. A turn from rest starts where the
//! emitted head is and as fast as it moves there, so it starts without a jump; a new target
//! while one is held starts from the turn's own position and velocity. `ω` is set per turn
//! from its amplitude `A` (degrees), so larger turns are slower but faster at their peak, as
//! human head turns are: the turn is within `1/30` of its amplitude after `D(A) = 150 ms +
//! 5 ms x A` ([`duration_us`]; `ω = 5.3 / D`): 30 degrees take 300 ms with a peak speed `A ω
//! / e` of 195 deg/s (10 degrees: 200 ms, 97 deg/s; 60 degrees: 450 ms, 260 deg/s). On
//! release the hold falls as `b = (1 + ωτ) e^(-ωτ)` (the same curve from rest), `ω` that of a
//! turn 60 degrees larger than the one let go (the stream's own head may be that far away by
//! then), so the head goes back to the stream's own motion without a snap.
//!
//! **Hand-over.** A held `look` or `gaze` also writes its target into the buffer as a joints
//! guide ([`crate::live`]: the same shared rotation), which the emitted frames take from the
//! guide's first frame on: the network's body follows the head (a share on the chest turns it
//! a little). On the looked axes the overlay and the guide agree, so the guide's fade-in
//! does not show; on release both let go together.
//!
//! Arithmetic: Q16 degrees, Q16 radians per second, microseconds, `e^(-u)` in Q24 by a
//! power of two and a Taylor series ([`exp_neg_q24`]); integers only, the same bits on every
//! target.

use crate::blob::Model;
use crate::decode::{cos_q30, rotation_from_6d, sin_q30, to_channel, Decoder};
use crate::fixed::{isqrt_u64, round_shift};
use crate::layout::FeatureLayout;
use crate::limits::JointLimits;
use crate::rig::{twist_deg_q30, Axis, Rig, DEGREE};

/// Joints a turn is shared over at most.
pub const MAX_SHARED: usize = 4;
const ONE_Q30: i64 = 1 << 30;

/// The default split of a turn, from the body up: yaw chest 0.1, neck 0.2, head 0.7; pitch
/// neck 0.4, head 0.6 (Q15). A joint the model lacks passes its share on to the head.
pub const DEFAULT_SHARES: [(&str, i64, i64); 3] =
    [("chest", 3277, 0), ("neck", 6554, 13_107), ("head", 22_937, 19_661)];

/// The settling time's base and slope ([`duration_us`]).
pub const DURATION_BASE_US: i64 = 150_000;
pub const DURATION_PER_DEGREE_US: i64 = 5_000;
/// The bounds of a turn's angles (Q16 degrees) and speeds (Q16 degrees a second).
const MAX_ANGLE: i64 = 360 * DEGREE;
const MAX_SPEED: i64 = 3600 * DEGREE;
/// The longest gap between two frames that still counts as "the frame before" (a 30 fps frame
/// is 33.3 ms; 24 fps 41.7).
const MAX_FRAME_GAP_US: i64 = 50_000;
/// The release's curve is a turn's this many degrees larger than the turn let go.
pub const RELEASE_EXTRA_DEGREES: i64 = 60;
/// `ω D`: `(1 + 5.3) e^-5.3 < 1/30`, so the turn is within a thirtieth of its amplitude at `D`.
const OMEGA_TIMES_D_Q16: i64 = 347_341; // 5.3 x 2^16

/// One joint's part of a turn (Q15 of the yaw and of the pitch).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Share {
    pub joint: usize,
    pub yaw: i64,
    pub pitch: i64,
}

impl Share {
    fn get(&self, axis: Axis) -> i64 {
        if axis == Axis::Y {
            self.yaw
        } else {
            self.pitch
        }
    }

    fn set(&mut self, axis: Axis, share: i64) {
        if axis == Axis::Y {
            self.yaw = share;
        } else {
            self.pitch = share;
        }
    }
}

/// How a turn is shared between joints, from the body up; each axis's shares sum to one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Shares {
    list: [Share; MAX_SHARED],
    n: usize,
}

impl Shares {
    pub const fn none() -> Shares {
        Shares { list: [Share { joint: 0, yaw: 0, pitch: 0 }; MAX_SHARED], n: 0 }
    }

    pub fn iter(&self) -> impl Iterator<Item = &Share> {
        self.list.iter().take(self.n)
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Bit `j` for every joint `j` with a share (a joint whose shares were passed on is not
    /// turned, and a guide must not hold it).
    pub fn mask(&self) -> u32 {
        self.iter().filter(|s| s.joint < 32 && (s.yaw != 0 || s.pitch != 0)).fold(0, |m, s| m | 1 << s.joint)
    }

    /// The default split ([`DEFAULT_SHARES`]) on `model`'s joints: the whole turn on the head
    /// where the model lacks one of the chain's joints, none without a `head`.
    pub fn default_for(model: &Model) -> Shares {
        let find = |name: &str| model.joints.iter().position(|j| j.name() == name).filter(|&j| j > 0 && j < 32);
        let mut out = Shares::none();
        let chain = DEFAULT_SHARES.map(|(name, yaw, pitch)| find(name).map(|joint| Share { joint, yaw, pitch }));
        match chain {
            [Some(a), Some(b), Some(c)] => {
                out.list = [a, b, c, Share::default()];
                out.n = 3;
            }
            [.., Some(head)] => {
                out.list = [
                    Share { joint: head.joint, yaw: 1 << 15, pitch: 1 << 15 },
                    Share::default(),
                    Share::default(),
                    Share::default(),
                ];
                out.n = 1;
            }
            _ => {}
        }
        out
    }

    /// The default split with the share of a joint that no servo of the rig turns about that
    /// axis (y for yaw, x for pitch) passed on up the chain (the head keeps what is left), so a
    /// rig with a head pan servo alone turns its head the whole way; on an axis where the
    /// rig's servos give shares (`attention`), exactly those.
    pub fn for_rig(rig: &Rig, model: &Model) -> Shares {
        let mut out = Shares::default_for(model);
        let driven =
            |joint: usize, axis: Axis| rig.servos.iter().any(|s| s.joint == joint && s.axis == axis && !s.gaze);
        for i in 0..out.n.saturating_sub(1) {
            let Some(&s) = out.list.get(i) else { continue };
            let (give_y, give_p) = (!driven(s.joint, Axis::Y), !driven(s.joint, Axis::X));
            if let Some(next) = out.list.get_mut(i + 1) {
                next.yaw += if give_y { s.yaw } else { 0 };
                next.pitch += if give_p { s.pitch } else { 0 };
            }
            if let Some(me) = out.list.get_mut(i) {
                me.yaw = if give_y { 0 } else { me.yaw };
                me.pitch = if give_p { 0 } else { me.pitch };
            }
        }
        for axis in [Axis::Y, Axis::X] {
            let given = |s: &&crate::rig::Servo| s.axis == axis && s.attention > 0;
            if !rig.servos.iter().any(|s| given(&s)) {
                continue;
            }
            for s in out.list.iter_mut() {
                s.set(axis, 0);
            }
            // Entries left with no share make room (the rig's parser allows at most
            // `MAX_SHARED` joints with shares).
            let mut kept = Shares::none();
            for s in out.iter().filter(|s| s.yaw != 0 || s.pitch != 0) {
                if let Some(k) = kept.list.get_mut(kept.n) {
                    *k = *s;
                    kept.n += 1;
                }
            }
            out = kept;
            for s in rig.servos.iter().filter(given) {
                let i = out.list.iter().take(out.n).position(|sh| sh.joint == s.joint).unwrap_or(out.n);
                if let Some(sh) = out.list.get_mut(i) {
                    // Two servos on one joint and axis: their shares add (as the sum check did).
                    let had = if i < out.n { sh.get(axis) } else { 0 };
                    sh.joint = s.joint;
                    sh.set(axis, had + s.attention);
                    out.n = out.n.max(i + 1);
                }
            }
        }
        out
    }
}

/// `sqrt(a^2 + b^2)` of two values within +-2^30 (Q16 degrees or metres: far beyond any turn
/// or point).
#[inline(never)]
fn hypot(a: i64, b: i64) -> i64 {
    let (a, b) = (a.clamp(-(1 << 30), 1 << 30), b.clamp(-(1 << 30), 1 << 30));
    isqrt_u64((a * a + b * b) as u64) as i64
}

/// `e^(-u)` for `u` in Q24 (`u >= 0`), Q24: `2^-(u log2 e)`, the fraction's power by a Taylor
/// series of `e^-y` to `y^7` (`y < ln 2`: error below 2e-6).
#[inline(never)]
pub fn exp_neg_q24(u: i64) -> i64 {
    if u <= 0 {
        return 1 << 24;
    }
    let k = (u.min(1 << 30) * 1_549_082_005) >> 30; // log2(e) in Q30: k is Q24
    let n = k >> 24;
    if n >= 25 {
        return 0;
    }
    let y = ((k & 0xFF_FFFF) * 744_261_118) >> 24; // ln 2 in Q30, times the fraction: Q30
    let mut t = ONE_Q30;
    for i in (1..=7).rev() {
        t = ONE_Q30 - round_shift(y * t, 30) / i;
    }
    round_shift(t, 6 + n as u32)
}

/// `(1 + ωτ) e^-ωτ` in Q15 (`ω` Q16 per second, `τ` microseconds): a critically damped
/// curve's remaining share of a step from rest.
#[inline(never)]
fn from_rest_q15(omega: i64, tau: i64) -> i64 {
    let u = omega * tau * 256 / 1_000_000;
    round_shift((((1 << 24) + u) * exp_neg_q24(u)) >> 24, 9)
}

/// The time a turn of `amplitude` (Q16 degrees) takes to come within a thirtieth of it.
pub fn duration_us(amplitude: i64) -> i64 {
    DURATION_BASE_US + round_shift(amplitude.abs() * DURATION_PER_DEGREE_US, 16)
}

#[inline(never)]
fn omega_for(amplitude: i64) -> i64 {
    OMEGA_TIMES_D_Q16 * 1_000_000 / duration_us(amplitude).max(1)
}

/// One leg of a turn: from `x0`, moving at `v0` (Q16 degrees per second), at time `t0`, towards
/// `target`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Segment {
    t0: i64,
    x0: [i64; 2],
    v0: [i64; 2],
    target: [i64; 2],
    omega: i64,
}

impl Segment {
    /// Position and velocity at `t` (microseconds).
    #[inline(never)]
    fn at(&self, t: i64) -> ([i64; 2], [i64; 2]) {
        // Ten seconds on, every turn has settled (ω >= 1.4 rad/s): the products stay in i64.
        let tau = (t - self.t0).clamp(0, 10_000_000);
        let e = exp_neg_q24(self.omega * tau * 256 / 1_000_000);
        let axis = |x0: i64, v0: i64, target: i64| {
            let d = x0 - target;
            let b = v0 + round_shift(self.omega * d, 16);
            let bt = b * tau / 1_000_000;
            (target + round_shift((d + bt) * e, 24), round_shift((v0 - round_shift(self.omega * bt, 16)) * e, 24))
        };
        let (xy, vy) = axis(self.x0[0], self.v0[0], self.target[0]);
        let (xp, vp) = axis(self.x0[1], self.v0[1], self.target[1]);
        ([xy, xp], [vy, vp])
    }
}

/// The overlay's state: the turn under way, its hold on the joints, and the direction the
/// emitted frames had.
#[derive(Clone, Debug)]
pub struct Attention {
    shares: Shares,
    seg: Segment,
    /// When the hold starts to fall (microseconds); `i64::MAX` while held.
    release_at: i64,
    /// Whether the overlay holds the joints at all (false: idle, or fully let go).
    active: bool,
    /// A turn waiting for its time (`at`): when, its target, when it is let go.
    pending: Option<(i64, [i64; 2], i64)>,
    /// The emitted frames' direction (the shared joints' twists summed, yaw and pitch) at the
    /// last two frames, and their times.
    last: [([i64; 2], i64); 2],
    /// What the head has still to turn at the last frame ([`Attention::gaze_lead`]).
    lead: [i64; 2],
    /// Each shared joint's twists (yaw, pitch) at the last frame, and at the turn's start its
    /// difference from its share of the turn (faded out as the turn goes).
    joints: [[i64; 2]; MAX_SHARED],
    residual: [[i64; 2]; MAX_SHARED],
}

impl Default for Attention {
    fn default() -> Self {
        Attention::new()
    }
}

/// The hold at `b` (Q15) on an angle: `(1 - b) own + b want`.
fn blend(own: i64, want: i64, b: i64) -> i64 {
    own + round_shift((want - own) * b, 15)
}

impl Attention {
    pub const fn new() -> Attention {
        Attention {
            shares: Shares::none(),
            seg: Segment { t0: 0, x0: [0; 2], v0: [0; 2], target: [0; 2], omega: 0 },
            release_at: i64::MAX,
            active: false,
            pending: None,
            last: [([0; 2], 0); 2],
            lead: [0; 2],
            joints: [[0; 2]; MAX_SHARED],
            residual: [[0; 2]; MAX_SHARED],
        }
    }

    pub fn set_shares(&mut self, shares: Shares) {
        self.shares = shares;
    }

    pub fn shares(&self) -> &Shares {
        &self.shares
    }

    /// The turn's position and velocity at `t`, after the turn waiting for its time is started.
    pub fn state_at(&mut self, t: i64) -> ([i64; 2], [i64; 2]) {
        if let Some((at, target, release)) = self.pending {
            if t >= at {
                self.pending = None;
                self.start(at, target, release);
            }
        }
        self.seg.at(t)
    }

    /// The hold on the joints at `t`, Q15.
    pub fn hold_at(&mut self, t: i64) -> i64 {
        let _ = self.state_at(t);
        self.hold(t)
    }

    /// [`Attention::hold_at`] once the turn waiting for `t` is started.
    fn hold(&mut self, t: i64) -> i64 {
        if !self.active {
            return 0;
        }
        if t < self.release_at {
            return 1 << 15;
        }
        let tau = (t - self.release_at).min(10_000_000);
        let (x, _) = self.seg.at(self.release_at);
        // Let go as gently as a turn 60 degrees larger: the stream's own head may be that far
        // from the turn by then.
        let omega = omega_for(hypot(x[0], x[1]) + RELEASE_EXTRA_DEGREES * DEGREE);
        let b = from_rest_q15(omega, tau);
        if b == 0 {
            self.active = false;
        }
        b
    }

    fn start(&mut self, t: i64, target: [i64; 2], release_at: i64) {
        let held = self.active && t < self.release_at;
        let (t, x, v) = if held {
            let (x, v) = self.seg.at(t);
            (t, x, v)
        } else {
            // From where the last emitted frame had the head, then, as fast as it moved: the
            // frame at `t` is already on the way.
            let ((d1, t1), (d0, t0)) = (self.last[1], self.last[0]);
            // A speed from two frames at least a millisecond apart, else none (the first frames).
            let dt = t1.saturating_sub(t0);
            let c = |a: i64| a.clamp(-MAX_ANGLE, MAX_ANGLE);
            let speed = |a: i64, b: i64| if dt >= 1000 { (c(a) - c(b)) * 1_000_000 / dt } else { 0 };
            // The last frame's time only when it is the frame before (not after a hold at home).
            let recent = t1 > 0 && t1 < t && t - t1 <= MAX_FRAME_GAP_US;
            let v = if recent { [speed(d1[0], d0[0]), speed(d1[1], d0[1])] } else { [0, 0] };
            (if recent { t1 } else { t }, d1, v)
        };
        // Within a turn and ten turns a second: the closed form's products stay inside i64.
        let (x, v) = (x.map(|a| a.clamp(-MAX_ANGLE, MAX_ANGLE)), v.map(|a| a.clamp(-MAX_SPEED, MAX_SPEED)));
        let target = target.map(|a| a.clamp(-MAX_ANGLE, MAX_ANGLE));
        let amplitude = hypot(target[0] - x[0], target[1] - x[1]);
        // Each joint starts where the last frame had it: its difference from its share of the
        // turn's start fades out on the turn's own curve (the differences sum to about 0, so the
        // turn as a whole is unchanged). A turn held already carries on with what is left of
        // its differences.
        let left = from_rest_q15(self.seg.omega, (t - self.seg.t0).clamp(0, 10_000_000));
        for ((r, j), s) in self.residual.iter_mut().zip(&self.joints).zip(self.shares.list) {
            *r = if held {
                r.map(|v| round_shift(v * left, 15))
            } else {
                [j[0] - round_shift(x[0] * s.yaw, 15), j[1] - round_shift(x[1] * s.pitch, 15)]
            };
        }
        self.seg = Segment { t0: t, x0: x, v0: v, target, omega: omega_for(amplitude) };
        self.release_at = release_at.max(t);
        self.active = true;
    }

    /// Turns towards `target` from time `t` (microseconds), held until `release_at`; a turn
    /// waiting for its time is dropped.
    pub fn turn(&mut self, t: i64, target: [i64; 2], release_at: i64) {
        self.pending = None;
        self.start(t, target, release_at);
    }

    /// Whether a turn waits for its time ([`Attention::turn_later`]).
    pub fn waiting(&self) -> bool {
        self.pending.is_some()
    }

    /// [`Attention::turn`] at `at` (a turn under way goes on until then).
    pub fn turn_later(&mut self, at: i64, target: [i64; 2], release_at: i64) {
        self.pending = Some((at, target, release_at));
    }

    /// What the head has still to turn towards the target at the last frame (yaw, pitch; Q16
    /// degrees), times the hold: eyes (a rig's gaze servos) look there at once and come back to
    /// the middle as the head arrives; 0 while no turn is held.
    pub fn gaze_lead(&self) -> [i64; 2] {
        self.lead
    }

    /// The target the turn heads for, and whether the overlay holds the joints.
    pub fn target(&self) -> ([i64; 2], bool) {
        (self.seg.target, self.active)
    }

    /// How far `target` can be reached within `limits` (each joint's share clamped to its
    /// twist range about y for yaw and x for pitch), and whether it was cut short by more than
    /// half a degree.
    pub fn reach(&self, target: [i64; 2], limits: &JointLimits) -> ([i64; 2], bool) {
        // The turn is split by the shares, so it reaches as far as the first joint to meet its
        // limit allows: each limit divided by its joint's share bounds the whole turn.
        let mut out = target;
        for s in self.shares.iter() {
            for (o, (axis, share)) in out.iter_mut().zip([(Axis::Y, s.yaw), (Axis::X, s.pitch)]) {
                if share <= 0 {
                    continue;
                }
                for l in limits.iter().filter(|l| l.joint == s.joint && l.axis == axis) {
                    *o = (*o).clamp((l.lo << 15) / share, (l.hi << 15) / share);
                }
            }
        }
        let limited = out.iter().zip(target).any(|(o, t)| (o - t).abs() > DEGREE / 2);
        (out, limited)
    }

    /// Turns the emitted frame at output time `t` (`row`, buffer format) as the overlay holds
    /// it, then moves the frame into `limits`; records the frame's direction. Returns whether
    /// it changed the frame.
    #[inline(never)]
    pub fn apply(&mut self, model: &Model, t: i64, row: &mut [i16], limits: &JointLimits) -> bool {
        let ([x_yaw, x_pitch], _) = self.state_at(t);
        let b = self.hold(t);
        let fade = from_rest_q15(self.seg.omega, (t - self.seg.t0).clamp(0, 10_000_000));
        let rot = FeatureLayout::new(model.dims.joints, model.dims.contacts).rotations();
        let mut sat = 0;
        let (mut dir_yaw, mut dir_pitch) = (0i64, 0i64);
        for (i, s) in self.shares.iter().enumerate() {
            let [res_yaw, res_pitch] = self.residual.get(i).copied().unwrap_or([0, 0]);
            let base = rot + 6 * s.joint;
            let six: [i64; 6] = core::array::from_fn(|k| Decoder::raw_q16(model, row, base + k));
            let mut r = rotation_from_6d(six);
            let mut changed = false;
            let mut now = [0i64; 2];
            for (axis, share, name, x, res, dir, k) in [
                (Axis::X, s.pitch, b'x', x_pitch, res_pitch, &mut dir_pitch, 1),
                (Axis::Y, s.yaw, b'y', x_yaw, res_yaw, &mut dir_yaw, 0),
            ] {
                if share == 0 {
                    continue;
                }
                let own = twist_deg_q30(&r, axis);
                let want = round_shift(x * share, 15) + round_shift(res * fade, 15);
                let delta = blend(own, want, b) - own;
                if delta != 0 {
                    r = mat_mul(&r, &rot_about(name, binary_of_q16_deg(delta)));
                    changed = true;
                }
                *dir += own + delta;
                if let Some(n) = now.get_mut(k) {
                    *n = own + delta;
                }
            }
            if let Some(j) = self.joints.get_mut(i) {
                *j = now;
            }
            if changed {
                write_rotation(model, row, s.joint, &r, &mut sat);
            }
        }
        self.last = [self.last[1], ([dir_yaw, dir_pitch], t)];
        // The eyes lead while the turn is held; once it is let go they rest in the middle.
        let [ty, tp] = self.seg.target;
        let lead = |target: i64, dir: i64| if t < self.release_at { round_shift((target - dir) * b, 15) } else { 0 };
        self.lead = [lead(ty, dir_yaw), lead(tp, dir_pitch)];
        if b == 0 {
            return false;
        }
        let _ = limits.project(row, &mut sat);
        true
    }
}

/// Q16 degrees to a binary angle (2^32 a turn).
pub fn binary_of_q16_deg(d: i64) -> u32 {
    // d 2^32 / (360 2^16) = d 2^16 / 360
    ((d << 16) / 360) as u32
}

/// Q30 rotation matrices (row-major).
pub(crate) fn mat_mul(a: &[i64; 9], b: &[i64; 9]) -> [i64; 9] {
    let mut out = [0i64; 9];
    for (i, o) in out.iter_mut().enumerate() {
        let (r, c) = (i / 3, i % 3);
        let s: i64 =
            (0..3).map(|k| a.get(3 * r + k).copied().unwrap_or(0) * b.get(3 * k + c).copied().unwrap_or(0)).sum();
        *o = round_shift(s, 30);
    }
    out
}

/// The rotation by binary angle `a` about `axis` (`b'x'`, `b'y'` or `b'z'`), Q30.
pub(crate) fn rot_about(axis: u8, a: u32) -> [i64; 9] {
    let (s, c) = (sin_q30(a), cos_q30(a));
    let one = ONE_Q30;
    match axis {
        b'x' => [one, 0, 0, 0, c, -s, 0, s, c],
        b'y' => [c, 0, s, 0, one, 0, -s, 0, c],
        _ => [c, -s, 0, s, c, 0, 0, 0, one],
    }
}

/// Writes rotation `r` (Q30) as joint `joint`'s 6D channels of `pose` (buffer format).
#[inline(never)]
pub(crate) fn write_rotation(model: &Model, pose: &mut [i16], joint: usize, r: &[i64; 9], sat: &mut u32) {
    let base = FeatureLayout::new(model.dims.joints, model.dims.contacts).rotations() + 6 * joint;
    let cols = [r[0], r[3], r[6], r[1], r[4], r[7]];
    for (k, v) in cols.iter().enumerate() {
        let ch = base + k;
        if let Some(x) = pose.get_mut(ch) {
            *x = to_channel(model, ch, round_shift(*v, 14), sat);
        }
    }
}

/// `(yaw, pitch)` (Q16 degrees) that turn a head at its rest place towards `point` (Q16
/// metres in the figure's frame: x to its left, y up, z ahead, from the floor under the root).
#[inline(never)]
pub fn aim_at(model: &Model, head: usize, point: [i64; 3]) -> [i64; 2] {
    // The head's rest place: the root at its mean height, then the offsets up the chain.
    let mut at = [0i64, model.mean.get(3) as i64, 0];
    let mut j = head;
    for _ in 0..model.joints.len() {
        // The root's own offset is where the root channels place it: not added again.
        let Some(v) = model.joints.get(j).filter(|v| v.parent >= 0) else { break };
        for (a, o) in at.iter_mut().zip(v.offset) {
            *a += o as i64;
        }
        j = v.parent as usize;
    }
    let (dx, dy, dz) = (point[0] - at[0], point[1] - at[1], point[2] - at[2]);
    let to_deg = |a: i64| round_shift(a * 45, 13);
    let yaw = to_deg(crate::rig::atan2_binary(dx, dz));
    let flat = hypot(dx, dz);
    let pitch = to_deg(crate::rig::atan2_binary(-dy, flat));
    [yaw, pitch]
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    #[test]
    fn the_exponential_is_accurate_over_its_range() {
        let mut worst = 0f64;
        for i in 0..4000 {
            let u = i as f64 * 0.005;
            let q = (u * 16_777_216.0) as i64;
            let got = exp_neg_q24(q) as f64 / 16_777_216.0;
            worst = worst.max((got - (-(q as f64) / 16_777_216.0).exp()).abs());
        }
        assert!(worst < 3e-6, "worst {worst}");
        assert_eq!(exp_neg_q24(0), 1 << 24);
        assert_eq!(exp_neg_q24(40 << 24), 0);
    }

    /// The turn as a float critically damped system would move, at 1 ms steps.
    fn float_turn(amplitude: f64, until_s: f64) -> f64 {
        let w = 5.3 / (0.15 + 0.005 * amplitude);
        let t = until_s;
        amplitude * (1.0 - (1.0 + w * t) * (-w * t).exp())
    }

    #[test]
    fn a_turn_follows_the_critically_damped_curve_and_its_duration_grows_with_amplitude() {
        for amp in [10i64, 30, 60] {
            let mut a = Attention::new();
            a.turn(0, [amp * DEGREE, 0], i64::MAX);
            let mut peak = 0f64;
            let mut prev = 0i64;
            let d = duration_us(amp * DEGREE);
            for ms in 1..=1500i64 {
                let (x, v) = a.state_at(ms * 1000);
                let want = float_turn(amp as f64, ms as f64 / 1000.0);
                let got = x[0] as f64 / DEGREE as f64;
                assert!((got - want).abs() < 1e-3, "A {amp} at {ms} ms: {got} against {want}");
                assert!(x[0] >= prev - 1 && x[0] <= amp * DEGREE + 1, "no overshoot, no reversal");
                prev = x[0];
                peak = peak.max(v[0] as f64 / DEGREE as f64);
                if ms * 1000 >= d {
                    assert!((amp * DEGREE - x[0]) * 30 <= amp * DEGREE, "A {amp}: within 1/30 at {ms} ms");
                }
            }
            // Peak speed A w / e.
            let w = 5.3 / (0.15 + 0.005 * amp as f64);
            assert!((peak - amp as f64 * w / std::f64::consts::E).abs() < 0.5, "A {amp}: peak {peak}");
        }
        assert_eq!(duration_us(30 * DEGREE), 300_000);
    }

    #[test]
    fn a_new_target_keeps_position_and_velocity_and_the_hold_falls_on_release() {
        let mut a = Attention::new();
        a.turn(0, [30 * DEGREE, -10 * DEGREE], 600_000);
        let before = a.state_at(150_000);
        a.turn(150_000, [-20 * DEGREE, 0], 600_000);
        let after = a.state_at(150_000);
        assert_eq!(before, after);
        assert_eq!(a.hold_at(599_999), 1 << 15);
        // Released at 0.6 s: the hold falls smoothly (a 20 + 60 degree turn's curve, D = 550
        // ms), and is gone a few D later.
        let mut prev = 1 << 15;
        for ms in 600..3000 {
            let b = a.hold_at(ms * 1000);
            assert!(b <= prev && prev - b < 800, "at {ms} ms: {prev} -> {b}");
            prev = b;
        }
        assert_eq!(prev, 0);
        assert!(!a.target().1, "idle again");
    }

    #[test]
    fn no_turn_overflows_whatever_came_before() {
        // The first frames (no time between them), and extreme directions and speeds.
        for last in [
            [([0, 0], 0), ([10 * DEGREE, 0], 0)],
            [([-(1 << 40), 1 << 40], 0), ([1 << 40, -(1 << 40)], 1000)],
            [([i64::MIN / 4, 0], -5), ([i64::MAX / 4, 0], i64::MAX / 4)],
        ] {
            let mut a = Attention::new();
            a.last = last;
            a.turn(33_333, [180 * DEGREE, -90 * DEGREE], 2_000_000);
            for t in [0, 33_333, 500_000, 2_000_000, 5_000_000, 60_000_000, i64::MAX / 2] {
                let (x, _) = a.state_at(t);
                let _ = a.hold_at(t);
                assert!(x.iter().all(|v| v.abs() <= 2 * MAX_ANGLE), "{x:?}");
            }
        }
    }

    #[test]
    fn a_turn_from_rest_starts_where_the_emitted_frames_were_going() {
        let mut a = Attention::new();
        a.last = [([2 * DEGREE, 0], 0), ([3 * DEGREE, DEGREE], 33_333)];
        a.turn(66_666, [40 * DEGREE, 0], i64::MAX);
        // The turn starts at the last frame's time, from its direction.
        let (x, v) = a.state_at(33_333);
        assert_eq!(x, [3 * DEGREE, DEGREE]);
        assert!(a.state_at(66_666).0[0] > 4 * DEGREE, "the next frame is on the way");
        assert!((v[0] - 30 * DEGREE).abs() < DEGREE / 100 && (v[1] - 30 * DEGREE).abs() < DEGREE / 100, "{v:?}");
    }
}
