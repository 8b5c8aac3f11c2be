//! GroupNorm + affine (per channel, or FiLM per position and channel) + SiLU:
//! [`group_norm_silu_reference`], the definition, and [`group_norm_silu`], the fast path the
//! forward pass runs, which gives the same bits (checked by [`crate::check::check_layer`]).
//!
//! The arithmetic is the module doc's of [`crate::net`]: exact i64 sums per group, one integer
//! square root and one division per group, then per value `z = (count x - s) R >> shift`
//! (Q10, clamped), `h = requant(z a) + b` (clamped) and the interpolated SiLU table. The fast
//! path keeps every operation and only changes how it is computed: the centred value fits an
//! i32 (`|count x - s| < 2^30` since `count <= 2^14`), both roundings work on the high word of
//! their products ([`HighWord`]), and the output is written row by row (statistics of all
//! groups first, then each row from `x` to `y`, which may be the same view) by
//! `tedi_kernels::norm_affine_silu` (assembly on Armv7E-M), with the SiLU table as [`SILU`]'s
//! entry-and-step words.

use crate::arena::View;
use crate::blob::{Affine, NormLayer, MAX_CHANNELS};
use crate::fixed::{clamp_i16, isqrt_u64, round_shift, HighWord, Requant};
use crate::style::{FilmOffset, MAX_STYLED_CHANNELS};
use crate::tables::SILU_Q10;

/// [`SILU_Q10`] as the kernels read it (each entry with its step to the next).
pub(crate) static SILU: tedi_kernels::Silu = match tedi_kernels::Silu::new(&SILU_Q10) {
    Some(s) => s,
    None => panic!("SILU_Q10 has a step outside i16"),
};

/// SiLU of a Q10 value, Q10.
#[inline]
pub fn silu_q10(v: i16) -> i16 {
    let u = (v as i32 + 32768) as usize;
    let (i, frac) = (u >> 6, (u & 63) as i64);
    let a = SILU_Q10.get(i).copied().unwrap_or(0) as i64;
    let b = SILU_Q10.get(i + 1).copied().unwrap_or(0) as i64;
    (a + round_shift((b - a) * frac, 6)) as i16
}

/// The definition: GroupNorm of `x` into `y` (may be the same view), then the affine (per
/// channel, or per (position, channel) for FiLM) and SiLU. Output Q10. `style`: per-channel
/// offsets added to a FiLM table's scale and shift (saturated to i16, not counted:
/// [`FilmOffset`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn group_norm_silu_reference(
    arena: &mut [i16],
    x: View,
    y: View,
    n: &NormLayer,
    affine: &Affine,
    film: bool,
    style: Option<&FilmOffset>,
    sat: &mut u32,
) {
    let cg = n.channels / n.groups.max(1);
    for g in 0..n.groups {
        let (c0, c1) = (g * cg, (g + 1) * cg);
        let Normaliser { count, sum: s, recip, shift, .. } = Normaliser::of(arena, &x, c0, c1, n.eps_q8.get(g));
        let (count, s) = (count as i64, s as i64);
        for t in 0..x.len {
            let (rx, ry) = (x.row(t), y.row(t));
            for c in c0..c1 {
                let xv = arena.get(rx + c).copied().unwrap_or(0) as i64;
                let z = clamp_i16(round_shift((count * xv - s) * recip, shift), sat);
                let i = if film { t * n.channels + c } else { c };
                let (mut a, mut b) = (affine.scale.get(i), affine.shift.get(i));
                if let (true, Some(o)) = (film, style) {
                    let (oa, ob) = o.at(c);
                    (a, b) = (a.saturating_add(oa), b.saturating_add(ob));
                }
                let h = affine.scale_requant.apply(z as i32 * a as i32) + b as i64;
                let out = silu_q10(clamp_i16(h, sat));
                if let Some(dst) = arena.get_mut(ry + c) {
                    *dst = out;
                }
            }
        }
    }
}

/// A styled FiLM row's scale or shift bytes, word-aligned for the kernel's `STM`.
#[repr(C, align(4))]
struct StyledRow([u8; 2 * MAX_STYLED_CHANNELS]);

impl StyledRow {
    const fn new() -> StyledRow {
        StyledRow([0; 2 * MAX_STYLED_CHANNELS])
    }
}

/// Groups the fast path handles per layer (more run the reference).
const MAX_GROUPS: usize = 32;

/// A group's normaliser: `z = round_shift((count x - sum) * recip, shift)`.
#[derive(Clone, Copy, Default)]
struct Normaliser {
    count: i32,
    sum: i32,
    recip: i64,
    shift: u32,
    /// `recip - 2^32` (in (-2^31, 0]): the high word of `d * recip` is that of `d * low` plus `d`.
    low: i32,
    /// `2^(shift - 33)`, for shifts of 33 or more (the usual case: a group's standard
    /// deviation above a few LSB).
    round: i32,
}

