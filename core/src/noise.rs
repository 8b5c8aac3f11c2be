//! Standard normal noise in Q12 from `rand_xoshiro`'s Xoshiro128++ (32-bit, fast on Cortex-M),
//! integer-only: inverse-CDF sampling through a table of the half-normal quantile.
//!
//! One draw takes one `u32`: bit 0 is the sign, the other 31 bits give `w` in `1..=2^31` and
//! the magnitude is the quantile at two-sided tail probability `w / 2^31`, read from
//! [`GAUSS_TAIL_Q16`] (32 segments per octave of `w`, interpolated linearly). The smallest tail
//! probability is 2^-31, so `|z| <= 6.23`; a Gaussian exceeds that once in ~2 billion draws.
//! No `ln`/`sqrt` is needed (micromath's `ln` would be off by up to 0.12).

use crate::tables::GAUSS_TAIL_Q16;
use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro128PlusPlus;

/// Fraction bits of the noise values.
pub const NOISE_FRAC_BITS: u32 = 12;

#[derive(Clone, Debug)]
pub struct Gaussian {
    rng: Xoshiro128PlusPlus,
}

impl Gaussian {
    pub fn new(seed: u64) -> Gaussian {
        Gaussian { rng: Xoshiro128PlusPlus::seed_from_u64(seed) }
    }

    /// One N(0, 1) sample in Q12.
    pub fn next_q12(&mut self) -> i16 {
        from_u32(self.rng.next_u32())
    }

    /// The uniform words of the next `out.len()` draws, in order ([`from_u32`] of each is the
    /// same value as that many [`Gaussian::next_q12`] calls give). A loop of the generator alone
    /// keeps its state in registers on a 32-bit core.
    pub fn fill_words(&mut self, out: &mut [u32]) {
        let mut rng = self.rng.clone();
        for w in out {
            *w = rng.next_u32();
        }
        self.rng = rng;
    }
}

/// [`GAUSS_TAIL_Q16`] as the kernels read it (padded by one entry).
pub(crate) static TAIL: tedi_kernels::GaussTail = tedi_kernels::GaussTail::new(&GAUSS_TAIL_Q16);

