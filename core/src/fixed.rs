//! Integer arithmetic primitives of the quantised network, with the one rounding rule used
//! everywhere:
//!
//! **Rounding**: a value `v / 2^s` is rounded to the nearest integer, halves toward +infinity,
//! i.e. `floor(v / 2^s + 1/2)`, computed as `(v + 2^(s-1)) >> s` with an arithmetic shift.
//! **Saturation**: results outside the target type clamp to its range, and the clamp is
//! reported so callers can count it.
//!
//! Both are plain integer operations, so every target (Cortex-M, x86, ...) produces the same
//! bits.

/// A real scale factor `r` as `multiplier * 2^(shift - 31)`, `multiplier` in `[2^30, 2^31)`
/// (or 0 for r = 0). Covers `r` from about 2^-32 to 2^31.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Requant {
    pub multiplier: i32,
    pub shift: i32,
}

/// A requantised value and whether it was clamped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Saturating<T> {
    pub value: T,
    pub saturated: bool,
}

/// `n / d` rounded to nearest, halves away from zero; 0 where `d <= 0` (a real division, for
/// the few conversions with a divisor that is not a power of two: angles, normalisation).
pub const fn div_round(n: i64, d: i64) -> i64 {
    if d <= 0 {
        0
    } else if n >= 0 {
        (n + d / 2) / d
    } else {
        -((-n + d / 2) / d)
    }
}

/// `floor(v / 2^s + 1/2)` for `s` in 0..=62.
pub const fn round_shift(v: i64, s: u32) -> i64 {
    if s == 0 {
        v
    } else if s >= 32 {
        // The same value from the high word: floor(floor(a / 2^32) / 2^(s-32)) = floor(a / 2^s),
        // and a 32-bit shift is one instruction on a 32-bit core where a variable 64-bit shift
        // is about twenty (the requantisation of every conv output takes this path).
        (((v + (1i64 << (s - 1))) >> 32) as i32 >> (s - 32)) as i64
    } else {
        // v + 2^(s-1) cannot overflow for the |v| < 2^62 products formed here.
        (v + (1i64 << (s - 1))) >> s
    }
}

impl Requant {
    pub const ZERO: Requant = Requant { multiplier: 0, shift: 0 };

    /// The nearest representation of a non-negative finite `r` (tool side; uses no libm).
    /// Returns `None` for negative, non-finite or out-of-range values.
    pub fn from_real(r: f64) -> Option<Requant> {
        if !r.is_finite() || r < 0.0 {
            return None;
        }
        if r == 0.0 {
            return Some(Requant::ZERO);
        }
        // Normalise r = m * 2^e with m in [0.5, 1).
        let mut m = r;
        let mut e = 0i32;
        while m >= 1.0 {
            m *= 0.5;
            e += 1;
        }
        while m < 0.5 {
            m *= 2.0;
            e -= 1;
        }
        let mut q = (m * (1u64 << 31) as f64 + 0.5) as i64;
        if q == 1i64 << 31 {
            q /= 2;
            e += 1;
        }
        if !(-31..=31).contains(&e) {
            return None;
        }
        Some(Requant { multiplier: q as i32, shift: e })
    }

    /// `round(acc * r)` as an i64 (no saturation), with the module's rounding rule. Total for
    /// any field values: shifts beyond the representable range give 0 (tiny scales) or a
    /// saturated product (huge ones).
    pub const fn apply(&self, acc: i32) -> i64 {
        let p = acc as i64 * self.multiplier as i64;
        let s = 31 - self.shift as i64;
        if s > 62 {
            0
        } else if s >= 0 {
            round_shift(p, s as u32)
        } else if s >= -31 {
            p.saturating_mul(1i64 << (-s) as u32)
        } else if p > 0 {
            i64::MAX
        } else if p < 0 {
            i64::MIN
        } else {
            0
        }
    }

    /// `round(acc * r)` clamped to i16.
    pub const fn to_i16(&self, acc: i32) -> Saturating<i16> {
        let v = self.apply(acc);
        if v > i16::MAX as i64 {
            Saturating { value: i16::MAX, saturated: true }
        } else if v < i16::MIN as i64 {
            Saturating { value: i16::MIN, saturated: true }
        } else {
            Saturating { value: v as i16, saturated: false }
        }
    }
}

/// [`Requant::apply`] on the high word of the product, for `s = 31 - shift` in 33..=62
/// (scales from 2^-31 to 2^-2, where the convs and norms of a calibrated blob lie):
/// `floor((p + 2^(s-1)) / 2^s) = (floor(p / 2^32) + 2^(s-33)) >> (s - 32)`, since the low word
/// only adds a fraction below one to the numerator. A multiply-high, an add and a shift.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HighWord {
    multiplier: i32,
    round: i32,
    shift: u32,
}

