//! Servo mapping: a rig description (JSON, read with `serde-json-core`) maps joint rotations to
//! servo pulses, resamples from the model's frame rate to the servo update rate, and limits
//! position, speed and acceleration. Shared by `host-sim` and the firmware.
//!
//! Per servo, each model frame gives `target = gain * angle + offset_deg`, where `angle` is the
//! joint's local rotation's twist about `axis` (swing-twist decomposition:
//! `atan2(R21 - R12, R11 + R22)` for x, and likewise for y and z), in degrees. Targets are
//! clamped to `[min_deg, max_deg]` (a limit hit), resampled by Catmull-Rom (C1, two frames of
//! look-ahead), then followed with at most `max_speed_dps` and `max_accel_dps2`, braking early
//! enough that the position never passes the target's side of a soft limit. The pulse is
//! `center_us + direction * position * us_per_deg`, clamped to `[min_us, max_us]`.
//!
//! Units: angles are Q16 degrees in i64; pulses are quarter-microseconds (Pololu's unit).

use crate::blob::Model;
use crate::decode::Pose;
use crate::error::Error;
use crate::fixed::{isqrt_u64, round_shift};
use crate::tables::CORDIC_ATAN;
use serde::Deserialize;

pub const MAX_SERVOS: usize = 32;
/// The largest channel a rig servo may have (a DMX universe's last address).
pub const MAX_CHANNEL: u16 = 512;
const ONE_DEG: i64 = 1 << 16;

fn default_rate() -> u16 {
    50
}
fn default_watchdog() -> u32 {
    200
}
fn default_gain() -> f32 {
    1.0
}
fn default_direction() -> i8 {
    1
}

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct ServoJson<'a> {
    name: &'a str,
    channel: u16,
    joint: &'a str,
    axis: &'a str,
    #[serde(default = "default_gain")]
    gain: f32,
    #[serde(default)]
    offset_deg: f32,
    min_deg: f32,
    max_deg: f32,
    #[serde(default)]
    home_deg: f32,
    max_speed_dps: f32,
    max_accel_dps2: f32,
    min_us: u16,
    max_us: u16,
    center_us: u16,
    us_per_deg: f32,
    #[serde(default = "default_direction")]
    direction: i8,
    /// This servo's joint's share of an attention turn about its axis (`crate::attention`).
    #[serde(default)]
    attention: f32,
    /// On a DMX link: one slot (8) or two, coarse and fine (16).
    #[serde(default)]
    dmx_bits: u8,
}

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct RigJson<'a> {
    name: &'a str,
    #[serde(default = "default_rate")]
    update_hz: u16,
    #[serde(default = "default_watchdog")]
    watchdog_ms: u32,
    #[serde(borrow)]
    servos: heapless::Vec<ServoJson<'a>, MAX_SERVOS>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Axis {
    X,
    Y,
    Z,
}

/// One servo, in integer units.
#[derive(Clone, Copy, Debug)]
pub struct Servo<'a> {
    pub name: &'a str,
    /// The link's channel, bus ID or pin; on a DMX link the DMX address (1..=512).
    pub channel: u16,
    pub joint: usize,
    pub axis: Axis,
    /// Q16.
    pub gain: i64,
    /// Q16 degrees.
    pub offset: i64,
    pub min: i64,
    pub max: i64,
    pub home: i64,
    /// Q16 degrees per update tick, and per tick squared.
    pub max_speed: i64,
    pub max_accel: i64,
    /// Quarter-microseconds.
    pub min_pulse: i64,
    pub max_pulse: i64,
    pub center_pulse: i64,
    /// Quarter-microseconds per degree, Q16.
    pub pulse_per_deg: i64,
    pub direction: i64,
    /// The joint's share (Q15) of an attention turn about `axis` (0: none given).
    pub attention: i64,
    /// Two DMX slots (coarse, fine) instead of one.
    pub dmx_16: bool,
    /// The servo follows the attention overlay's gaze about `axis` (`y`: yaw, `x`: pitch), not
    /// the joint: eyes, which the model has no joint for.
    pub gaze: bool,
}

#[derive(Clone, Debug)]
pub struct Rig<'a> {
    pub name: &'a str,
    pub update_hz: u32,
    pub watchdog_ms: u32,
    pub servos: heapless::Vec<Servo<'a>, MAX_SERVOS>,
}

/// The largest `|gain|` a rig servo may have (a joint-to-servo gearing factor).
pub const MAX_GAIN: f32 = 100.0;