impl Normaliser {
    /// A group's statistics (exact sums) and reciprocal square root: `count^2` times the
    /// variance plus `count^2` times epsilon (Q8, in squared input units), its integer square
    /// root normalised to 31 bits, and `2^62` divided by it. The reference and the fast path
    /// both start from it.
    fn of(arena: &[i16], x: &View, c0: usize, c1: usize, eps_q8: i32) -> Normaliser {
        let count = ((c1 - c0) * x.len) as i64;
        // |s| <= 2^14 x 2^15 (the parser bounds a group's values): no overflow in i32. An
        // unrotated view's rows are evenly spaced: one kernel call; a rotated one row by row.
        let stats = |start: usize, rows: usize| {
            let g = tedi_kernels::GroupRows { start: start + c0, stride: x.stride, rows, cg: c1 - c0 };
            let sums = tedi_kernels::group_stats(arena, g);
            debug_assert!(sums.is_ok(), "group norm: rows outside the arena (validation bug)");
            sums.unwrap_or((0, 0))
        };
        let (s, q) = if x.rot == 0 {
            stats(x.base, x.len)
        } else {
            (0..x.len).map(|t| stats(x.row(t), 1)).fold((0i32, 0i64), |(s, q), (ds, dq)| (s.wrapping_add(ds), q + dq))
        };
        let s64 = s as i64;
        let eps = eps_q8 as u32 as i64;
        let v = (count * q - s64 * s64).saturating_add((count * count).saturating_mul(eps) >> 8).max(1);
        let k = (62 - (64 - v.leading_zeros())) / 2;
        let sq = isqrt_u64((v as u64) << (2 * k)).max(1);
        let recip = ((1u64 << 62) / sq) as i64; // in (2^31, 2^32]
        let shift = 52 - k;
        let round = if shift >= 33 { 1 << (shift - 33) } else { 0 };
        Normaliser { count: count as i32, sum: s, recip, shift, low: (recip - (1i64 << 32)) as i32, round }
    }

    /// `round_shift((count x - sum) * recip, shift)`; `count x - sum` fits an i32 since
    /// `count <= 2^14` and `|sum| <= count 2^15`.
    #[inline(always)]
    fn apply(&self, x: i16) -> i64 {
        let d = self.count * x as i32 - self.sum;
        if self.shift >= 33 {
            // |high word| < 2^29 + 2^30: the sums stay in i32.
            let high = ((d as i64 * self.low as i64) >> 32) as i32 + d;
            ((high + self.round) >> (self.shift - 32)) as i64
        } else {
            round_shift(d as i64 * self.recip, self.shift)
        }
    }
}

