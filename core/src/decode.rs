//! Fixed-point decoding of emitted frames: denormalisation, root integration and 6D -> rotation
//! matrix, integer-only (the same arithmetic as `tedi-motion`'s float `features::decode`).
//!
//! Formats: raw channel values Q16; heading a binary angle (`u32`, a full turn is 2^32, so it
//! wraps without drift); root position Q16 metres in i64 (no wrap for 2^47 m); rotation
//! matrices Q30 (`I2F30`).

use crate::blob::{Model, MAX_CONTACTS, MAX_JOINTS};
use crate::fixed::{isqrt_u64, round_shift};
use crate::tables::SIN_Q30;
use fixed::types::{I16F16, I2F30};

/// One decoded frame.
#[derive(Clone, Debug)]
pub struct Pose {
    pub frame: u64,
    /// World root position (x, height, z), metres.
    pub root: [I16F16; 3],
    /// Heading about +y as a binary angle (2^32 = one turn).
    pub heading: u32,
    /// Local joint rotations (row-major 3x3); the root's includes the heading, as in BVH.
    pub rotations: heapless::Vec<[I2F30; 9], MAX_JOINTS>,
    /// Contact label above 0.5, per contact point.
    pub contacts: heapless::Vec<bool, MAX_CONTACTS>,
}

/// Root state carried from frame to frame.
#[derive(Clone, Copy, Debug, Default)]
pub struct Decoder {
    heading: u32,
    x_q16: i64,
    z_q16: i64,
    frames: u64,
}

const ONE_Q30: i64 = 1 << 30;

/// `sin(a)` in Q30 for a binary angle.
pub fn sin_q30(a: u32) -> i64 {
    let quadrant = a >> 30;
    let p = a & ((1 << 30) - 1);
    let p = if quadrant & 1 == 1 { (1u32 << 30) - p } else { p };
    let (idx, frac) = ((p >> 22) as usize, (p & ((1 << 22) - 1)) as i64);
    let t0 = SIN_Q30.get(idx).copied().unwrap_or(0) as i64;
    let t1 = SIN_Q30.get(idx + 1).copied().unwrap_or(t0 as i32) as i64;
    let v = t0 + round_shift((t1 - t0) * frac, 22);
    if quadrant >= 2 {
        -v
    } else {
        v
    }
}

pub fn cos_q30(a: u32) -> i64 {
    sin_q30(a.wrapping_add(1 << 30))
}

/// Radians in Q16 to a binary angle: `r * 2^32 / (2 pi)`; 683565276 = round(2^32 / (2 pi)).
/// The product wraps: only its bits 16..48 make the angle (a turn is 2^32), so any input gives
/// the right angle modulo a turn, and in-range inputs the same bits as the plain product.
pub fn binary_angle(rad_q16: i64) -> u32 {
    (rad_q16.wrapping_mul(683_565_276).wrapping_add(1 << 15) >> 16) as u32
}

/// `v` shifted right until every component is within `2^bits` (direction kept to about
/// 2^-bits): the 6D inputs' guard against a blob or a stream far outside the data's range.
/// Values already in range are returned as they are.
fn within(v: [i64; 3], bits: u32) -> [i64; 3] {
    let big = v.iter().map(|c| c.unsigned_abs()).max().unwrap_or(0);
    let excess = (64 - big.leading_zeros()).saturating_sub(bits);
    if excess == 0 {
        v
    } else {
        v.map(|c| c >> excess)
    }
}

/// Root displacements per frame beyond 2^31 in Q16 (32,768 m) are clamped there, which keeps
/// the heading rotation's products inside i64.
const MAX_STEP_Q16: i64 = 1 << 31;

/// Unit vector `v / |v|` in Q30 for a Q16 vector, or `None` when |v| is (nearly) zero.
fn normalise(v: [i64; 3]) -> Option<[i64; 3]> {
    let n2 = v.iter().map(|&c| c * c).sum::<i64>().max(0) as u64; // Q32
    let len = isqrt_u64(n2) as i64; // Q16
    if len < 2 {
        return None;
    }
    Some([(v[0] << 30) / len, (v[1] << 30) / len, (v[2] << 30) / len])
}

fn dot_q30(a: &[i64; 3], b: &[i64; 3]) -> i64 {
    round_shift(a[0] * b[0] + a[1] * b[1] + a[2] * b[2], 30)
}