/// An f32 from JSON in Q16; one copy of the conversion for every caller (it is large).
#[inline(never)]
pub(crate) fn q16(v: f32) -> i64 {
    // The JSON numbers are f32; the conversion is exact and identical on every target.
    fixed::types::I48F16::saturating_from_num(v).to_bits()
}

fn finite(v: f32, servo: usize, what: &'static str) -> Result<f32, Error> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(Error::RigValue { servo, what })
    }
}

impl<'a> Rig<'a> {
    /// Parses a rig and resolves joint names against the model's skeleton.
    ///
    /// # Errors
    /// [`Error::RigField`] (a field unknown, repeated, missing or of the wrong type, with the
    /// servo and the field named where the JSON allows), [`Error::RigJson`] (malformed JSON),
    /// [`Error::RigUnknownJoint`] and [`Error::RigValue`] (a value out of its range).
    pub fn parse(json: &'a [u8], model: &Model) -> Result<Rig<'a>, Error> {
        let (r, _) = serde_json_core::from_slice::<RigJson<'a>>(json).map_err(|e| {
            if matches!(
                e,
                serde_json_core::de::Error::CustomError
                    | serde_json_core::de::Error::InvalidNumber
                    | serde_json_core::de::Error::InvalidType
            ) {
                if let Some(named) = crate::rig_fields::diagnose(json) {
                    return named;
                }
            }
            Error::RigJson {
                problem: match e {
                    serde_json_core::de::Error::EofWhileParsingValue
                    | serde_json_core::de::Error::EofWhileParsingObject
                    | serde_json_core::de::Error::EofWhileParsingList
                    | serde_json_core::de::Error::EofWhileParsingString
                    | serde_json_core::de::Error::EofWhileParsingNumber => "ends early",
                    serde_json_core::de::Error::InvalidNumber | serde_json_core::de::Error::InvalidType => {
                        "a value has the wrong type or is not a valid number"
                    }
                    serde_json_core::de::Error::ExpectedColon
                    | serde_json_core::de::Error::ExpectedListCommaOrEnd
                    | serde_json_core::de::Error::ExpectedObjectCommaOrEnd
                    | serde_json_core::de::Error::ExpectedSomeIdent
                    | serde_json_core::de::Error::ExpectedSomeValue
                    | serde_json_core::de::Error::KeyMustBeAString
                    | serde_json_core::de::Error::TrailingComma => "syntax error",
                    serde_json_core::de::Error::TrailingCharacters => "unexpected text after the rig object",
                    serde_json_core::de::Error::EscapedStringIsTooLong
                    | serde_json_core::de::Error::InvalidEscapeSequence => "a string uses escapes (not supported)",
                    serde_json_core::de::Error::CustomError => {
                        "a required field is missing, a field is unknown or repeated, or more than 32 servos"
                    }
                    _ => "malformed JSON",
                },
            }
        })?;
        if r.update_hz == 0 || r.update_hz > 1000 {
            return Err(Error::RigValue { servo: usize::MAX, what: "update_hz (1..=1000)" });
        }
        // 0 would send the servos home at every tick.
        if r.watchdog_ms == 0 || r.watchdog_ms > 60_000 {
            return Err(Error::RigValue { servo: usize::MAX, what: "watchdog_ms (1..=60000)" });
        }
        let rate = r.update_hz as f32;
        let mut servos = heapless::Vec::new();
        // The attention shares given on the x and on the y servos.
        let mut shares = [0i64; 2];
        for (i, s) in r.servos.iter().enumerate() {
            let joint =
                model.joints.iter().position(|j| j.name() == s.joint).ok_or(Error::RigUnknownJoint { servo: i })?;
            let (axis, gaze) = match s.axis {
                "x" | "X" => (Axis::X, false),
                "y" | "Y" => (Axis::Y, false),
                "z" | "Z" => (Axis::Z, false),
                "gaze_x" => (Axis::X, true),
                "gaze_y" => (Axis::Y, true),
                _ => return Err(Error::RigValue { servo: i, what: "axis (x, y, z, gaze_x or gaze_y)" }),
            };
            for v in [
                s.gain,
                s.offset_deg,
                s.home_deg,
                s.us_per_deg,
                s.min_deg,
                s.max_deg,
                s.max_speed_dps,
                s.max_accel_dps2,
            ] {
                finite(v, i, "a number (not finite)")?;
            }
            // All finite from here, so plain comparisons are total.
            // |twist| <= 180 degrees, so a target is within 100 x 180 + 360 degrees: its Q16
            // products stay far inside i64.
            if s.gain.abs() > MAX_GAIN {
                return Err(Error::RigValue { servo: i, what: "gain (|gain| <= 100)" });
            }
            if s.offset_deg.abs() > 360.0 {
                return Err(Error::RigValue { servo: i, what: "offset_deg (within +-360)" });
            }
            if s.min_deg >= s.max_deg || s.min_deg < -360.0 || s.max_deg > 360.0 {
                return Err(Error::RigValue { servo: i, what: "min_deg < max_deg, within +-360" });
            }
            if s.home_deg < s.min_deg || s.home_deg > s.max_deg {
                return Err(Error::RigValue { servo: i, what: "home_deg inside [min_deg, max_deg]" });
            }
            if s.max_speed_dps <= 0.0 || s.max_speed_dps > 10_000.0 {
                return Err(Error::RigValue { servo: i, what: "max_speed_dps in (0, 10000]" });
            }
            if s.max_accel_dps2 <= 0.0 || s.max_accel_dps2 > 1_000_000.0 {
                return Err(Error::RigValue { servo: i, what: "max_accel_dps2 in (0, 1e6]" });
            }
            if !(s.min_us < s.center_us && s.center_us < s.max_us && s.max_us <= 4000) {
                return Err(Error::RigValue { servo: i, what: "min_us < center_us < max_us <= 4000" });
            }
            if s.us_per_deg.abs() == 0.0 || s.us_per_deg.abs() >= 100.0 || (s.direction != 1 && s.direction != -1) {
                return Err(Error::RigValue { servo: i, what: "us_per_deg (0 < |v| < 100) and direction (1 or -1)" });
            }
            if s.channel > MAX_CHANNEL {
                return Err(Error::RigValue { servo: i, what: "channel (0..=512)" });
            }
            if !matches!(s.dmx_bits, 0 | 8 | 16) {
                return Err(Error::RigValue { servo: i, what: "dmx_bits (8 or 16)" });
            }
            if r.servos.iter().take(i).any(|o| o.channel == s.channel) {
                return Err(Error::RigValue { servo: i, what: "channel (used by an earlier servo)" });
            }
            if !(0.0..=1.0).contains(&s.attention) || (s.attention > 0.0 && (axis == Axis::Z || joint == 0 || gaze)) {
                return Err(Error::RigValue { servo: i, what: "attention (0..1, an x or y servo, not the root)" });
            }
            let attention = q16(s.attention) >> 1;
            if let Some(sum) = shares.get_mut(usize::from(axis == Axis::Y)) {
                *sum += attention;
            }
            let per_tick = q16(s.max_speed_dps / rate).max(1);
            let per_tick2 = q16(s.max_accel_dps2 / (rate * rate)).max(1);
            let _ = servos.push(Servo {
                name: s.name,
                channel: s.channel,
                joint,
                axis,
                gain: q16(s.gain),
                offset: q16(s.offset_deg),
                min: q16(s.min_deg),
                max: q16(s.max_deg),
                home: q16(s.home_deg),
                max_speed: per_tick,
                max_accel: per_tick2,
                min_pulse: 4 * s.min_us as i64,
                max_pulse: 4 * s.max_us as i64,
                center_pulse: 4 * s.center_us as i64,
                pulse_per_deg: q16(4.0 * s.us_per_deg),
                direction: s.direction as i64,
                attention: if gaze { 0 } else { attention },
                dmx_16: s.dmx_bits == 16,
                gaze,
            });
        }
        if servos.is_empty() {
            return Err(Error::RigValue { servo: usize::MAX, what: "servos (at least one)" });
        }
        // At most four joints with shares (the overlay's chain).
        let shared = |i: usize, s: &Servo| {
            s.attention > 0 && !servos.iter().take(i).any(|o: &Servo| o.attention > 0 && o.joint == s.joint)
        };
        if servos.iter().enumerate().filter(|(i, s)| shared(*i, s)).count() > crate::attention::MAX_SHARED {
            return Err(Error::RigValue { servo: usize::MAX, what: "attention (at most 4 joints with shares)" });
        }
        // Within a hundredth of one, per axis given.
        for sum in shares {
            if sum > 0 && (sum - (1 << 15)).abs() > 328 {
                return Err(Error::RigValue { servo: usize::MAX, what: "attention (each axis's shares sum to 1)" });
            }
        }
        Ok(Rig { name: r.name, update_hz: r.update_hz as u32, watchdog_ms: r.watchdog_ms, servos })
    }

    /// Pulse (quarter-microseconds) of servo `i` at angle `deg` (Q16), and whether it was clamped.
    pub fn pulse(&self, i: usize, deg: i64) -> (u16, bool) {
        let Some(s) = self.servos.get(i) else { return (0, true) };
        let p = self.pulse_unclamped(i, deg);
        let c = p.clamp(s.min_pulse, s.max_pulse);
        (c.clamp(0, u16::MAX as i64) as u16, c != p)
    }

    /// The pulse (quarter-microseconds) servo `i`'s mapping gives angle `deg` (Q16), before
    /// its pulse range clamps it (0 for no such servo).
    pub fn pulse_unclamped(&self, i: usize, deg: i64) -> i64 {
        self.servos.get(i).map_or(0, |s| s.center_pulse + s.direction * round_shift(deg * s.pulse_per_deg, 32))
    }
}