/// The sample a given 32-bit uniform word maps to (Q12): `tedi_kernels::gauss_q12` over
/// [`GAUSS_TAIL_Q16`], where its steps are written out. Word arithmetic throughout (every
/// intermediate fits 32 bits), so a draw costs a few dozen instructions on a 32-bit core.
pub fn from_u32(r: u32) -> i16 {
    tedi_kernels::gauss_q12(r, &TAIL)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    /// Standard normal CDF via erfc (W. J. Cody's rational approximations are overkill: this
    /// Numerical Recipes erfc has relative error < 1.2e-7 everywhere).
    fn phi(z: f64) -> f64 {
        let x = z.abs() / std::f64::consts::SQRT_2;
        let t = 1.0 / (1.0 + 0.5 * x);
        let y = t
            * (-x * x - 1.26551223
                + t * (1.00002368
                    + t * (0.37409196
                        + t * (0.09678418
                            + t * (-0.18628806
                                + t * (0.27886807
                                    + t * (-1.13520398 + t * (1.48851587 + t * (-0.82215223 + t * 0.17087277)))))))))
                .exp();
        if z >= 0.0 {
            1.0 - 0.5 * y
        } else {
            0.5 * y
        }
    }

    /// The draw in 64-bit arithmetic, as first defined: the word version must equal it.
    fn from_u32_wide(r: u32) -> i16 {
        let w = (1u64 << 31) - (r >> 1) as u64;
        let e = 63 - w.leading_zeros();
        let f = ((w - (1u64 << e)) << 16) >> e;
        let idx = (e as usize) * 32 + (f >> 11) as usize;
        let frac = (f & 2047) as i64;
        let at = |i: usize| GAUSS_TAIL_Q16.get(i).copied().unwrap_or(0) as i64;
        let (a, b) = (at(idx), at(idx + 1));
        let z16 = a + crate::fixed::round_shift((b - a) * frac, 11);
        let z12 = crate::fixed::round_shift(z16, 4) as i16;
        if r & 1 == 1 {
            -z12
        } else {
            z12
        }
    }

    /// The octave position as defined (a shift by the octave), against the normalised word.
    #[test]
    fn the_octave_position_is_the_defined_shift() {
        let defined = |r: u32| {
            let w = (1u32 << 31) - (r >> 1);
            let e = 31 - w.leading_zeros();
            let v = w - (1u32 << e);
            let f = if e >= 16 { v >> (e - 16) } else { v << (16 - e) };
            let idx = (e as usize) * 32 + (f >> 11) as usize;
            let frac = (f & 2047) as i32;
            let a = GAUSS_TAIL_Q16.get(idx).copied().unwrap_or(0);
            let b = GAUSS_TAIL_Q16.get(idx + 1).copied().unwrap_or(0);
            let z12 = ((a + (((b - a) * frac + (1 << 10)) >> 11) + 8) >> 4) as i16;
            if r & 1 == 1 {
                -z12
            } else {
                z12
            }
        };
        let mut s = 0x9E37_79B9u32;
        let edges = (0..32).flat_map(|k| [1u32 << k, (1u32 << k).wrapping_sub(1), (1u32 << k) + 1]);
        for r in edges.chain([0, 1, 2, 3, u32::MAX, u32::MAX - 1]).chain((0..200_000).map(|_| {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            s
        })) {
            assert_eq!(from_u32(r), defined(r), "r = {r:#x}");
        }
    }

    #[test]
    fn word_arithmetic_equals_the_wide_formula() {
        assert!(GAUSS_TAIL_Q16.windows(2).all(|p| (p[1] - p[0]).abs() < 1 << 17), "table steps fit the i32 product");
        // Every octave's edges and a dense sweep: 2^24 words spread over the whole range.
        for k in 0..(1u32 << 24) {
            let r = k.wrapping_mul(0x9E37_79B9).rotate_left(k % 32) ^ k;
            assert_eq!(from_u32(r), from_u32_wide(r), "r {r:#x}");
        }
        for e in 0..32 {
            for d in [0u32, 1, 2, 3] {
                let w = (1u64 << e) as u32;
                for r in [((1u32 << 31).wrapping_sub(w)).wrapping_shl(1) | d, u32::MAX - d, d] {
                    assert_eq!(from_u32(r), from_u32_wide(r), "r {r:#x}");
                }
            }
        }
    }

    #[test]
    fn table_entries_are_the_half_normal_quantile() {
        for e in 0..31 {
            for m in 0..32 {
                let w = 2f64.powi(e) * (1.0 + m as f64 / 32.0);
                let p = w / 2f64.powi(31);
                let z = GAUSS_TAIL_Q16[(e * 32 + m) as usize] as f64 / 65536.0;
                let tail = 2.0 * (1.0 - phi(z));
                assert!(((tail - p) / p).abs() < 2e-4, "e {e} m {m}: tail {tail} want {p}");
            }
        }
        assert_eq!(GAUSS_TAIL_Q16[992], 0);
    }

    #[test]
    fn moments_and_kolmogorov_smirnov() {
        let mut g = Gaussian::new(7);
        let n = 400_000usize;
        let mut xs: Vec<f64> = (0..n).map(|_| g.next_q12() as f64 / 4096.0).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        let m3 = xs.iter().map(|x| (x - mean).powi(3)).sum::<f64>() / n as f64;
        let m4 = xs.iter().map(|x| (x - mean).powi(4)).sum::<f64>() / n as f64;
        // Standard errors at n = 4e5: mean 0.0016, var 0.0022, skew 0.0039, kurtosis 0.0077.
        assert!(mean.abs() < 0.006, "mean {mean}");
        assert!((var - 1.0).abs() < 0.009, "variance {var}");
        assert!(m3.abs() < 0.016, "third moment {m3}");
        assert!((m4 / (var * var) - 3.0).abs() < 0.04, "kurtosis {}", m4 / (var * var));
        xs.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let mut d = 0f64;
        for (i, &x) in xs.iter().enumerate() {
            let f = phi(x);
            d = d.max((f - i as f64 / n as f64).abs()).max(((i + 1) as f64 / n as f64 - f).abs());
        }
        // Critical value at the 1% level is 1.63 / sqrt(n) = 0.00258; Q12 rounding adds at most
        // the density times half an LSB (5e-5).
        assert!(d < 1.63 / (n as f64).sqrt() + 5e-5, "KS distance {d}");
    }

    #[test]
    fn extremes_of_the_uniform_word_stay_finite_and_symmetric() {
        for r in [0u32, 1, 2, 3, u32::MAX, u32::MAX - 1, 1 << 31, (1 << 31) + 1] {
            let z = from_u32(r) as f64 / 4096.0;
            assert!(z.abs() <= 6.25, "{r}: {z}");
        }
        assert_eq!(from_u32(0), -from_u32(1));
        // w = 2^31 (r >> 1 == 0) is the median: zero.
        assert_eq!(from_u32(0), 0);
        // The extreme tail: w = 1.
        assert!((from_u32(u32::MAX - 1) as f64 / 4096.0 - 6.23).abs() < 0.01);
    }

    #[test]
    fn same_seed_same_stream() {
        let (mut a, mut b) = (Gaussian::new(42), Gaussian::new(42));
        assert!((0..1000).all(|_| a.next_q12() == b.next_q12()));
        let mut c = Gaussian::new(43);
        assert!((0..1000).any(|_| a.next_q12() != c.next_q12()));
    }
}
