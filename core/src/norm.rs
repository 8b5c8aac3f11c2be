//! GroupNorm + affine (per channel, or FiLM per position and channel) + SiLU:
//! [`group_norm_silu_reference`], the definition, and [`group_norm_silu`], the fast path the
//! forward pass runs, which gives the same bits (checked by [`crate::net::check_layer`]).
//!
//! The arithmetic is the module doc's of [`crate::net`]: exact i64 sums per group, one integer
//! square root and one division per group, then per value `z = (count x - s) R >> shift`
//! (Q10, clamped), `h = requant(z a) + b` (clamped) and the interpolated SiLU table. The fast
//! path keeps every operation and only changes how it is computed: the centred value fits an
//! i32 (`|count x - s| < 2^30` since `count <= 2^14`), the affine is read row by row instead of value by value,
//! and a row is normalised in a stack copy so `x` and `y` may be the same view.

use crate::blob::{Affine, NormLayer, MAX_CHANNELS};
use crate::fixed::{clamp_i16, isqrt_u64, round_shift};
use crate::net::{silu_q10, View};

/// The definition: GroupNorm of `x` into `y` (may be the same view), then the affine (per
/// channel, or per (position, channel) for FiLM) and SiLU. Output Q10.
pub(crate) fn group_norm_silu_reference(
    arena: &mut [i16],
    x: View,
    y: View,
    n: &NormLayer,
    affine: &Affine,
    film: bool,
    sat: &mut u32,
) {
    let cg = n.channels / n.groups.max(1);
    let count = (cg * x.len) as i64;
    for g in 0..n.groups {
        let (c0, c1) = (g * cg, (g + 1) * cg);
        let (mut s, mut q) = (0i64, 0i64);
        for t in 0..x.len {
            let r = x.row(t);
            for v in arena.get(r + c0..r + c1).unwrap_or(&[]) {
                s += *v as i64;
                q += (*v as i64) * (*v as i64);
            }
        }
        // count^2 * variance, exact; plus count^2 * eps (eps in squared input units, Q8).
        let eps = n.eps_q8.get(g) as u32 as i64;
        let v = (count * q - s * s).saturating_add((count * count).saturating_mul(eps) >> 8).max(1);
        let k = (62 - (64 - v.leading_zeros())) / 2;
        let sq = isqrt_u64((v as u64) << (2 * k)).max(1);
        let recip = ((1u64 << 62) / sq) as i64; // in (2^31, 2^32]
        let shift = 52 - k;
        for t in 0..x.len {
            let (rx, ry) = (x.row(t), y.row(t));
            for c in c0..c1 {
                let xv = arena.get(rx + c).copied().unwrap_or(0) as i64;
                let z = clamp_i16(round_shift((count * xv - s) * recip, shift), sat);
                let i = if film { t * n.channels + c } else { c };
                let a = affine.scale.get(i) as i32;
                let h = affine.scale_requant.apply(z as i32 * a) + affine.shift.get(i) as i64;
                let out = silu_q10(clamp_i16(h, sat));
                if let Some(dst) = arena.get_mut(ry + c) {
                    *dst = out;
                }
            }
        }
    }
}

/// A group's normaliser: `z = round_shift(d * recip, shift)`.
struct Normaliser {
    count: i64,
    sum: i64,
    recip: i64,
    shift: u32,
}

/// The per-group statistics and reciprocal square root, exactly as the reference forms them.
fn normaliser(arena: &[i16], x: &View, c0: usize, c1: usize, eps_q8: i32) -> Normaliser {
    let count = ((c1 - c0) * x.len) as i64;
    let (mut s, mut q) = (0i32, 0i64);
    for t in 0..x.len {
        let r = x.row(t);
        for &v in arena.get(r + c0..r + c1).unwrap_or(&[]) {
            // |s| <= 2^14 x 2^15: no overflow in i32.
            s += v as i32;
            q += v as i64 * v as i64;
        }
    }
    let s = s as i64;
    let eps = eps_q8 as u32 as i64;
    let v = (count * q - s * s).saturating_add((count * count).saturating_mul(eps) >> 8).max(1);
    let k = (62 - (64 - v.leading_zeros())) / 2;
    let sq = isqrt_u64((v as u64) << (2 * k)).max(1);
    Normaliser { count, sum: s, recip: ((1u64 << 62) / sq) as i64, shift: 52 - k }
}

/// The fast path: the same outputs and saturation count as [`group_norm_silu_reference`].
pub(crate) fn group_norm_silu(
    arena: &mut [i16],
    x: View,
    y: View,
    n: &NormLayer,
    affine: &Affine,
    film: bool,
    sat: &mut u32,
) {
    let cg = n.channels / n.groups.max(1);
    if cg == 0 || cg > MAX_CHANNELS {
        return group_norm_silu_reference(arena, x, y, n, affine, film, sat);
    }
    let (scale, shift) = (affine.scale.bytes(), affine.shift.bytes());
    let mut row = [0i16; MAX_CHANNELS];
    for g in 0..n.groups {
        let (c0, c1) = (g * cg, (g + 1) * cg);
        let nz = normaliser(arena, &x, c0, c1, n.eps_q8.get(g));
        let (count, sum) = (nz.count as i32, nz.sum as i32);
        for t in 0..x.len {
            let (rx, ry) = (x.row(t), y.row(t));
            let a0 = if film { t * n.channels + c0 } else { c0 };
            let (Some(buf), Some(src), Some(sc), Some(sh)) = (
                row.get_mut(..cg),
                arena.get(rx + c0..rx + c1),
                scale.get(2 * a0..2 * (a0 + cg)),
                shift.get(2 * a0..2 * (a0 + cg)),
            ) else {
                debug_assert!(false, "group norm: a row outside the arena or the affine (validation bug)");
                continue;
            };
            buf.copy_from_slice(src);
            for (v, (a, b)) in buf.iter_mut().zip(sc.chunks_exact(2).zip(sh.chunks_exact(2))) {
                let (a, b) = match (a, b) {
                    (&[a0, a1], &[b0, b1]) => (i16::from_le_bytes([a0, a1]), i16::from_le_bytes([b0, b1])),
                    _ => (0, 0),
                };
                let d = count * *v as i32 - sum;
                let z = clamp_i16(round_shift(d as i64 * nz.recip, nz.shift), sat);
                let h = affine.scale_requant.apply(z as i32 * a as i32) + b as i64;
                *v = silu_q10(clamp_i16(h, sat));
            }
            if let Some(dst) = arena.get_mut(ry + c0..ry + c1) {
                dst.copy_from_slice(buf);
            }
        }
    }
}
