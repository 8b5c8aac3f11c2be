//! The portable layout's sums with AVX2 on x86_64 hosts, chosen at run time (the CPU is asked
//! once; without AVX2 the scalar loops run). `_mm256_madd_epi16` forms `a0 b0 + a1 b1` of
//! sixteen i16 pairs in eight wrapping i32 lanes, the same wrapping sums as [`crate::dot16`]
//! in another order, which changes no bit (addition modulo 2^32 is associative).
//!
//! One step of sixteen inputs loads the two positions' activations and the three channels'
//! weights once each: six `madd` and six adds for 96 multiply-accumulates.

extern crate std;

use core::arch::x86_64::{
    __m256i, _mm256_add_epi32, _mm256_castsi256_si128, _mm256_extracti128_si256, _mm256_loadu_si256, _mm256_madd_epi16,
    _mm256_setzero_si256, _mm_add_epi32, _mm_cvtsi128_si32, _mm_shuffle_epi32,
};

/// Whether this CPU runs the AVX2 path (asked once, then cached by `std`).
#[inline]
pub(crate) fn available() -> bool {
    std::is_x86_feature_detected!("avx2")
}

/// `acc[2 o + p] += w[o] . x_p` over the common length, for three channels and two positions;
/// `None` without AVX2 or with unequal lengths (the caller's scalar loop runs then).
#[inline]
pub(crate) fn mac_3x2(acc: &mut [i32; 6], x0: &[i16], x1: &[i16], w: [&[i16]; 3]) -> Option<()> {
    let n = x0.len();
    if !available() || x1.len() != n || w.iter().any(|w| w.len() != n) {
        return None;
    }
    // SAFETY: AVX2 is present (checked above); every slice holds n values (checked), and the
    // routine reads 16-value chunks below n (unaligned loads) and sums the rest by `dot16`.
    unsafe { mac_3x2_avx2(acc, x0, x1, w) };
    Some(())
}

/// `acc[o] += w[o] . x` for three channels and one position; `None` without AVX2 or with
/// unequal lengths.
#[inline]
pub(crate) fn mac_3x1(acc: &mut [i32; 3], x: &[i16], w: [&[i16]; 3]) -> Option<()> {
    let n = x.len();
    if !available() || w.iter().any(|w| w.len() != n) {
        return None;
    }
    // SAFETY: AVX2 is present (checked above); every slice holds n values (checked), and the
    // routine reads 16-value chunks below n (unaligned loads) and sums the rest by `dot16`.
    unsafe { mac_3x1_avx2(acc, x, w) };
    Some(())
}

#[target_feature(enable = "avx2")]
unsafe fn mac_3x1_avx2(acc: &mut [i32; 3], x: &[i16], w: [&[i16]; 3]) {
    let chunks = x.len() / 16;
    let load = |s: &[i16], c: usize| {
        // SAFETY: c < chunks, so the 16 values from 16 c lie inside every n-value slice.
        unsafe { _mm256_loadu_si256(s.as_ptr().add(16 * c).cast::<__m256i>()) }
    };
    let mut a = [_mm256_setzero_si256(); 3];
    for c in 0..chunks {
        let p = load(x, c);
        for (o, wo) in w.iter().enumerate() {
            a[o] = _mm256_add_epi32(a[o], _mm256_madd_epi16(load(wo, c), p));
        }
    }
    let tail = 16 * chunks;
    let t = x.get(tail..).unwrap_or(&[]);
    for (o, wo) in w.iter().enumerate() {
        acc[o] = acc[o].wrapping_add(hsum(a[o])).wrapping_add(crate::dot16(wo.get(tail..).unwrap_or(&[]), t));
    }
}

/// [`crate::mac_3x2_rows`] in the portable layout (`w` channel by channel, `3 rows.len`
/// values): `acc[6 i + 2 o + p]` = pair `i`'s sums, overwritten. `false` without AVX2 (nothing
/// written then). The caller has checked the shape: `acc` is `6 count`, every read inside `x`.
#[inline]
pub(crate) fn rows_3x2(acc: &mut [i32], x: &[i16], rows: &crate::Rows, w: &[i16]) -> bool {
    if !available() {
        return false;
    }
    // SAFETY: AVX2 is present (checked above); the reads are bounds-checked slices.
    unsafe { rows_3x2_avx2(acc, x, rows, w) };
    true
}