/// `atan2(y, x)` as a binary angle (2^32 = one turn, as i64 in (-2^31, 2^31]) by CORDIC.
/// Not inlined: one copy of the loop serves every caller.
#[inline(never)]
pub fn atan2_binary(y: i64, x: i64) -> i64 {
    if x == 0 && y == 0 {
        return 0;
    }
    // Scale into a comfortable range (the angle does not depend on the length).
    let (mut x, mut y) = (x, y);
    while x.abs() > (1 << 40) || y.abs() > (1 << 40) {
        x >>= 1;
        y >>= 1;
    }
    while x.abs() < (1 << 30) && y.abs() < (1 << 30) {
        x <<= 1;
        y <<= 1;
    }
    // Rotate into the right half-plane.
    let mut angle = 0i64;
    if x < 0 {
        let (nx, ny) = if y >= 0 { (y, -x) } else { (-y, x) };
        angle = if y >= 0 { 1 << 30 } else { -(1 << 30) };
        x = nx;
        y = ny;
    }
    for (i, a) in CORDIC_ATAN.iter().enumerate() {
        let (dx, dy) = (y >> i, x >> i);
        if y > 0 {
            x += dx;
            y -= dy;
            angle += a;
        } else {
            x -= dx;
            y += dy;
            angle -= a;
        }
    }
    angle
}

