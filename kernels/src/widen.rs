//! Widens the int8 weights of three output channels to i16 in the packed layout of
//! [`crate::mac3x2`] (interleaved by input pair on Armv7E-M, channel by channel elsewhere).
//!
//! On Armv7E-M one word of four weights becomes two pairs with `SXTB16` (bytes 0 and 2, then
//! 1 and 3) and two `PKHBT`/`PKHTB`; twelve weights take 19 instructions (three loads, six
//! extends, six packs, two `STM`, the loop test) against about 29 for the compiled loop.
//! [`add_16`] sums two widened taps for the upsampling folds.

use crate::{LengthMismatch, OUTS};

/// The portable reference.
///
/// # Errors
/// [`LengthMismatch`] unless the three sources have one even length `n` and `dst` holds
/// `3 n` values; nothing is written then.
pub fn widen_3_portable(dst: &mut [i16], s: [&[u8]; OUTS]) -> Result<(), LengthMismatch> {
    check(dst, s)?;
    let n = s[0].len();
    if cfg!(tedi_dsp) {
        let [s0, s1, s2] = s;
        let pairs = s0.chunks_exact(2).zip(s1.chunks_exact(2)).zip(s2.chunks_exact(2));
        for (d, ((a, b), e)) in dst.chunks_exact_mut(6).zip(pairs) {
            if let ([d0, d1, d2, d3, d4, d5], [a0, a1], [b0, b1], [e0, e1]) = (d, a, b, e) {
                (*d0, *d1) = (*a0 as i8 as i16, *a1 as i8 as i16);
                (*d2, *d3) = (*b0 as i8 as i16, *b1 as i8 as i16);
                (*d4, *d5) = (*e0 as i8 as i16, *e1 as i8 as i16);
            }
        }
    } else {
        for (d, src) in dst.chunks_exact_mut(n.max(1)).zip(s) {
            for (v, &b) in d.iter_mut().zip(src) {
                *v = b as i8 as i16;
            }
        }
    }
    Ok(())
}

fn check(dst: &[i16], [s0, s1, s2]: [&[u8]; OUTS]) -> Result<(), LengthMismatch> {
    let n = s0.len();
    if s1.len() == n && s2.len() == n && n % 2 == 0 && dst.len() >= OUTS * n {
        Ok(())
    } else {
        Err(LengthMismatch { x0: n, x1: s1.len().max(s2.len()), w: dst.len() })
    }
}

/// Widens and interleaves `s` into `dst[..3 n]`. The assembly runs where `n` is a multiple of
/// 4 and every slice is 4-byte aligned; otherwise the portable loop does (same values).
///
/// # Errors
/// As [`widen_3_portable`].
#[inline]
pub fn widen_3(dst: &mut [i16], s: [&[u8]; OUTS]) -> Result<(), LengthMismatch> {
    #[cfg(tedi_dsp)]
    {
        check(dst, s)?;
        let [s0, s1, s2] = s;
        let aligned = |p: usize| p % 4 == 0;
        let n = s0.len();
        if n % 4 == 0 && aligned(dst.as_ptr() as usize) && [s0, s1, s2].iter().all(|s| aligned(s.as_ptr() as usize)) {
            if n > 0 {
                // SAFETY: `check` gave three sources of n bytes and room for 3 n values in `dst`;
                // the routine reads n bytes of each source and writes 3 n i16 (6 n bytes) from
                // `dst`, word-aligned (checked) as its LDR and STM need; n is a positive multiple
                // of 4 (its loop step). It follows the AAPCS and writes nothing else.
                unsafe { dsp::tedi_widen_3(dst.as_mut_ptr(), s0.as_ptr(), s1.as_ptr(), s2.as_ptr(), n) };
            }
            return Ok(());
        }
    }
    widen_3_portable(dst, s)
}

/// `dst[i] = a[i] + b[i]` (wrapping) over the common length of three equal slices: the
/// upsampling folds' tap sums of widened weights. On Armv7E-M two `SADD16` per four values
/// where the length is a multiple of 4 and the slices are 4-byte aligned.
///
/// # Errors
/// [`LengthMismatch`] when the lengths differ; nothing is written then.
pub fn add_16(dst: &mut [i16], a: &[i16], b: &[i16]) -> Result<(), LengthMismatch> {
    let n = dst.len();
    if a.len() != n || b.len() != n {
        return Err(LengthMismatch { x0: a.len(), x1: b.len(), w: n });
    }
    #[cfg(tedi_dsp)]
    {
        let aligned = |p: usize| p % 4 == 0;
        if n % 4 == 0 && aligned(dst.as_ptr() as usize) && aligned(a.as_ptr() as usize) && aligned(b.as_ptr() as usize)
        {
            if n > 0 {
                // SAFETY: the three slices hold n values each (checked), n a positive multiple of
                // 4 (the routine's step) and all 4-byte aligned for its LDM/STM; the routine
                // reads n values of `a` and `b` and writes n of `dst` (an exclusive borrow, so
                // it overlaps neither). It follows the AAPCS and touches no other memory.
                unsafe { dsp::tedi_add_16(dst.as_mut_ptr(), a.as_ptr(), b.as_ptr(), n) };
            }
            return Ok(());
        }
    }
    for (d, (&a, &b)) in dst.iter_mut().zip(a.iter().zip(b)) {
        *d = a.wrapping_add(b);
    }
    Ok(())
}

