//! One row of the sampler's DDPM posterior step with fresh noise:
//! `x_t <- clamp_i16((c0 x0 + ct x_t + sigma e + 2^29) >> 30)`, the coefficients Q30 with
//! `|c| <= 2^30` (so the sum stays below 2^47 and the shifted value below 2^17), `e` the Q12
//! Gaussian draw of one uniform word ([`gauss_q12`]: the inverse-CDF table of
//! `tedi_core::noise`, whose module doc defines it).
//!
//! On Armv7E-M one loop does the draw and the step with every pointer and coefficient in a
//! register (SMULL and two SMLAL for the 64-bit sum); a clamp branches out of line to be
//! counted, since it is rare.

use crate::LengthMismatch;

/// Entries of the half-normal tail quantile table (31 octaves of 32 segments, and the last
/// point).
pub const GAUSS_ENTRIES: usize = 993;

/// The tail quantile table padded with one entry, so that entry `idx + 1` can always be read
/// (the largest `idx`, 992, has a zero interpolation weight).
pub struct GaussTail([i32; GAUSS_ENTRIES + 1]);

impl GaussTail {
    pub const fn new(table: &[i32; GAUSS_ENTRIES]) -> GaussTail {
        let mut t = [0i32; GAUSS_ENTRIES + 1];
        let mut i = 0;
        while i < GAUSS_ENTRIES {
            t[i] = table[i];
            i += 1;
        }
        GaussTail(t)
    }
}

/// The Q12 sample of one uniform word: bit 0 the sign; `w = 2^31 - (r >> 1)` in `1..=2^31`,
/// its octave `e` and the 16 bits below its top bit `f` index the table (`32 e + (f >> 11)`)
/// and interpolate it (`f & 2047`, Q11) in Q16; then rounded to Q12. Word arithmetic
/// throughout: `|T[i + 1] - T[i]| < 2^17` and the weight below 2^11.
#[inline(always)]
pub fn gauss_q12(r: u32, tail: &GaussTail) -> i16 {
    let w = (1u32 << 31) - (r >> 1);
    let lz = w.leading_zeros();
    let f = ((w << lz) & 0x7FFF_FFFF) >> 15;
    let idx = ((31 - lz) * 32 + (f >> 11)) as usize;
    let frac = (f & 2047) as i32;
    let (a, b) = (tail.0.get(idx).copied().unwrap_or(0), tail.0.get(idx + 1).copied().unwrap_or(0));
    let z12 = ((a + (((b - a) * frac + (1 << 10)) >> 11) + 8) >> 4) as i16;
    if r & 1 == 1 {
        -z12
    } else {
        z12
    }
}

/// The posterior step of one row, the noise drawn from `words` (one per value, in order):
/// `xs[i] <- clamp_i16((c0 x0[i] + ct xs[i] + sigma gauss_q12(words[i]) + 2^29) >> 30)` with
/// `[c0, ct, sigma] = c`. Returns the clamps counted.
///
/// # Errors
/// [`LengthMismatch`] when the three slices differ in length or a coefficient is outside
/// `-2^30..=2^30`; nothing is written then.
pub fn posterior_noise(
    xs: &mut [i16],
    x0: &[i16],
    words: &[u32],
    c: [i32; 3],
    tail: &GaussTail,
) -> Result<u32, LengthMismatch> {
    let n = xs.len();
    if x0.len() != n || words.len() != n || c.iter().any(|v| v.unsigned_abs() > 1 << 30) {
        return Err(LengthMismatch { x0: x0.len(), x1: words.len(), w: n });
    }
    #[cfg(tedi_dsp)]
    if n > 0 {
        let args = dsp::Args { x0: x0.as_ptr(), words: words.as_ptr(), c, tail: tail.0.as_ptr() };
        // SAFETY: `xs`, `x0` and `words` hold `n` > 0 values each (checked); the routine reads
        // `n` halfwords of `x0`, `n` words of `words` (an u32 slice is 4-byte aligned), table
        // entries `idx` and `idx + 1` for `idx <= 992` through LDRD (4-byte aligned, inside
        // the 994), and reads and writes `n` halfwords of `xs`, which no other reference
        // covers. It follows the AAPCS and touches no other memory.
        return Ok(unsafe { dsp::tedi_posterior_noise(xs.as_mut_ptr(), n, &args) });
    }
    let [c0, ct, sg] = c;
    let mut clamps = 0u32;
    for ((xt, &x0v), &w) in xs.iter_mut().zip(x0).zip(words) {
        let e = gauss_q12(w, tail);
        let v = c0 as i64 * x0v as i64 + ct as i64 * *xt as i64 + sg as i64 * e as i64 + (1 << 29);
        let v = (v >> 30) as i32;
        let s = v.clamp(i16::MIN as i32, i16::MAX as i32);
        clamps += u32::from(s != v);
        *xt = s as i16;
    }
    Ok(clamps)
}