/// The fast path: the same outputs and saturation count as [`group_norm_silu_reference`]. A
/// style's offsets are added to each FiLM row before the kernel reads it.
#[allow(clippy::too_many_arguments)]
pub(crate) fn group_norm_silu(
    arena: &mut [i16],
    x: View,
    y: View,
    n: &NormLayer,
    affine: &Affine,
    film: bool,
    style: Option<&FilmOffset>,
    sat: &mut u32,
) {
    let (groups, ch) = (n.groups, n.channels);
    let cg = ch / groups.max(1);
    let style = style.filter(|_| film);
    let style_fits = style.is_none() || ch <= MAX_STYLED_CHANNELS;
    if groups == 0 || groups > MAX_GROUPS || cg * groups != ch || ch > MAX_CHANNELS || x.len != y.len || !style_fits {
        return group_norm_silu_reference(arena, x, y, n, affine, film, style, sat);
    }
    let mut nz = [Normaliser::default(); MAX_GROUPS];
    for (g, z) in nz.iter_mut().enumerate().take(groups) {
        *z = Normaliser::of(arena, &x, g * cg, (g + 1) * cg, n.eps_q8.get(g));
    }
    let high = HighWord::of(affine.scale_requant);
    let (scale, shift) = (affine.scale.bytes(), affine.shift.bytes());
    // Where every group and the affine take the high-word path, one kernel call per row; per
    // group, the group's kernel row where it has one.
    let mut rows = [tedi_kernels::NormRow::ZERO; MAX_GROUPS];
    let mut has_row = 0u32; // bit g: group g has a kernel row
    for (g, (r, z)) in rows.iter_mut().zip(&nz).take(groups).enumerate() {
        if let Some(k) = high.filter(|_| z.shift >= 33).and_then(|hw| kernel_row(z, hw)) {
            *r = k;
            has_row |= 1 << g;
        }
    }
    let whole_rows = has_row.count_ones() as usize == groups;
    // The kernel's working row, and a styled FiLM row.
    let mut scratch = [0i16; MAX_CHANNELS];
    let (mut styled_sc, mut styled_sh) = (StyledRow::new(), StyledRow::new());
    for t in 0..x.len {
        let (rx, ry) = (x.row(t), y.row(t));
        let a0 = if film { t * ch } else { 0 };
        let (Some(mut sc), Some(mut sh)) = (scale.get(2 * a0..2 * (a0 + ch)), shift.get(2 * a0..2 * (a0 + ch))) else {
            debug_assert!(false, "group norm: a row outside the affine (validation bug)");
            continue;
        };
        if let (Some(o), Some(a), Some(b)) = (style, styled_sc.0.get_mut(..2 * ch), styled_sh.0.get_mut(..2 * ch)) {
            o.styled_row(sc, sh, a, b);
            (sc, sh) = (a, b);
        }
        if whole_rows {
            let groups = rows.get(..groups).unwrap_or(&[]);
            match tedi_kernels::norm_affine_silu(arena, rx, ry, ch, sc, sh, groups, &SILU, &mut scratch) {
                Ok(clamps) => *sat = sat.saturating_add(clamps),
                Err(e) => debug_assert!(false, "group norm: kernel refused {e:?}"),
            }
            continue;
        }
        // Group by group, in place in the output row (x and y may also be one view).
        if rx != ry && rx + ch <= arena.len() && ry + ch <= arena.len() {
            arena.copy_within(rx..rx + ch, ry);
        }
        let Some(row) = arena.get_mut(ry..ry + ch) else {
            debug_assert!(false, "group norm: a row outside the arena (validation bug)");
            continue;
        };
        let parts = row.chunks_exact_mut(cg).zip(sc.chunks_exact(2 * cg).zip(sh.chunks_exact(2 * cg)));
        for (g, (vals, (sc, sh))) in parts.enumerate() {
            let (Some(z), Some(k)) = (nz.get(g), rows.get(g)) else { continue };
            if has_row & (1 << g) == 0 {
                values_general(vals, sc, sh, z, &affine.scale_requant, sat);
                continue;
            }
            match tedi_kernels::norm_affine_silu(vals, 0, 0, cg, sc, sh, &[*k], &SILU, &mut scratch) {
                Ok(clamps) => *sat = sat.saturating_add(clamps),
                Err(e) => debug_assert!(false, "group norm: kernel refused {e:?}"),
            }
        }
    }
}

/// Affine scale and shift of one value from their little-endian bytes.
#[inline(always)]
fn affine_pair(a: &[u8], b: &[u8]) -> (i32, i32) {
    match (a, b) {
        (&[a0, a1], &[b0, b1]) => (i16::from_le_bytes([a0, a1]) as i32, i16::from_le_bytes([b0, b1]) as i32),
        _ => (0, 0),
    }
}

/// A group's constants for the kernel (`tedi_kernels::norm`), both roundings on the high
/// word: every intermediate fits an i32 (`|z a| < 2^30`, the requantised value below 2^30, the
/// shift below 2^15). `None` where the kernel cannot take them (shifts outside 0..=31, a count
/// above 2^15 - 1: the layer's validation bounds rule both out).
fn kernel_row(z: &Normaliser, hw: HighWord) -> Option<tedi_kernels::NormRow> {
    let [multiplier, affine_round, affine_shift] = hw.parts();
    tedi_kernels::NormRow::new(&tedi_kernels::NormParams {
        count: z.count,
        sum: z.sum,
        low: z.low,
        round: z.round,
        shift: z.shift as i32 - 32,
        multiplier,
        affine_round,
        affine_shift,
    })
}

/// The same for the rare groups (standard deviation of a few LSB) or affine scales outside
/// [`HighWord`]'s range, in i64.
fn values_general(vals: &mut [i16], sc: &[u8], sh: &[u8], z: &Normaliser, r: &Requant, sat: &mut u32) {
    for (v, (a, b)) in vals.iter_mut().zip(sc.chunks_exact(2).zip(sh.chunks_exact(2))) {
        let (a, b) = affine_pair(a, b);
        let za = clamp_i16(z.apply(*v), sat) as i32 * a;
        *v = silu_q10(clamp_i16(r.apply(za) + b as i64, sat));
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    #[test]
    fn silu_table_is_silu() {
        let mut worst = 0f64;
        for v in i16::MIN..=i16::MAX {
            let x = v as f64 / 1024.0;
            let exact = x / (1.0 + (-x).exp());
            let got = silu_q10(v) as f64 / 1024.0;
            // Clamped at the top: silu(32) = 32 does not fit Q10.
            if exact < 31.99 {
                worst = worst.max((got - exact).abs());
            }
        }
        // Table rounding (half an LSB) plus linear interpolation (h^2/8 max|f''| = 2.4e-4)
        // plus the interpolation rounding (half an LSB).
        assert!(worst < 1.0 / 1024.0 + 2.5e-4, "worst {worst}");
    }
}