/// `(y, x)` whose angle is the twist of `r` (row-major, Q30) about `axis`: twice the angle
/// of the quaternion's `(w, axis component)`, so `(2wq, w^2 - q^2)` up to scale.
pub fn twist_vector(r: &[i64; 9], axis: Axis) -> (i64, i64) {
    let m = |i: usize| r.get(i).copied().unwrap_or(0);
    match axis {
        Axis::X => (m(7) - m(5), m(4) + m(8)),
        Axis::Y => (m(2) - m(6), m(0) + m(8)),
        Axis::Z => (m(3) - m(1), m(0) + m(4)),
    }
}

/// Twist of a rotation matrix (row-major, `I2F30`) about a local axis, Q16 degrees.
pub fn twist_deg(r: &[fixed::types::I2F30; 9], axis: Axis) -> i64 {
    twist_deg_q30(&r.map(|v| v.to_bits() as i64), axis)
}

/// [`twist_deg`] of a matrix held as Q30 values in i64.
pub fn twist_deg_q30(r: &[i64; 9], axis: Axis) -> i64 {
    let (y, x) = twist_vector(r, axis);
    // Binary angle -> Q16 degrees: a * 360 * 2^16 / 2^32 = a * 45 / 2^13.
    round_shift(atan2_binary(y, x) * 45, 13)
}

/// Servo targets (Q16 degrees, gain and offset applied, not yet clamped) of one pose.
pub fn targets(rig: &Rig, pose: &Pose, out: &mut [i64]) {
    targets_with_gaze(rig, pose, [0, 0], out);
}

/// [`targets`], the gaze servos (`gaze_x`, `gaze_y`) at `gaze` (yaw, pitch; Q16 degrees: the
/// attention overlay's lead, `crate::live::Live::gaze_lead`).
pub fn targets_with_gaze(rig: &Rig, pose: &Pose, gaze: [i64; 2], out: &mut [i64]) {
    for (s, o) in rig.servos.iter().zip(out.iter_mut()) {
        let angle = match (s.gaze, s.axis) {
            (true, Axis::Y) => gaze[0],
            (true, _) => gaze[1],
            _ => pose.rotations.get(s.joint).map_or(0, |r| twist_deg(r, s.axis)),
        };
        *o = round_shift(angle * s.gain, 16) + s.offset;
    }
}