impl HighWord {
    pub const NONE: HighWord = HighWord { multiplier: 0, round: 0, shift: 0 };

    pub fn of(r: Requant) -> Option<HighWord> {
        let s = 31 - r.shift as i64;
        (33..=62).contains(&s).then(|| HighWord {
            multiplier: r.multiplier,
            round: 1 << (s - 33),
            shift: (s - 32) as u32,
        })
    }

    /// `[multiplier, round, shift]`, for kernels that apply it themselves
    /// (`tedi_kernels::Requant3`).
    pub fn parts(&self) -> [i32; 3] {
        [self.multiplier, self.round, self.shift as i32]
    }

    /// `|result| < 2^30`: the high word is below 2^30 in magnitude and the shift at least 1.
    #[inline(always)]
    pub fn apply(self, acc: i32) -> i32 {
        ((((acc as i64 * self.multiplier as i64) >> 32) as i32) + self.round) >> self.shift
    }
}

/// `v` clamped to i16; a clamp adds one to `count` (saturating), so callers can report
/// saturation per layer.
#[inline]
pub fn clamp_i16(v: i64, count: &mut u32) -> i16 {
    if v > i16::MAX as i64 {
        *count = count.saturating_add(1);
        i16::MAX
    } else if v < i16::MIN as i64 {
        *count = count.saturating_add(1);
        i16::MIN
    } else {
        v as i16
    }
}

/// [`clamp_i16`] for a value already in i32 (compares on one word instead of two).
#[inline(always)]
pub fn clamp_i16_word(v: i32, count: &mut u32) -> i16 {
    if v > i16::MAX as i32 {
        *count = count.saturating_add(1);
        i16::MAX
    } else if v < i16::MIN as i32 {
        *count = count.saturating_add(1);
        i16::MIN
    } else {
        v as i16
    }
}

/// A real value in a format with `frac_bits` fraction bits: `x 2^frac_bits` rounded to the
/// nearest integer (halves away from zero, as `f64::round`) and saturated to i16, NaN as 0.
/// How the tools and the host put normalised frames (primers, guides, clips) into the motion
/// buffer's format; the device itself never converts from a real.
pub fn real_to_i16(x: f64, frac_bits: u32) -> i16 {
    let v = x * (1u64 << frac_bits.min(62)) as f64;
    if v.is_nan() {
        return 0;
    }
    if v.abs() >= 65536.0 {
        // Far outside i16: saturate without converting a huge value.
        return if v > 0.0 { i16::MAX } else { i16::MIN };
    }
    let t = v as i64;
    // Exact: |v| < 2^16, so the fraction is representable.
    let frac = v - t as f64;
    let r = if frac >= 0.5 {
        t + 1
    } else if frac <= -0.5 {
        t - 1
    } else {
        t
    };
    r.clamp(i16::MIN as i64, i16::MAX as i64) as i16
}