#[cfg(tedi_dsp)]
mod dsp {
    /// Read by `tedi_posterior_noise` (offsets 0-20).
    #[repr(C)]
    pub struct Args {
        pub x0: *const i16,
        pub words: *const u32,
        pub c: [i32; 3],
        pub tail: *const i32,
    }

    extern "C" {
        /// r0 = the row (updated in place), r1 = its length (> 0), r2 = the arguments; returns
        /// the clamps.
        pub fn tedi_posterior_noise(xs: *mut i16, n: usize, args: *const Args) -> u32;
    }

    // r0 row pointer, r1 x0 pointer, r2 word pointer, r3 the words' end, r4-r6 c0, ct,
    // sigma, r7 the table, lr the clamp count, r8-r12 temps.
    core::arch::global_asm!(
        ".section .text.tedi_posterior_noise,\"ax\",%progbits",
        ".syntax unified",
        ".thumb",
        ".global tedi_posterior_noise",
        ".type tedi_posterior_noise,%function",
        ".p2align 2",
        ".thumb_func",
        "tedi_posterior_noise:",
        "push {{r4-r11, lr}}",
        "ldr r3, [r2, #4]",
        "add r3, r3, r1, lsl #2",
        "ldr r4, [r2, #8]",
        "ldr r5, [r2, #12]",
        "ldr r6, [r2, #16]",
        "ldr r7, [r2, #20]",
        "ldr r1, [r2, #0]",
        "ldr r2, [r2, #4]",
        "movs r12, #0",
        "mov lr, r12",
        "1:",
        // The draw: w = 2^31 - (r >> 1), lz, w << lz, its index and weight, the table pair.
        "ldr r8, [r2], #4",
        "lsr r9, r8, #1",
        "rsb r9, r9, #0x80000000",
        "clz r10, r9",
        "lsl r9, r9, r10",
        "ubfx r11, r9, #26, #5",
        "ubfx r9, r9, #15, #11",
        "rsb r10, r10, #31",
        "add r11, r11, r10, lsl #5",
        "add r11, r7, r11, lsl #2",
        "ldrd r10, r12, [r11]",
        "sub r12, r12, r10",
        "mul r12, r12, r9",
        "add r12, r12, #1024",
        "add r10, r10, r12, asr #11",
        "add r10, r10, #8",
        "asr r10, r10, #4",
        "tst r8, #1",
        "it ne",
        "rsbne r10, r10, #0",
        // The step: c0 x0 + ct xt + sigma e + 2^29, >> 30, saturated.
        "ldrsh r8, [r1], #2",
        "ldrsh r9, [r0]",
        "smull r11, r12, r8, r4",
        "smlal r11, r12, r9, r5",
        "smlal r11, r12, r10, r6",
        "adds r11, r11, #0x20000000",
        "adc r12, r12, #0",
        "lsr r11, r11, #30",
        "orr r11, r11, r12, lsl #2",
        "ssat r8, #16, r11",
        "strh r8, [r0], #2",
        "cmp r8, r11",
        "bne 3f",
        "2:",
        "cmp r2, r3",
        "blo 1b",
        "mov r0, lr",
        "pop {{r4-r11, pc}}",
        "3:",
        "add lr, lr, #1",
        "b 2b",
        ".size tedi_posterior_noise, . - tedi_posterior_noise",
    );
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::tests::xorshift;
    use std::vec::Vec;