#[target_feature(enable = "avx2")]
unsafe fn rows_3x2_avx2(acc: &mut [i32], x: &[i16], rows: &crate::Rows, w: &[i16]) {
    let n = rows.len;
    let wo = |o: usize| w.get(o * n..(o + 1) * n).unwrap_or(&[]);
    let w = [wo(0), wo(1), wo(2)];
    for (i, a) in acc.chunks_exact_mut(6).enumerate() {
        let start = rows.start + i * rows.step;
        let b = (start as isize + rows.x1) as usize;
        if let (Some(x0), Some(x1), Ok(a)) = (x.get(start..start + n), x.get(b..b + n), <&mut [i32; 6]>::try_from(a)) {
            a.fill(0);
            // SAFETY: AVX2 is present (this function's feature); lengths are equal by construction.
            unsafe { mac_3x2_avx2(a, x0, x1, w) };
        }
    }
}

/// The eight lanes' wrapping sum.
#[target_feature(enable = "avx2")]
fn hsum(v: __m256i) -> i32 {
    let s = _mm_add_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
    let s = _mm_add_epi32(s, _mm_shuffle_epi32::<0b01_00_11_10>(s));
    let s = _mm_add_epi32(s, _mm_shuffle_epi32::<0b10_11_00_01>(s));
    _mm_cvtsi128_si32(s)
}

#[target_feature(enable = "avx2")]
#[inline]
unsafe fn mac_3x2_avx2(acc: &mut [i32; 6], x0: &[i16], x1: &[i16], w: [&[i16]; 3]) {
    let n = x0.len();
    let chunks = n / 16;
    let load = |s: &[i16], c: usize| {
        // SAFETY: c < chunks, so the 16 values from 16 c lie inside every n-value slice.
        unsafe { _mm256_loadu_si256(s.as_ptr().add(16 * c).cast::<__m256i>()) }
    };
    let mut a = [_mm256_setzero_si256(); 6];
    for c in 0..chunks {
        let (p0, p1) = (load(x0, c), load(x1, c));
        for (o, wo) in w.iter().enumerate() {
            let q = load(wo, c);
            a[2 * o] = _mm256_add_epi32(a[2 * o], _mm256_madd_epi16(q, p0));
            a[2 * o + 1] = _mm256_add_epi32(a[2 * o + 1], _mm256_madd_epi16(q, p1));
        }
    }
    let tail = 16 * chunks;
    let (t0, t1) = (x0.get(tail..).unwrap_or(&[]), x1.get(tail..).unwrap_or(&[]));
    for (o, wo) in w.iter().enumerate() {
        let wt = wo.get(tail..).unwrap_or(&[]);
        for (p, t) in [t0, t1].into_iter().enumerate() {
            let k = 2 * o + p;
            acc[k] = acc[k].wrapping_add(hsum(a[k])).wrapping_add(crate::dot16(wt, t));
        }
    }
}

/// [`crate::norm_affine_silu`]'s portable loop for one group, eight values a step: returns the
/// clamps counted, or `None` without AVX2 (nothing written then). The caller has checked the
/// group (`scale` and `shift` two bytes per value, both shifts in 0..=31 by
/// [`crate::NormRow::new`]); the values past the last whole eight go through `tail`, the
/// portable loop.
#[inline]
pub(crate) fn norm_group(
    vals: &mut [i16],
    scale: &[u8],
    shift: &[u8],
    p: &crate::NormParams,
    silu: &crate::Silu,
    tail: impl FnOnce(&mut [i16], &[u8], &[u8]) -> u32,
) -> Option<u32> {
    let n = vals.len();
    let ok =
        scale.len() == 2 * n && shift.len() == 2 * n && (0..32).contains(&p.shift) && (0..32).contains(&p.affine_shift);
    if !available() || !ok {
        return None;
    }
    let whole = n / 8 * 8;
    // SAFETY: AVX2 is present (checked above); the routine reads and writes the first `whole`
    // values of `vals` and 2 `whole` bytes of `scale` and `shift` (unaligned loads and stores
    // of whole eights, all inside the checked lengths), and gathers the table word `u >> 6`
    // for `u` in 0..=65535, one of the 1024.
    let clamps = unsafe { norm_avx2(vals, scale, shift, p, silu, whole) };
    let (v, a, b) = (vals.get_mut(whole..)?, scale.get(2 * whole..)?, shift.get(2 * whole..)?);
    Some(clamps.saturating_add(tail(v, a, b)))
}

/// The high 32 bits of each lane's signed 64-bit product `a x b` (the portable
/// `((a as i64 * b as i64) >> 32) as i32`).
#[target_feature(enable = "avx2")]
fn mulhi_epi32(a: __m256i, b: __m256i) -> __m256i {
    use core::arch::x86_64::{_mm256_blend_epi32, _mm256_mul_epi32, _mm256_srli_epi64};
    let even = _mm256_srli_epi64::<32>(_mm256_mul_epi32(a, b));
    let odd = _mm256_mul_epi32(_mm256_srli_epi64::<32>(a), _mm256_srli_epi64::<32>(b));
    _mm256_blend_epi32::<0b1010_1010>(even, odd)
}

