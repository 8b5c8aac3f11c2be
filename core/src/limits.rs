//! Rig-aware sampling: a rig's soft limits as constraints inside the streamer.
//!
//! A servo's target is `gain * twist + offset` ([`crate::rig`]), so its `[min_deg, max_deg]`
//! is a range of the joint's twist about the servo's axis. [`JointLimits::from_rig`] inverts the
//! mapping into those twist ranges (joint space), narrowed by a margin; [`JointLimits::project`]
//! moves a frame's joint rotations into them. The streamer applies it to every predicted clean
//! frame of every pass before the posterior step, so each slot is re-noised from a clean frame
//! the figure can reach, and the emitted frames (the posterior's level-0 step returns the
//! clean frame itself) are inside the limits.
//!
//! The projection of one joint: its 6D channels become a rotation matrix `R` (Gram-Schmidt, as
//! the decoder); where the twist `θ` about a limited axis lies outside `[lo, hi]`, `R` becomes
//! `R · Rot_axis(δ)` with `δ` the signed way to the nearer bound, which changes that twist by
//! exactly `δ` and leaves the swing (swing-twist decomposition `R = S · T`, `T` about the axis)
//! as it was. Two limited axes of one joint are coupled, so the joint's limits are visited up to
//! [`ROUNDS`] times, until a round moves nothing. The first two columns of the new `R` are
//! written back, normalised; a joint inside its limits keeps its channels bit for bit. Only
//! rotation channels change: positions and velocities are the network's, and the decoder and
//! the servos read the rotations.
//!
//! Arithmetic: angles Q16 degrees, matrices Q30, rounding as [`crate::fixed`]; the same bits on
//! every target. The root joint is never limited: its decoded rotation carries the heading,
//! which the stream integrates and a frame cannot project.

use crate::blob::Model;
use crate::decode::{cos_q30, rotation_from_6d, sin_q30, Decoder};
use crate::fixed::round_shift;
use crate::layout::FeatureLayout;
use crate::rig::{twist_deg_q30, twist_vector, Axis, Rig, DEGREE, MAX_SERVOS};

/// Passes over one joint's limits (two coupled axes settle in two; the third only checks).
pub const ROUNDS: usize = 3;
/// A twist this far (Q16 degrees) past a bound is left alone: the rounding of the written-back
/// channels, far inside any margin.
pub const SLACK: i64 = DEGREE / 16;
/// The margin [`JointLimits::from_rig`] is usually given: half a degree of servo angle inside
/// each soft limit, which absorbs the rounding of the channels and the decoder.
pub const DEFAULT_MARGIN: i64 = DEGREE / 2;

const HALF_TURN: i64 = 180 * DEGREE;
const TURN: i64 = 360 * DEGREE;

/// One joint-space constraint: the twist of `joint` about `axis` within `[lo, hi]` (Q16
/// degrees, `-180 <= lo <= hi <= 180`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TwistLimit {
    pub joint: usize,
    pub axis: Axis,
    pub lo: i64,
    pub hi: i64,
}

/// A limit with its bounds as unit vectors `(cos, sin)`, Q30: most twists are inside, which
/// two cross products tell without an arctangent.
#[derive(Clone, Copy, Debug)]
struct Entry {
    limit: TwistLimit,
    lo_v: [i64; 2],
    hi_v: [i64; 2],
}

impl Entry {
    fn new(limit: TwistLimit) -> Entry {
        let unit = |a: i64| {
            let b = div_round(a << 16, 360) as u32;
            [cos_q30(b), sin_q30(b)]
        };
        Entry { limit, lo_v: unit(limit.lo), hi_v: unit(limit.hi) }
    }