/// What one servo did over a run.
#[derive(Clone, Copy, Debug, Default)]
pub struct ServoStats {
    /// Targets outside the soft limits (clamped).
    pub limit_hits: u32,
    /// Pulses clamped to the pulse range.
    pub pulse_clamps: u32,
    /// Ticks where the speed or acceleration limit shaped the motion.
    pub rate_limited: u32,
}

/// Resamples model frames to servo ticks and applies the limits. Frames go in with
/// [`Driver::push_frame`] while [`Driver::needs_frame`]; every [`Driver::tick`] gives one set of
/// pulses.
#[derive(Clone, Debug)]
pub struct Driver {
    fps: u32,
    rate: u32,
    /// Last four model frames' clamped targets, oldest first.
    history: [[i64; MAX_SERVOS]; 4],
    frames: u64,
    ticks: u64,
    pos: [i64; MAX_SERVOS],
    vel: [i64; MAX_SERVOS],
    pub stats: [ServoStats; MAX_SERVOS],
    servos: usize,
}

/// Largest speed from which braking at `a` per tick stops within `d`: `n a` with
/// `a n (n + 1) / 2 <= d`.
fn brake(d: i64, a: i64) -> i64 {
    if d <= 0 || a <= 0 {
        return 0;
    }
    let ratio = (d / a).max(0) as u64;
    let mut n = ((isqrt_u64(8 * ratio + 1) as i64) - 1) / 2;
    while n > 0 && a * n * (n + 1) / 2 > d {
        n -= 1;
    }
    n * a
}

impl Driver {
    /// Starts every servo at rest at its home angle.
    pub fn new(rig: &Rig, fps: u32) -> Driver {
        let mut pos = [0i64; MAX_SERVOS];
        for (p, s) in pos.iter_mut().zip(rig.servos.iter()) {
            *p = s.home;
        }
        let mut history = [[0i64; MAX_SERVOS]; 4];
        for h in history.iter_mut() {
            *h = pos;
        }
        Driver {
            fps: fps.max(1),
            rate: rig.update_hz.max(1),
            history,
            frames: 0,
            ticks: 0,
            pos,
            vel: [0; MAX_SERVOS],
            stats: [ServoStats::default(); MAX_SERVOS],
            servos: rig.servos.len(),
        }
    }

    /// Model frames needed before the next tick (Catmull-Rom reads two frames ahead).
    pub fn needs_frame(&self) -> bool {
        let j = self.ticks * self.fps as u64 / self.rate as u64;
        self.frames < j + 3
    }

    /// Adds the next model frame's targets (from [`targets`]).
    pub fn push_frame(&mut self, rig: &Rig, targets: &[i64]) {
        let mut t = [0i64; MAX_SERVOS];
        for (i, (s, v)) in rig.servos.iter().zip(targets).enumerate() {
            let c = (*v).clamp(s.min, s.max);
            if c != *v {
                if let Some(st) = self.stats.get_mut(i) {
                    st.limit_hits += 1;
                }
            }
            if let Some(ti) = t.get_mut(i) {
                *ti = c;
            }
        }
        self.history.rotate_left(1);
        self.history[3] = t;
        self.frames += 1;
    }

    /// The resampled target of servo `i` at the current tick.
    fn resampled(&self, i: usize) -> i64 {
        // Tick k is at model time k fps / rate frames; frames pushed are 0..self.frames and
        // history[3] is frame self.frames - 1. Interpolate between frames j and j + 1.
        let num = self.ticks * self.fps as u64;
        let j = num / self.rate as u64;
        let u = (((num % self.rate as u64) << 15) / self.rate as u64) as i64; // Q15
                                                                              // history[k] holds frame self.frames - 4 + k; we need frames j-1, j, j+1, j+2.
        let base = self.frames as i64 - 4;
        let get = |f: i64| {
            let k = (f - base).clamp(0, 3) as usize;
            self.history.get(k).and_then(|h| h.get(i)).copied().unwrap_or(0)
        };
        let j = j as i64;
        let (p0, p1, p2, p3) = (get(j - 1), get(j), get(j + 1), get(j + 2));
        let a1 = p2 - p0;
        let a2 = 2 * p0 - 5 * p1 + 4 * p2 - p3;
        let a3 = -p0 + 3 * p1 - 3 * p2 + p3;
        let h = round_shift(a3 * u, 15) + a2;
        let h = round_shift(h * u, 15) + a1;
        let h = round_shift(h * u, 15) + 2 * p1;
        round_shift(h, 1)
    }

