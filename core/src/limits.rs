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
use crate::decode::{cos_q30, rotation_from_6d, sin_q30};
use crate::fixed::{div_round, round_shift};
use crate::layout::FeatureLayout;
use crate::rig::{twist_deg_q30, Axis, Rig, DEGREE, MAX_SERVOS};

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

/// A limit with its bounds as unit vectors `(cos, sin)`, Q14: most twists are inside, which
/// two cross products on a coarse frame tell without an arctangent ([`coarse_frame`]).
#[derive(Clone, Copy, Debug)]
struct Entry {
    limit: TwistLimit,
    lo_v: [i32; 2],
    hi_v: [i32; 2],
    /// Whether the inset range is not empty.
    coarse: bool,
}

/// The coarse test's error bound and inset (Q16 degrees): the coarse frame's twist is within
/// 0.06 degrees of the exact one where its vector is at least a quarter of full length
/// (`the_coarse_frame_gives_the_exact_twist_within_its_inset`).
const COARSE_INSET: i64 = DEGREE / 10;

/// `floor(sqrt(n))` by Newton's method from above (hardware division on the Cortex-M4).
fn isqrt_u32(n: u32) -> u32 {
    if n < 2 {
        return n;
    }
    let bits = 32 - n.leading_zeros();
    let mut x = 1u32 << bits.div_ceil(2);
    loop {
        let y = (x + n / x) / 2;
        if y >= x {
            return x;
        }
        x = y;
    }
}

/// `[x, y, z]` shifted right (all by one amount) until every component is below `2^14`.
fn below_2_14([x, y, z]: [i64; 3]) -> [i32; 3] {
    // The OR of the magnitudes has the largest one's leading bit.
    let big = x.unsigned_abs() | y.unsigned_abs() | z.unsigned_abs();
    let excess = (64 - big.leading_zeros()).saturating_sub(14);
    [(x >> excess) as i32, (y >> excess) as i32, (z >> excess) as i32]
}

/// `round(c 2^14 / n)` for `|c| < 2^14`, `n > 0`.
#[inline]
fn div_q14(c: i32, n: i32) -> i32 {
    if c >= 0 {
        ((c << 14) + n / 2) / n
    } else {
        -(((-c) << 14) + n / 2) / n
    }
}

/// `v / |v|` in Q14 for components below `2^14`, or `None` when |v| < 2^12 (too short for
/// the coarse precision: the exact path decides).
fn unit_q14([x, y, z]: [i32; 3]) -> Option<[i32; 3]> {
    let n = isqrt_u32((x * x + y * y + z * z) as u32) as i32;
    if n < 1 << 12 {
        return None;
    }
    Some([div_q14(x, n), div_q14(y, n), div_q14(z, n)])
}

/// The rotation of raw 6D channels (Q16) as Q14 columns `[c0, c1, c2]` to about 2^-12, in
/// 32-bit arithmetic but for the projection of the second column (SMULL on the Cortex-M4):
/// the in-range test's frame. `None` (the exact path decides) when a component is beyond 4.0
/// or a column is too short or the two nearly parallel.
fn coarse_frame(six: &[i64; 6]) -> Option<[[i32; 3]; 3]> {
    let [a0, a1, a2, b0, b1, b2] = *six;
    if (a0.unsigned_abs()
        | a1.unsigned_abs()
        | a2.unsigned_abs()
        | b0.unsigned_abs()
        | b1.unsigned_abs()
        | b2.unsigned_abs())
        >= 1 << 18
    {
        return None;
    }
    let [u0, u1, u2] = unit_q14(below_2_14([a0, a1, a2]))?;
    // Q14 x Q16 products below 2^33; the projection p in Q16.
    let p = (u0 as i64 * b0 + u1 as i64 * b1 + u2 as i64 * b2 + (1 << 13)) >> 14;
    let off = |u: i32| (u as i64 * p + (1 << 13)) >> 14;
    let (w0, w1, w2) = (b0 - off(u0), b1 - off(u1), b2 - off(u2));
    // u's rounding moves w by about |b| 2^-14: a w shorter than |b| / 4 (the columns within
    // 15 degrees of parallel) is left to the exact path.
    if 16 * (w0 * w0 + w1 * w1 + w2 * w2) < b0 * b0 + b1 * b1 + b2 * b2 {
        return None;
    }
    let [v0, v1, v2] = unit_q14(below_2_14([w0, w1, w2]))?;
    let cross = |a: i32, b: i32, c: i32, d: i32| (a * b - c * d + (1 << 13)) >> 14;
    Some([[u0, u1, u2], [v0, v1, v2], [cross(u1, v2, u2, v1), cross(u2, v0, u0, v2), cross(u0, v1, u1, v0)]])
}