    /// Whether the twist whose vector is `(y, x)` lies in `[lo, hi]` (the arc from `lo`
    /// counter-clockwise to `hi`).
    fn contains(&self, (y, x): (i64, i64)) -> bool {
        // a x b with |a| <= 2^30 (Q30 units) and |b| < 2^31: products below 2^61.
        let cross = |a: [i64; 2], b: [i64; 2]| a[0] * b[1] - a[1] * b[0];
        let v = [x, y];
        if self.limit.hi - self.limit.lo <= HALF_TURN {
            cross(self.lo_v, v) >= 0 && cross(v, self.hi_v) >= 0
        } else {
            // Outside only strictly within the complement, an arc under half a turn.
            !(cross(self.hi_v, v) > 0 && cross(v, self.lo_v) > 0)
        }
    }
}

/// The constraints of one rig (at most one per joint and axis).
#[derive(Clone, Debug, Default)]
pub struct JointLimits {
    list: heapless::Vec<Entry, MAX_SERVOS>,
}

/// `n / d` rounded to nearest (halves away from zero), `d > 0`.
fn div_round(n: i64, d: i64) -> i64 {
    if d <= 0 {
        return 0;
    }
    if n >= 0 {
        (n + d / 2) / d
    } else {
        -((-n + d / 2) / d)
    }
}

/// `a` wrapped into `(-180, 180]` degrees.
fn wrap(a: i64) -> i64 {
    let r = a.rem_euclid(TURN);
    if r > HALF_TURN {
        r - TURN
    } else {
        r
    }
}

/// Post-multiplies `r` (row-major, Q30) by a rotation of `delta` (Q16 degrees) about `axis`.
fn rotate_about(r: &mut [i64; 9], axis: Axis, delta: i64) {
    // Q16 degrees to a binary angle (2^32 a turn): delta * 2^16 / 360.
    let a = div_round(delta << 16, 360) as u32;
    let (s, c) = (sin_q30(a), cos_q30(a));
    // Columns (p, q) <- (p c + q s, -p s + q c): x mixes columns 1 and 2, z columns 0 and 1,
    // y columns 2 and 0 (Ry has +s at (0, 2)).
    let (p, q) = match axis {
        Axis::X => (1, 2),
        Axis::Y => (2, 0),
        Axis::Z => (0, 1),
    };
    for row in 0..3 {
        let (ip, iq) = (3 * row + p, 3 * row + q);
        let (vp, vq) = (crate::guaranteed(r.get(ip).copied(), 0), crate::guaranteed(r.get(iq).copied(), 0));
        if let Some(x) = r.get_mut(ip) {
            *x = round_shift(vp * c + vq * s, 30);
        }
        if let Some(x) = r.get_mut(iq) {
            *x = round_shift(vq * c - vp * s, 30);
        }
    }
}

impl JointLimits {
    /// No constraints.
    pub const fn new() -> JointLimits {
        JointLimits { list: heapless::Vec::new() }
    }

    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    pub fn iter(&self) -> impl Iterator<Item = &TwistLimit> {
        self.list.iter().map(|e| &e.limit)
    }

    /// The twist ranges that keep every servo of `rig` at least `margin` (Q16 degrees of servo
    /// angle, clamped to `0..=10` degrees) inside its soft limits. A servo with gain 0 (its
    /// target does not depend on the joint) and servos on the root joint give no constraint;
    /// two servos on one joint and axis give the intersection (its middle where they do not
    /// overlap). A range that reaches round the whole circle is no constraint.
    pub fn from_rig(rig: &Rig, margin: i64) -> JointLimits {
        let margin = margin.clamp(0, 10 * DEGREE);
        let mut out = JointLimits::new();
        for s in rig.servos.iter().filter(|s| s.gain != 0 && s.joint != 0) {
            let (mut lo_t, mut hi_t) = (s.min + margin, s.max - margin);
            if lo_t > hi_t {
                let mid = (s.min + s.max) / 2;
                (lo_t, hi_t) = (mid, mid);
            }
            // twist = (target - offset) / gain (Q16 / Q16 -> Q16); rounded inwards, so a twist
            // inside maps to a target inside.
            let up = |t: i64| -((-((t - s.offset) << 16)).div_euclid(s.gain.abs()));
            let down = |t: i64| ((t - s.offset) << 16).div_euclid(s.gain.abs());
            let (lo, hi) = if s.gain > 0 { (up(lo_t), down(hi_t)) } else { (-down(hi_t), -up(lo_t)) };
            let (lo, hi) = (lo.max(-HALF_TURN), hi.min(HALF_TURN));
            if lo <= -HALF_TURN && hi >= HALF_TURN {
                continue;
            }
            let (lo, hi) = if lo > hi {
                let m = ((lo + hi) / 2).clamp(-HALF_TURN, HALF_TURN);
                (m, m)
            } else {
                (lo, hi)
            };
            out.add(TwistLimit { joint: s.joint, axis: s.axis, lo, hi });
        }
        out
    }