/// Integer square root: the largest `r` with `r * r <= n`.
pub const fn isqrt_u64(n: u64) -> u64 {
    if n < 2 {
        return n;
    }
    // Bit-by-bit method: exact, no division, 32 iterations at most.
    let mut rem = n;
    let mut root = 0u64;
    let mut bit = 1u64 << 62;
    while bit > n {
        bit >>= 2;
    }
    while bit != 0 {
        if rem >= root + bit {
            rem -= root + bit;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
        bit >>= 2;
    }
    root
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    #[test]
    fn rounding_rule_is_half_toward_plus_infinity() {
        assert_eq!(round_shift(5, 1), 3); // 2.5 -> 3
        assert_eq!(round_shift(-5, 1), -2); // -2.5 -> -2
        assert_eq!(round_shift(7, 2), 2); // 1.75 -> 2
        assert_eq!(round_shift(-7, 2), -2); // -1.75 -> -2
        assert_eq!(round_shift(6, 2), 2); // 1.5 -> 2
        assert_eq!(round_shift(-6, 2), -1); // -1.5 -> -1
        assert_eq!(round_shift(-1, 0), -1);
    }

    #[test]
    fn the_high_word_shift_is_the_64_bit_shift() {
        let mut state = 0x0123_4567_89ab_cdefu64;
        for s in 0..=62u32 {
            for _ in 0..2000 {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                // Values up to 2^62 in magnitude, and the edges of each shift's rounding.
                let v = (state as i64) >> (state % 64).max(1);
                for v in [v, v & !((1i64 << s) - 1), (v | ((1i64 << s) - 1)) >> 1] {
                    let exact = if s == 0 { v } else { (v + (1i64 << (s - 1))) >> s };
                    assert_eq!(round_shift(v, s), exact, "v {v} s {s}");
                }
            }
        }
    }

    #[test]
    fn the_high_word_requantiser_is_apply() {
        let mut state = 0x5DEE_CE66_D1CE_4E5Bu64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for shift in -40..=10 {
            let multiplier = (1 << 30) + (next() % (1 << 30)) as i32;
            let r = Requant { multiplier, shift };
            let s = 31 - shift;
            match HighWord::of(r) {
                None => assert!(!(33..=62).contains(&s), "shift {shift}"),
                Some(h) => {
                    for acc in
                        [0, 1, -1, i32::MAX, i32::MIN, i32::MIN + 1].into_iter().chain((0..3000).map(|_| next() as i32))
                    {
                        assert_eq!(h.apply(acc) as i64, r.apply(acc), "acc {acc} shift {shift}");
                    }
                }
            }
        }
    }

    #[test]
    fn requantisation_matches_the_real_product() {
        let mut state = 0x1234_5678_9abc_def0u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for _ in 0..20000 {
            // Scales from 2^-20 to 2^4, accumulators over the whole i32 range.
            let exp = (next() % 25) as i32 - 20;
            let r = (1.0 + (next() % 1000) as f64 / 1000.0) * std::primitive::f64::powi(2.0, exp);
            let q = Requant::from_real(r).unwrap();
            let acc = next() as i32;
            let exact = acc as f64 * q.multiplier as f64 * std::primitive::f64::powi(2.0, q.shift - 31);
            let got = q.apply(acc);
            // The rule, applied to the exactly representable scale: floor(x + 1/2).
            assert_eq!(got, (exact + 0.5).floor() as i64, "acc {acc} scale {r}");
            // And the representation is within 2^-31 relative of r.
            let real = q.multiplier as f64 * std::primitive::f64::powi(2.0, q.shift - 31);
            assert!(((real - r) / r).abs() < 1e-9);
        }
    }

    #[test]
    fn saturation_is_reported() {
        let q = Requant::from_real(1.0).unwrap();
        assert_eq!(q.to_i16(40000), Saturating { value: i16::MAX, saturated: true });
        assert_eq!(q.to_i16(-40000), Saturating { value: i16::MIN, saturated: true });
        assert_eq!(q.to_i16(-123), Saturating { value: -123, saturated: false });
        assert_eq!(Requant::from_real(-1.0), None);
        assert_eq!(Requant::from_real(f64::NAN), None);
        assert_eq!(Requant::from_real(0.0), Some(Requant::ZERO));
        assert_eq!(Requant::ZERO.apply(i32::MAX), 0);
        // Out-of-range fields stay total.
        assert_eq!(Requant { multiplier: i32::MAX, shift: -100 }.apply(i32::MAX), 0);
        assert_eq!(Requant { multiplier: i32::MAX, shift: 100 }.apply(-1), i64::MIN);
        assert_eq!(Requant { multiplier: i32::MAX, shift: i32::MIN }.apply(5), 0);
        let mut n = u32::MAX - 1;
        assert_eq!(clamp_i16(1 << 40, &mut n), i16::MAX);
        assert_eq!(clamp_i16(-(1 << 40), &mut n), i16::MIN);
        assert_eq!(n, u32::MAX, "the count saturates instead of wrapping");
        assert_eq!(clamp_i16(-32768, &mut n), -32768);
    }

    #[test]
    fn integer_square_root_is_exact() {
        for n in 0..10000u64 {
            let r = isqrt_u64(n);
            assert!(r * r <= n && (r + 1) * (r + 1) > n, "{n}");
        }
        for n in [u64::MAX, u64::MAX - 1, 1 << 62, (1 << 62) - 1, 4_294_967_295 * 4_294_967_295] {
            let r = isqrt_u64(n) as u128;
            assert!(r * r <= n as u128 && (r + 1) * (r + 1) > n as u128, "{n}");
        }
    }

    #[test]
    fn real_to_i16_rounds_like_f64_round_and_saturates() {
        for frac in [0, 6, 10, 14] {
            for k in -300_000i64..300_000 {
                let x = k as f64 / 4096.0 + 1e-13 * (k % 7) as f64;
                let expect = (x * (1u64 << frac) as f64).round().clamp(-32768.0, 32767.0) as i16;
                assert_eq!(real_to_i16(x, frac), expect, "x {x} frac {frac}");
            }
        }
        assert_eq!(real_to_i16(0.5, 0), 1);
        assert_eq!(real_to_i16(-0.5, 0), -1);
        assert_eq!(real_to_i16(0.49999999999999994, 0), 0);
        assert_eq!(real_to_i16(1e300, 10), i16::MAX);
        assert_eq!(real_to_i16(-1e300, 10), i16::MIN);
        assert_eq!(real_to_i16(f64::NAN, 10), 0);
        assert_eq!(real_to_i16(f64::INFINITY, 10), i16::MAX);
    }
}