    /// One servo update: follows the resampled stream (or home, when `home` is set: the
    /// watchdog or a shutdown) within the limits; writes pulses (quarter-microseconds) and
    /// positions (Q16 degrees) per servo. The stream's clock advances one tick.
    pub fn tick(&mut self, rig: &Rig, home: bool, pulses: &mut [u16], positions: &mut [i64]) {
        self.step(rig, home, pulses, positions);
        self.ticks += 1;
    }

    /// A servo update towards home that leaves the stream's clock where it is (a soft start
    /// before the stream: its first frame plays at the first [`Driver::tick`] after it).
    pub fn hold(&mut self, rig: &Rig, pulses: &mut [u16], positions: &mut [i64]) {
        self.step(rig, true, pulses, positions);
    }

    fn step(&mut self, rig: &Rig, home: bool, pulses: &mut [u16], positions: &mut [i64]) {
        for (i, s) in rig.servos.iter().enumerate().take(self.servos) {
            let target = if home { s.home } else { self.resampled(i).clamp(s.min, s.max) };
            let (p, v) = (self.pos.get(i).copied().unwrap_or(0), self.vel.get(i).copied().unwrap_or(0));
            let e = target - p;
            let mut goal = e.signum() * brake(e.abs(), s.max_accel).min(s.max_speed);
            // Never head for a soft limit faster than it allows stopping.
            goal = goal.clamp(-brake(p - s.min, s.max_accel), brake(s.max - p, s.max_accel));
            // Arrive exactly when the remaining error is smaller than a step.
            if e.abs() <= s.max_accel && v.abs() <= s.max_accel {
                goal = e;
            }
            let nv = goal.clamp(v - s.max_accel, v + s.max_accel).clamp(-s.max_speed, s.max_speed);
            let np = (p + nv).clamp(s.min, s.max);
            if let Some(st) = self.stats.get_mut(i) {
                st.rate_limited += u32::from(np != target);
            }
            if let Some(x) = self.pos.get_mut(i) {
                *x = np;
            }
            if let Some(x) = self.vel.get_mut(i) {
                *x = np - p;
            }
            let (pulse, clamped) = rig.pulse(i, np);
            if let Some(st) = self.stats.get_mut(i) {
                st.pulse_clamps += u32::from(clamped);
            }
            if let Some(o) = pulses.get_mut(i) {
                *o = pulse;
            }
            if let Some(o) = positions.get_mut(i) {
                *o = np;
            }
        }
    }

    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Whether every servo is at rest at home (after a homing sequence).
    pub fn at_home(&self, rig: &Rig) -> bool {
        rig.servos.iter().enumerate().all(|(i, s)| self.pos.get(i) == Some(&s.home) && self.vel.get(i) == Some(&0))
    }
}

/// One degree in the Q16 angle unit.
pub const DEGREE: i64 = ONE_DEG;

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    #[test]
    fn cordic_atan2_is_accurate_in_every_quadrant() {
        let mut worst = 0f64;
        for i in 0..720 {
            let a = (i as f64 * 0.5 - 179.75).to_radians();
            let (y, x) = ((a.sin() * 1e9) as i64, (a.cos() * 1e9) as i64);
            let got = atan2_binary(y, x) as f64 / 4294967296.0 * 360.0;
            worst = worst.max((got - a.to_degrees()).abs());
        }
        assert!(worst < 1e-5, "worst {worst} degrees");
        assert_eq!(atan2_binary(0, 0), 0);
        assert!((atan2_binary(0, -5) as f64 / 4294967296.0 * 360.0).abs() - 180.0 < 1e-6);
    }

    #[test]
    fn brake_profile_stops_within_the_distance() {
        for a in [1, 7, 100, 5000] {
            for d in [0, 1, 5, 99, 1000, 123_456, 10_000_000] {
                let mut v = brake(d, a);
                let mut travelled = 0;
                while v > 0 {
                    travelled += v;
                    v -= a;
                }
                assert!(travelled <= d, "a {a} d {d}: travelled {travelled}");
            }
        }
    }
}