    /// Adds a constraint, intersected with one already on the same joint and axis.
    fn add(&mut self, l: TwistLimit) {
        if let Some(e) = self.list.iter_mut().find(|e| e.limit.joint == l.joint && e.limit.axis == l.axis) {
            let (lo, hi) = (e.limit.lo.max(l.lo), e.limit.hi.min(l.hi));
            let (lo, hi) = if lo <= hi { (lo, hi) } else { ((lo + hi) / 2, (lo + hi) / 2) };
            *e = Entry::new(TwistLimit { lo, hi, ..l });
        } else {
            // At most one entry per servo, and a rig has at most MAX_SERVOS.
            let _ = self.list.push(Entry::new(l));
        }
    }

    /// The signed rotation (Q16 degrees) that brings twist `t` to the nearer bound, or 0 when
    /// `t` is inside (within [`SLACK`]).
    fn correction(l: &TwistLimit, t: i64) -> i64 {
        if t >= l.lo - SLACK && t <= l.hi + SLACK {
            return 0;
        }
        // Past hi by `up`, short of lo by `down`, both the way round the circle.
        let up = wrap(t - l.hi).rem_euclid(TURN);
        let down = wrap(l.lo - t).rem_euclid(TURN);
        if up <= down {
            -up
        } else {
            down
        }
    }

