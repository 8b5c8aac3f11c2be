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