/// 6D (two columns, Q16) to a rotation matrix (row-major, Q30) by Gram-Schmidt, as
/// `Mat3::from_6d`: degenerate columns fall back to the identity's axes.
#[inline(never)]
pub fn rotation_from_6d(six: [i64; 6]) -> [i64; 9] {
    // Guards (no effect within +-2 in Q16, far beyond a rotation's columns): the first column's
    // squares and the second's products with the unit first column stay inside i64.
    let a = within([six[0], six[1], six[2]], 20);
    let b = within([six[3], six[4], six[5]], 17);
    let c0 = normalise(a).unwrap_or([ONE_Q30, 0, 0]);
    let b = [b[0] << 14, b[1] << 14, b[2] << 14]; // Q30
    let orth = |v: &[i64; 3]| {
        let p = dot_q30(&c0, v);
        [v[0] - round_shift(c0[0] * p, 30), v[1] - round_shift(c0[1] * p, 30), v[2] - round_shift(c0[2] * p, 30)]
    };
    let b_orth = orth(&b);
    let to_q16 = |v: [i64; 3]| [round_shift(v[0], 14), round_shift(v[1], 14), round_shift(v[2], 14)];
    let c1 = normalise(to_q16(b_orth)).unwrap_or_else(|| {
        let helper = if c0[0].abs() < ONE_Q30 * 9 / 10 { [ONE_Q30, 0, 0] } else { [0, ONE_Q30, 0] };
        normalise(to_q16(orth(&helper))).unwrap_or([0, 0, ONE_Q30])
    });
    let cross = [
        round_shift(c0[1] * c1[2] - c0[2] * c1[1], 30),
        round_shift(c0[2] * c1[0] - c0[0] * c1[2], 30),
        round_shift(c0[0] * c1[1] - c0[1] * c1[0], 30),
    ];
    // Columns c0, c1, c0 x c1 -> row-major.
    [c0[0], c1[0], cross[0], c0[1], c1[1], cross[1], c0[2], c1[2], cross[2]]
}

fn to_i2f30(v: i64) -> I2F30 {
    I2F30::from_bits(v.clamp(i32::MIN as i64, i32::MAX as i64) as i32)
}

fn to_i16f16(v: i64) -> I16F16 {
    I16F16::from_bits(v.clamp(i32::MIN as i64, i32::MAX as i64) as i32)
}

/// A raw channel value (Q16) back in the buffer format: `round((raw - mean) 2^frac / std)`,
/// saturated to i16 (counted in `sat`); 0 where the channel's deviation is not positive.
#[inline(never)]
pub fn channel_of(raw_q16: i64, mean: i32, std: i32, frac: u32, sat: &mut u32) -> i16 {
    if std <= 0 {
        return 0;
    }
    let x = crate::fixed::div_round((raw_q16 - mean as i64) << frac, std as i64);
    let c = x.clamp(i16::MIN as i64, i16::MAX as i64);
    *sat = sat.saturating_add(u32::from(c != x));
    c as i16
}

/// [`channel_of`] with channel `ch`'s normalisation from the model.
pub fn to_channel(model: &Model, ch: usize, raw_q16: i64, sat: &mut u32) -> i16 {
    channel_of(raw_q16, model.mean.get(ch), model.std.get(ch), model.dims.buffer_frac_bits, sat)
}

impl Decoder {
    /// Starts at the origin, heading 0 (as `RootStart::default()` on the float side).
    pub fn new() -> Decoder {
        Decoder::default()
    }

    /// Raw (denormalised) value of channel `ch` of a buffer-format frame, Q16.
    pub fn raw_q16(model: &Model, frame: &[i16], ch: usize) -> i64 {
        Decoder::raw_q16_of(model, ch, frame.get(ch).copied().unwrap_or(0))
    }

    /// Raw value (Q16) of buffer value `x` of channel `ch`.
    pub fn raw_q16_of(model: &Model, ch: usize, x: i16) -> i64 {
        model.mean.get(ch) as i64 + round_shift(x as i64 * model.std.get(ch) as i64, model.dims.buffer_frac_bits)
    }