/// The twist vector `(y, x)` of a coarse frame ([`crate::rig::twist_vector`]'s, by columns).
fn coarse_twist([c0, c1, c2]: &[[i32; 3]; 3], axis: Axis) -> [i32; 2] {
    match axis {
        Axis::X => [c1[2] - c2[1], c1[1] + c2[2]],
        Axis::Y => [c2[0] - c0[2], c0[0] + c2[2]],
        Axis::Z => [c0[1] - c1[0], c0[0] + c1[1]],
    }
}

impl Entry {
    fn new(limit: TwistLimit) -> Entry {
        let unit = |a: i64| {
            let b = div_round(a << 16, 360) as u32;
            [round_shift(cos_q30(b), 16) as i32, round_shift(sin_q30(b), 16) as i32]
        };
        // The coarse test's bounds, inset by its error: what it passes is inside.
        let (lo, hi) = (limit.lo + COARSE_INSET, limit.hi - COARSE_INSET);
        Entry { limit, lo_v: unit(lo), hi_v: unit(hi), coarse: lo < hi }
    }

    /// Whether the twist whose coarse vector is `[y, x]` (components below 2^15) is surely
    /// in `[lo, hi]` (the arc from `lo` counter-clockwise to `hi`): inside the bounds inset by
    /// [`COARSE_INSET`], away from the twist's singularity (a swing near half a turn, where
    /// the vector is short). `false` leaves the answer to the exact path.
    fn surely_contains(&self, [y, x]: [i32; 2]) -> bool {
        if !self.coarse || x * x + y * y < 1 << 26 {
            return false;
        }
        // a x b with |a| <= 2^14 and |b| < 2^15: below 2^30.
        let cross = |a: [i32; 2], b: [i32; 2]| a[0] * b[1] - a[1] * b[0];
        let v = [x, y];
        if self.limit.hi - self.limit.lo - 2 * COARSE_INSET <= HALF_TURN {
            cross(self.lo_v, v) >= 0 && cross(v, self.hi_v) >= 0
        } else {
            // Outside only strictly within the complement, an arc under half a turn.
            !(cross(self.hi_v, v) > 0 && cross(v, self.lo_v) > 0)
        }
    }
}

/// One limited joint: its entries and its rotation channels' normalisation, read from the
/// model once.
#[derive(Clone, Copy, Debug, Default)]
struct Group {
    /// First rotation channel.
    base: usize,
    /// Its entries, `list[start..end]`.
    start: usize,
    end: usize,
    mean: [i32; 6],
    std: [i32; 6],
}