    /// A decreasing table like the quantile's (6.23 down to 0, Q16).
    fn table() -> GaussTail {
        let t: Vec<i32> = (0..GAUSS_ENTRIES).map(|i| ((GAUSS_ENTRIES - 1 - i) as i32) * 411).collect();
        GaussTail::new(&t.try_into().unwrap())
    }

    #[test]
    fn refuses_unequal_rows_and_wide_coefficients() {
        let t = table();
        let mut xs = [1i16, 2, 3];
        assert!(posterior_noise(&mut xs, &[0; 2], &[0; 3], [0; 3], &t).is_err());
        assert!(posterior_noise(&mut xs, &[0; 3], &[0; 4], [0; 3], &t).is_err());
        assert!(posterior_noise(&mut xs, &[0; 3], &[0; 3], [(1 << 30) + 1, 0, 0], &t).is_err());
        assert!(posterior_noise(&mut xs, &[0; 3], &[0; 3], [0, 0, -(1 << 30) - 1], &t).is_err());
        assert_eq!(xs, [1, 2, 3], "nothing written on a refusal");
        assert_eq!(posterior_noise(&mut xs, &[0; 3], &[0; 3], [0, 1 << 30, 0], &t), Ok(0));
        assert_eq!(xs, [1, 2, 3], "ct = 1 keeps the row");
    }

    /// The entry point (the assembly on the part) against the definition in i64: random rows,
    /// coefficients across their range (the extremes included), words across theirs (0, 1,
    /// 2^32 - 1 and 2^31 among them), clamps on both sides.
    #[test]
    fn the_entry_point_equals_the_definition_value_for_value_and_clamp_for_clamp() {
        let t = table();
        let mut next = xorshift(0x0DDB_1A5E_5BAD_5EED);
        let (mut total, mut clamped) = (0u64, 0u64);
        for case in 0..2000 {
            let n = 1 + (next() % 300) as usize;
            let mut xs: Vec<i16> = (0..n).map(|_| next() as i16).collect();
            let x0: Vec<i16> = (0..n).map(|_| next() as i16).collect();
            let words: Vec<u32> =
                (0..n).map(|i| if i < 4 { [0, 1, u32::MAX, 1 << 31][i] } else { next() as u32 }).collect();
            let coef = |r: u64| match r % 8 {
                0 => 1 << 30,
                1 => -(1 << 30),
                _ => (r >> 3) as i32 % (1 << 30),
            };
            let c = [coef(next()), coef(next()), coef(next())];
            let mut want = xs.clone();
            let mut want_clamps = 0u32;
            for ((xt, &x0v), &w) in want.iter_mut().zip(&x0).zip(&words) {
                let e = gauss_q12(w, &t) as i64;
                let v = (c[0] as i64 * x0v as i64 + c[1] as i64 * *xt as i64 + c[2] as i64 * e + (1 << 29)) >> 30;
                let s = v.clamp(i16::MIN as i64, i16::MAX as i64);
                want_clamps += u32::from(s != v);
                *xt = s as i16;
            }
            let got = posterior_noise(&mut xs, &x0, &words, c, &t).unwrap();
            assert_eq!(xs, want, "case {case}");
            assert_eq!(got, want_clamps, "case {case}: clamps");
            total += n as u64;
            clamped += u64::from(got);
        }
        assert!(clamped > total / 50 && clamped < total / 2, "{clamped} clamps of {total} values");
    }
}