    /// Decodes the next frame of the stream.
    pub fn decode(&mut self, model: &Model, frame: &[i16]) -> Pose {
        let raw = |ch: usize| Decoder::raw_q16(model, frame, ch);
        if self.frames > 0 {
            self.heading = self.heading.wrapping_add(binary_angle(raw(0)));
            let (s, c) = (sin_q30(self.heading), cos_q30(self.heading));
            let step = |ch: usize| raw(ch).clamp(-MAX_STEP_Q16, MAX_STEP_Q16);
            let (dx, dz) = (step(1), step(2));
            self.x_q16 = self.x_q16.saturating_add(round_shift(c * dx + s * dz, 30));
            self.z_q16 = self.z_q16.saturating_add(round_shift(-s * dx + c * dz, 30));
        }
        let layout = crate::layout::FeatureLayout::new(model.dims.joints, model.dims.contacts);
        let mut rotations = heapless::Vec::new();
        for j in 0..model.dims.joints {
            let base = layout.rotations() + 6 * j;
            let six = [raw(base), raw(base + 1), raw(base + 2), raw(base + 3), raw(base + 4), raw(base + 5)];
            let mut r = rotation_from_6d(six);
            if j == 0 {
                // Ry(heading) * r; Ry = [[c, 0, s], [0, 1, 0], [-s, 0, c]].
                let (s, c) = (sin_q30(self.heading), cos_q30(self.heading));
                let [r00, r01, r02, r10, r11, r12, r20, r21, r22] = r;
                let mix = |a: i64, b: i64, x: i64, y: i64| round_shift(a * x + b * y, 30);
                r = [
                    mix(c, s, r00, r20),
                    mix(c, s, r01, r21),
                    mix(c, s, r02, r22),
                    r10,
                    r11,
                    r12,
                    mix(-s, c, r00, r20),
                    mix(-s, c, r01, r21),
                    mix(-s, c, r02, r22),
                ];
            }
            let _ = rotations.push(r.map(to_i2f30));
        }
        let mut contacts = heapless::Vec::new();
        for k in 0..model.dims.contacts {
            let _ = contacts.push(raw(layout.contact_labels() + k) > 1 << 15);
        }
        let pose = Pose {
            frame: self.frames,
            root: [to_i16f16(self.x_q16), to_i16f16(raw(3)), to_i16f16(self.z_q16)],
            heading: self.heading,
            rotations,
            contacts,
        };
        self.frames += 1;
        pose
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    #[test]
    fn sine_table_and_binary_angles() {
        let mut worst = 0f64;
        for i in 0..4096u32 {
            let a = i.wrapping_mul(1_048_573); // spread over the circle
            let rad = a as f64 / 4294967296.0 * std::f64::consts::TAU;
            worst = worst.max((sin_q30(a) as f64 / ONE_Q30 as f64 - rad.sin()).abs());
            worst = worst.max((cos_q30(a) as f64 / ONE_Q30 as f64 - rad.cos()).abs());
        }
        // Linear interpolation over 1/256 of a quarter: h^2/8 = 4.7e-6.
        assert!(worst < 5e-6, "worst {worst}");
        // pi/2 rad is a quarter turn.
        let q = binary_angle((std::f64::consts::FRAC_PI_2 * 65536.0).round() as i64);
        assert!((q as i64 - (1i64 << 30)).abs() < 20_000, "{q}");
        assert_eq!(binary_angle(-65536).wrapping_add(binary_angle(65536)), 0);
    }

    #[test]
    fn six_d_gives_orthonormal_matrices_matching_float_gram_schmidt() {
        let cases: [[f64; 6]; 4] = [
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            [0.3, -0.8, 0.5, 0.9, 0.2, -0.1],
            [2.0, 0.1, 0.0, 0.0, 0.0, 3.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ];
        for c in cases {
            let q = c.map(|v| (v * 65536.0).round() as i64);
            let r = rotation_from_6d(q).map(|v| v as f64 / ONE_Q30 as f64);
            // Orthonormal columns.
            for i in 0..3 {
                for j in 0..3 {
                    let d: f64 = (0..3).map(|k| r[3 * k + i] * r[3 * k + j]).sum();
                    let want = if i == j { 1.0 } else { 0.0 };
                    assert!((d - want).abs() < 1e-4, "{c:?}: col {i}.{j} = {d}");
                }
            }
            // First column along a (when a is not degenerate).
            let la = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
            if la > 0.0 {
                for k in 0..3 {
                    assert!((r[3 * k] - c[k] / la).abs() < 1e-4);
                }
            } else {
                assert!((r[0] - 1.0).abs() < 1e-6, "degenerate input falls back to the x axis");
            }
        }
    }
}