/// The constraints of one rig on one model (at most one per joint and axis).
#[derive(Clone, Debug, Default)]
pub struct JointLimits {
    /// Sorted by joint.
    list: heapless::Vec<Entry, MAX_SERVOS>,
    groups: heapless::Vec<Group, MAX_SERVOS>,
    frac: u32,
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
        JointLimits { list: heapless::Vec::new(), groups: heapless::Vec::new(), frac: 0 }
    }

    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    pub fn iter(&self) -> impl Iterator<Item = &TwistLimit> {
        self.list.iter().map(|e| &e.limit)
    }

    /// The twist ranges that keep every servo of `rig` (parsed for `model`, whose frames
    /// [`JointLimits::project`] then takes) at least `margin` (Q16 degrees of servo
    /// angle, clamped to `0..=10` degrees) inside its soft limits. A servo with gain 0 (its
    /// target does not depend on the joint) and servos on the root joint give no constraint;
    /// two servos on one joint and axis give the intersection (its middle where they do not
    /// overlap). A range that reaches round the whole circle is no constraint.
    pub fn from_rig(rig: &Rig, model: &Model, margin: i64) -> JointLimits {
        let margin = margin.clamp(0, 10 * DEGREE);
        let mut out = JointLimits::new();
        // A gaze servo follows no joint.
        for s in rig.servos.iter().filter(|s| s.gain != 0 && s.joint != 0 && !s.gaze) {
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
        out.group(model);
        out
    }

    /// Groups the sorted entries by joint, with each joint's channel constants.
    fn group(&mut self, model: &Model) {
        let layout = FeatureLayout::new(model.dims.joints, model.dims.contacts);
        self.frac = model.dims.buffer_frac_bits;
        self.groups.clear();
        let mut start = 0;
        while let Some(joint) = self.list.get(start).map(|e| e.limit.joint) {
            let end = start + self.list.iter().skip(start).take_while(|e| e.limit.joint == joint).count();
            // Joints past the model's (a rig parsed for another model) are left out.
            if joint < model.dims.joints {
                let base = layout.rotations() + 6 * joint;
                let mut g = Group { base, start, end, ..Group::default() };
                for k in 0..6 {
                    if let (Some(m), Some(s)) = (g.mean.get_mut(k), g.std.get_mut(k)) {
                        (*m, *s) = (model.mean.get(base + k), model.std.get(base + k));
                    }
                }
                // At most one group per entry.
                let _ = self.groups.push(g);
            }
            start = end.max(start + 1);
        }
    }

    /// Adds a constraint, intersected with one already on the same joint and axis.
    fn add(&mut self, l: TwistLimit) {
        if let Some(e) = self.list.iter_mut().find(|e| e.limit.joint == l.joint && e.limit.axis == l.axis) {
            let (lo, hi) = (e.limit.lo.max(l.lo), e.limit.hi.min(l.hi));
            let (lo, hi) = if lo <= hi { (lo, hi) } else { ((lo + hi) / 2, (lo + hi) / 2) };
            *e = Entry::new(TwistLimit { lo, hi, ..l });
        } else {
            // Sorted by joint, a rig's order within one; at most one entry per servo, and a
            // rig has at most MAX_SERVOS.
            let at = self.list.iter().position(|e| e.limit.joint > l.joint).unwrap_or(self.list.len());
            let _ = self.list.insert(at, Entry::new(l));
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
    pub fn project(&self, row: &mut [i16], saturations: &mut u32) -> u32 {
        let frac = self.frac;
        let mut changed = 0;
        for g in &self.groups {
            let (Some(group), Some(x)) = (self.list.get(g.start..g.end), row.get(g.base..g.base + 6)) else {
                continue;
            };
            // Raw channels, Q16, as `Decoder::raw_q16`.
            let mut six = [0i64; 6];
            for ((v, &x), (&m, &s)) in six.iter_mut().zip(x).zip(g.mean.iter().zip(&g.std)) {
                *v = m as i64 + round_shift(x as i64 * s as i64, frac);
            }
            // Most frames are inside, which the coarse frame tells; the exact path checks the
            // rest and projects those outside.
            if let Some(f) = coarse_frame(&six) {
                if group.iter().all(|e| e.surely_contains(coarse_twist(&f, e.limit.axis))) {
                    continue;
                }
            }
            let mut r = rotation_from_6d(six);
            let mut moved = false;
            for _ in 0..ROUNDS {
                let mut this_round = false;
                for l in group.iter().map(|e| &e.limit) {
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
            let [r0, r1, _, r3, r4, _, r6, r7, _] = r;
            let Some(out) = row.get_mut(g.base..g.base + 6) else { continue };
            for ((v, m), (&mean, &std)) in out.iter_mut().zip([r0, r3, r6, r1, r4, r7]).zip(g.mean.iter().zip(&g.std)) {
                *v = crate::decode::channel_of(round_shift(m, 14), mean, std, frac, saturations);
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

    /// A deterministic spread of 6D inputs: near-unit and non-unit columns, every octant.
    fn spread(n: usize) -> std::vec::Vec<[i64; 6]> {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            ((state >> 40) as i64 % 150_000) - 75_000
        };
        (0..n).map(|_| [next(), next(), next(), next(), next(), next()]).collect()
    }

    #[test]
    fn the_coarse_frame_gives_the_exact_twist_within_its_inset() {
        let mut worst = 0f64;
        for six in spread(20_000) {
            let Some(f) = coarse_frame(&six) else { continue };
            let r = rotation_from_6d(six);
            for axis in [Axis::X, Axis::Y, Axis::Z] {
                let [y, x] = coarse_twist(&f, axis);
                if x * x + y * y < 1 << 26 {
                    continue;
                }
                let coarse = crate::rig::atan2_binary(y as i64, x as i64) * 45 / (1 << 13);
                worst = worst.max(wrap(coarse - twist_deg_q30(&r, axis)).abs() as f64 / DEGREE as f64);
            }
        }
        assert!(worst < 0.06, "worst {worst} degrees");
    }

    #[test]
    fn what_the_coarse_test_passes_is_inside_and_it_passes_most() {
        let (mut passed, mut tried) = (0, 0);
        for (lo, hi) in [(-100, 100), (-5, 130), (-120, 20), (-179, 179), (-30, 30), (30, 180), (-150, 80)] {
            for axis in [Axis::X, Axis::Y, Axis::Z] {
                let e = Entry::new(TwistLimit { joint: 1, axis, lo: lo * DEGREE, hi: hi * DEGREE });
                for six in spread(3_000) {
                    let exact = twist_deg_q30(&rotation_from_6d(six), axis);
                    let inside = exact >= e.limit.lo && exact <= e.limit.hi;
                    tried += u32::from(inside);
                    if coarse_frame(&six).is_some_and(|f| e.surely_contains(coarse_twist(&f, axis))) {
                        assert!(inside, "[{lo}, {hi}] {axis:?}: passed {six:?}, twist {exact}");
                        passed += 1;
                    }
                }
            }
        }
        // Random columns are often near parallel or near the singularity; real frames less so.
        assert!(passed * 2 > tried, "the coarse test passed {passed} of {tried} inside");
    }

    #[test]
    fn a_narrow_range_is_left_to_the_exact_path() {
        let e = Entry::new(TwistLimit { joint: 1, axis: Axis::X, lo: 10 * DEGREE, hi: 10 * DEGREE });
        assert!(!e.surely_contains([0, 30_000]));
        assert!(!e.surely_contains([5_000, 28_000]));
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