#[cfg(tedi_dsp)]
mod dsp {
    extern "C" {
        /// r0 = dst, r1 = a, r2 = b, r3 = values (a positive multiple of 4).
        pub fn tedi_add_16(dst: *mut i16, a: *const i16, b: *const i16, n: usize);
        /// r0 = dst, r1..r3 = the three sources, [sp] = bytes per source (a positive multiple of 4).
        pub fn tedi_widen_3(dst: *mut i16, s0: *const u8, s1: *const u8, s2: *const u8, n: usize);
    }

    // Per word of each source: r7 = (b0, b2), r11 = (b1, b3), then (b0, b1) into r8/r9/r10 and
    // (b2, b3) back into r4/r5/r6, stored as pair i (r8-r10) and pair i+1 (r4-r6).
    core::arch::global_asm!(
        ".section .text.tedi_widen_3,\"ax\",%progbits",
        ".syntax unified",
        ".thumb",
        ".global tedi_widen_3",
        ".type tedi_widen_3,%function",
        ".p2align 2",
        ".thumb_func",
        "tedi_widen_3:",
        "push {{r4-r11}}",
        "ldr r12, [sp, #32]",
        "add r12, r1, r12",
        "1:",
        "ldr r4, [r1], #4",
        "ldr r5, [r2], #4",
        "ldr r6, [r3], #4",
        "sxtb16 r7, r4",
        "sxtb16 r11, r4, ror #8",
        "pkhbt r8, r7, r11, lsl #16",
        "pkhtb r4, r11, r7, asr #16",
        "sxtb16 r7, r5",
        "sxtb16 r11, r5, ror #8",
        "pkhbt r9, r7, r11, lsl #16",
        "pkhtb r5, r11, r7, asr #16",
        "sxtb16 r7, r6",
        "sxtb16 r11, r6, ror #8",
        "pkhbt r10, r7, r11, lsl #16",
        "pkhtb r6, r11, r7, asr #16",
        "stm r0!, {{r8-r10}}",
        "stm r0!, {{r4-r6}}",
        "cmp r1, r12",
        "blo 1b",
        "pop {{r4-r11}}",
        "bx lr",
        ".size tedi_widen_3, . - tedi_widen_3",
    );

    // Four values per step: two words of each source, two SADD16 (lane-wise, wrapping).
    core::arch::global_asm!(
        ".section .text.tedi_add_16,\"ax\",%progbits",
        ".syntax unified",
        ".thumb",
        ".global tedi_add_16",
        ".type tedi_add_16,%function",
        ".p2align 2",
        ".thumb_func",
        "tedi_add_16:",
        "push {{r4-r7}}",
        "add r3, r1, r3, lsl #1",
        "1:",
        "ldm r1!, {{r4, r5}}",
        "ldm r2!, {{r6, r7}}",
        "sadd16 r4, r4, r6",
        "sadd16 r5, r5, r7",
        "stm r0!, {{r4, r5}}",
        "cmp r1, r3",
        "blo 1b",
        "pop {{r4-r7}}",
        "bx lr",
        ".size tedi_add_16, . - tedi_add_16",
    );
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec;
    use std::vec::Vec;

    #[test]
    fn widened_weights_are_the_bytes_as_signed_values_interleaved() {
        let n = 64;
        let s: Vec<Vec<u8>> = (0..3).map(|c| (0..n).map(|i| (i * 37 + c * 101) as u8).collect()).collect();
        let mut dst = vec![0i16; 3 * n + 6];
        widen_3(&mut dst, [&s[0], &s[1], &s[2]]).unwrap();
        for i in 0..n {
            for c in 0..3 {
                assert_eq!(
                    dst[crate::mac3x2::packed_index(c, i, n)],
                    s[c][i] as i8 as i16,
                    "weight {i} of channel {c}"
                );
            }
        }
        assert_eq!(&dst[3 * n..], &[0; 6], "nothing past 3 n");
        assert!(widen_3(&mut dst, [&s[0], &s[1][..4], &s[2]]).is_err());
        let (a, b): (Vec<i16>, Vec<i16>) = (0..3 * n).map(|i| (dst[i], dst[3 * n - 1 - i])).unzip();
        let mut sum = vec![0i16; 3 * n];
        add_16(&mut sum, &a, &b).unwrap();
        assert!(sum.iter().zip(a.iter().zip(&b)).all(|(s, (a, b))| *s == a + b));
        assert!(add_16(&mut sum[1..], &a[1..], &b).is_err());
        assert!(widen_3(&mut [0; 10], [&s[0], &s[1], &s[2]]).is_err());
    }
}