#[target_feature(enable = "avx2")]
unsafe fn norm_avx2(
    vals: &mut [i16],
    scale: &[u8],
    shift: &[u8],
    p: &crate::NormParams,
    silu: &crate::Silu,
    whole: usize,
) -> u32 {
    use core::arch::x86_64::{
        __m128i, _mm256_add_epi32, _mm256_and_si256, _mm256_castsi256_ps, _mm256_cmpeq_epi32, _mm256_cvtepi16_epi32,
        _mm256_extracti128_si256, _mm256_i32gather_epi32, _mm256_max_epi32, _mm256_min_epi32, _mm256_movemask_ps,
        _mm256_mullo_epi32, _mm256_set1_epi32, _mm256_slli_epi32, _mm256_sra_epi32, _mm256_srai_epi32,
        _mm256_sub_epi32, _mm_cvtsi32_si128, _mm_loadu_si128, _mm_packs_epi32, _mm_storeu_si128,
    };
    let (lo, hi) = (_mm256_set1_epi32(i16::MIN as i32), _mm256_set1_epi32(i16::MAX as i32));
    let (count, sum, low) = (_mm256_set1_epi32(p.count), _mm256_set1_epi32(p.sum), _mm256_set1_epi32(p.low));
    let (round, mult, around) =
        (_mm256_set1_epi32(p.round), _mm256_set1_epi32(p.multiplier), _mm256_set1_epi32(p.affine_round));
    let (sh, ash) = (_mm_cvtsi32_si128(p.shift), _mm_cvtsi32_si128(p.affine_shift));
    let (bias, mask63, half) = (_mm256_set1_epi32(32768), _mm256_set1_epi32(63), _mm256_set1_epi32(32));
    let mut clamps = 0u32;
    // Clamps to i16, counting the lanes it changed.
    let mut clamp = |v: __m256i| {
        let c = _mm256_min_epi32(_mm256_max_epi32(v, lo), hi);
        let same = _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(c, v))) as u32;
        clamps += 8 - same.count_ones();
        c
    };
    let mut i = 0;
    while i < whole {
        // SAFETY: i + 8 <= whole <= vals.len(), and scale and shift hold 2 vals.len() bytes:
        // the 16 bytes from byte 2 i lie inside each.
        let load = |s: *const u8| unsafe { _mm256_cvtepi16_epi32(_mm_loadu_si128(s.add(2 * i).cast::<__m128i>())) };
        let v = load(vals.as_ptr().cast::<u8>());
        let (a, b) = (load(scale.as_ptr()), load(shift.as_ptr()));
        let d = _mm256_sub_epi32(_mm256_mullo_epi32(count, v), sum);
        let high = _mm256_add_epi32(mulhi_epi32(d, low), d);
        let z = clamp(_mm256_sra_epi32(_mm256_add_epi32(high, round), sh));
        let za = _mm256_mullo_epi32(z, a);
        let h = _mm256_add_epi32(_mm256_sra_epi32(_mm256_add_epi32(mulhi_epi32(za, mult), around), ash), b);
        let u = _mm256_add_epi32(clamp(h), bias);
        let (idx, frac) = (_mm256_srai_epi32::<6>(u), _mm256_and_si256(u, mask63));
        // Entry idx and its step in one word (the entry in the low half).
        // SAFETY: idx <= 1023, one of the table's 1024 words.
        let pair = unsafe { _mm256_i32gather_epi32::<4>(silu.words().as_ptr().cast::<i32>(), idx) };
        let t0 = _mm256_srai_epi32::<16>(_mm256_slli_epi32::<16>(pair));
        let delta = _mm256_srai_epi32::<16>(pair);
        let step = _mm256_srai_epi32::<6>(_mm256_add_epi32(_mm256_mullo_epi32(delta, frac), half));
        let r = _mm256_add_epi32(t0, step);
        // The portable loop's `as i16` keeps the low half; packs saturates, the same for the
        // table's values (between two i16 entries).
        let packed = _mm_packs_epi32(_mm256_castsi256_si128(r), _mm256_extracti128_si256::<1>(r));
        // SAFETY: the eight values i..i + 8 lie inside vals.
        unsafe { _mm_storeu_si128(vals.as_mut_ptr().add(i).cast::<__m128i>(), packed) };
        i += 8;
    }
    clamps
}