    /// Moves the limited joints of one frame (`row`, buffer format, the model's channels) into
    /// their twist ranges; returns how many joints changed. Channels written back that do not
    /// fit an i16 saturate and are counted in `saturations`.
    pub fn project(&self, model: &Model, row: &mut [i16], saturations: &mut u32) -> u32 {
        let layout = FeatureLayout::new(model.dims.joints, model.dims.contacts);
        let frac = model.dims.buffer_frac_bits;
        let mut changed = 0;
        for (i, first) in self.list.iter().map(|e| &e.limit).enumerate() {
            // Each joint once, at its first limit.
            if self.list.iter().take(i).any(|e| e.limit.joint == first.joint) || first.joint >= model.dims.joints {
                continue;
            }
            let base = layout.rotations() + 6 * first.joint;
            let mut six = [0i64; 6];
            for (k, v) in six.iter_mut().enumerate() {
                *v = Decoder::raw_q16(model, row, base + k);
            }
            let mut r = rotation_from_6d(six);
            let mut moved = false;
            for _ in 0..ROUNDS {
                let mut this_round = false;
                for e in self.list.iter().skip(i).filter(|e| e.limit.joint == first.joint) {
                    let v = twist_vector(&r, e.limit.axis);
                    if e.contains(v) {
                        continue;
                    }
                    let l = &e.limit;
                    let d = Self::correction(l, twist_deg_q30(&r, l.axis));
                    if d != 0 {
                        rotate_about(&mut r, l.axis, d);
                        this_round = true;
                    }
                }
                moved |= this_round;
                if !this_round {
                    break;
                }
            }
            if !moved {
                continue;
            }
            changed += 1;
            // Columns 0 and 1 (Q30) back to normalised channels.
            for (k, &m) in [r[0], r[3], r[6], r[1], r[4], r[7]].iter().enumerate() {
                let ch = base + k;
                let (mean, std) = (model.mean.get(ch) as i64, model.std.get(ch) as i64);
                let raw = round_shift(m, 14);
                let x = div_round((raw - mean) << frac, std);
                let c = x.clamp(i16::MIN as i64, i16::MAX as i64);
                *saturations = saturations.saturating_add(u32::from(c != x));
                if let Some(v) = row.get_mut(ch) {
                    *v = c as i16;
                }
            }
        }
        changed
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    #[test]
    fn corrections_take_the_nearer_bound_round_the_circle() {
        let l = TwistLimit { joint: 1, axis: Axis::X, lo: -100 * DEGREE, hi: 100 * DEGREE };
        assert_eq!(JointLimits::correction(&l, 50 * DEGREE), 0);
        assert_eq!(JointLimits::correction(&l, 100 * DEGREE + SLACK), 0);
        assert_eq!(JointLimits::correction(&l, 120 * DEGREE), -20 * DEGREE);
        assert_eq!(JointLimits::correction(&l, -130 * DEGREE), 30 * DEGREE);
        // 179 is 79 past hi and 81 short of lo (through 180): hi is nearer.
        assert_eq!(JointLimits::correction(&l, 179 * DEGREE), -79 * DEGREE);
        assert_eq!(JointLimits::correction(&l, -179 * DEGREE), 79 * DEGREE);
    }

    #[test]
    fn the_cross_product_test_agrees_with_the_arctangent() {
        for (lo, hi) in [(-100, 100), (-5, 130), (-120, 20), (-179, 179), (10, 10), (-180, 180), (30, 200)] {
            let (lo, hi) = (lo * DEGREE, (hi as i64).min(180) * DEGREE);
            let e = Entry::new(TwistLimit { joint: 1, axis: Axis::X, lo, hi });
            for k in 0..3600 {
                let a = (k as f64 * 0.1 - 179.95).to_radians();
                let v = ((a.sin() * 1.9e9) as i64, (a.cos() * 1.9e9) as i64);
                let t = crate::rig::atan2_binary(v.0, v.1) * 45 / (1 << 13);
                let inside = t >= lo && t <= hi;
                // Within a hundredth of a degree of a bound either answer is right.
                if (t - lo).abs() > DEGREE / 100 && (t - hi).abs() > DEGREE / 100 {
                    assert_eq!(e.contains(v), inside, "[{lo}, {hi}] at {t}");
                }
            }
        }
    }

    #[test]
    fn rotating_about_an_axis_adds_to_its_twist_and_keeps_the_others_of_a_pure_twist() {
        // A swing about z then a twist of 30 degrees about x: R = Rz(40) Rx(30).
        let (a, b) = (40f64.to_radians(), 30f64.to_radians());
        let rz = [[a.cos(), -a.sin(), 0.0], [a.sin(), a.cos(), 0.0], [0.0, 0.0, 1.0]];
        let rx = [[1.0, 0.0, 0.0], [0.0, b.cos(), -b.sin()], [0.0, b.sin(), b.cos()]];
        let mut m = [0i64; 9];
        for i in 0..3 {
            for j in 0..3 {
                let v: f64 = (0..3).map(|k| rz[i][k] * rx[k][j]).sum();
                m[3 * i + j] = (v * (1u64 << 30) as f64).round() as i64;
            }
        }
        let deg = |v: i64| v as f64 / DEGREE as f64;
        assert!((deg(twist_deg_q30(&m, Axis::X)) - 30.0).abs() < 1e-3);
        rotate_about(&mut m, Axis::X, -25 * DEGREE);
        assert!((deg(twist_deg_q30(&m, Axis::X)) - 5.0).abs() < 1e-3, "{}", deg(twist_deg_q30(&m, Axis::X)));
        for axis in [Axis::Y, Axis::Z] {
            let mut n = [0i64; 9];
            n[0] = 1 << 30;
            n[4] = 1 << 30;
            n[8] = 1 << 30;
            rotate_about(&mut n, axis, 33 * DEGREE);
            assert!((deg(twist_deg_q30(&n, axis)) - 33.0).abs() < 1e-3);
        }
    }
}
