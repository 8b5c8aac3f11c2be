//! Three output channels x two positions: `acc[2 o + p] += sum_i w_o[i] x_p[i]`.
//!
//! Register blocking: each activation pair is loaded once for three output channels and each
//! weight pair once for two positions, so one step of two inputs is 2 activation loads, one
//! `LDM` of three weight pairs and six `SMLAD` (12 multiply-accumulates in 9 instructions).
//! Three channels (not four) because 6 accumulators, 2 activation words, 3 weight words and 3
//! pointers are the 14 registers Thumb code has; the loop bound lives on the stack.
//!
//! Weights are pre-widened to i16 and interleaved by the caller: for input pair `i`, the
//! words `(w_0[2i], w_0[2i+1])`, `(w_1[2i], w_1[2i+1])`, `(w_2[2i], w_2[2i+1])`, so
//! `w.len() == 3 * x0.len()`.
//!
//! Arithmetic: every product and sum wraps modulo 2^32 (as `SMLAD` does); the core's blob
//! parser bounds `|bias| + 127 * 32768 * fan_in` below `i32::MAX`, so nothing wraps in use.

use crate::LengthMismatch;

/// Output channels per call.
pub const OUTS: usize = 3;

/// The portable reference: the same sums, in the same wrapping arithmetic.
pub fn mac_3x2_portable(acc: &mut [i32; 6], x0: &[i16], x1: &[i16], w: &[i16]) -> Result<(), LengthMismatch> {
    check(x0, x1, w)?;
    let [mut a00, mut a01, mut a10, mut a11, mut a20, mut a21] = *acc;
    for ((a, b), wp) in x0.chunks_exact(2).zip(x1.chunks_exact(2)).zip(w.chunks_exact(6)) {
        if let (&[a0, a1], &[b0, b1], &[w00, w01, w10, w11, w20, w21]) = (a, b, wp) {
            let (a0, a1, b0, b1) = (a0 as i32, a1 as i32, b0 as i32, b1 as i32);
            let dot = |p: i32, q: i32, u: i16, v: i16| (u as i32 * p).wrapping_add(v as i32 * q);
            a00 = a00.wrapping_add(dot(a0, a1, w00, w01));
            a01 = a01.wrapping_add(dot(b0, b1, w00, w01));
            a10 = a10.wrapping_add(dot(a0, a1, w10, w11));
            a11 = a11.wrapping_add(dot(b0, b1, w10, w11));
            a20 = a20.wrapping_add(dot(a0, a1, w20, w21));
            a21 = a21.wrapping_add(dot(b0, b1, w20, w21));
        }
    }
    *acc = [a00, a01, a10, a11, a20, a21];
    Ok(())
}

fn check(x0: &[i16], x1: &[i16], w: &[i16]) -> Result<(), LengthMismatch> {
    if x0.len() == x1.len() && x0.len() % 2 == 0 && w.len() == OUTS * x0.len() {
        Ok(())
    } else {
        Err(LengthMismatch { x0: x0.len(), x1: x1.len(), w: w.len() })
    }
}

/// `acc[2 o + p] += sum_i w_o[i] x_p[i]` for `o` in 0..3, `p` in 0..2, with `x0`, `x1` of
/// one even length and `w` interleaved as the module describes. The assembly runs where all
/// three slices are 4-byte aligned; otherwise the portable loop does (same result).
///
/// # Errors
/// [`LengthMismatch`] when the lengths do not fit together; `acc` is left unchanged.
#[inline]
pub fn mac_3x2(acc: &mut [i32; 6], x0: &[i16], x1: &[i16], w: &[i16]) -> Result<(), LengthMismatch> {
    #[cfg(tedi_dsp)]
    {
        check(x0, x1, w)?;
        let aligned = |p: *const i16| p as usize % 4 == 0;
        if aligned(x0.as_ptr()) && aligned(x1.as_ptr()) && aligned(w.as_ptr()) {
            if !x0.is_empty() {
                // SAFETY: `check` gave x0.len() == x1.len() == 2 * pairs and w.len() == 6 * pairs,
                // so the kernel's reads (pairs words from x0 and x1, 3 * pairs words from w) stay
                // inside the slices; all three are 4-byte aligned for its word loads; `acc` is a
                // valid, exclusive `[i32; 6]`. The routine follows the AAPCS (saves r4-r11, keeps
                // the stack 8-byte aligned) and touches no other memory.
                unsafe { dsp::tedi_mac_3x2(acc.as_mut_ptr(), x0.as_ptr(), x1.as_ptr(), w.as_ptr(), x0.len() / 2) };
            }
            return Ok(());
        }
    }
    mac_3x2_portable(acc, x0, x1, w)
}

#[cfg(tedi_dsp)]
mod dsp {
    extern "C" {
        /// r0 = acc (6 x i32), r1 = x0, r2 = x1, r3 = w, [sp] = pairs (> 0).
        pub fn tedi_mac_3x2(acc: *mut i32, x0: *const i16, x1: *const i16, w: *const i16, pairs: usize);
    }

    // Registers: r4-r9 accumulators (o0p0, o0p1, o1p0, o1p1, o2p0, o2p1), r10/r11 the activation
    // pairs of positions 0/1, r0/r12/lr the weight pairs of channels 0/1/2, r1/r2/r3 the x0/x1/w
    // pointers. The stack holds the end of the 8-step part, the end of x0 and the acc pointer.
    core::arch::global_asm!(
        ".section .text.tedi_mac_3x2,\"ax\",%progbits",
        ".syntax unified",
        ".thumb",
        ".global tedi_mac_3x2",
        ".type tedi_mac_3x2,%function",
        ".p2align 2",
        ".thumb_func",
        "tedi_mac_3x2:",
        "push {{r4-r11, lr}}",
        "ldr r12, [sp, #36]",
        "sub sp, sp, #12",
        "str r0, [sp, #8]",
        "add lr, r1, r12, lsl #2",
        "str lr, [sp, #4]",
        "bic r12, r12, #7",
        "add r12, r1, r12, lsl #2",
        "str r12, [sp]",
        "ldm r0, {{r4-r9}}",
        "cmp r1, r12",
        "bhs 2f",
        "1:",
        ".rept 8",
        "ldr r10, [r1], #4",
        "ldr r11, [r2], #4",
        "ldm r3!, {{r0, r12, lr}}",
        "smlad r4, r0, r10, r4",
        "smlad r5, r0, r11, r5",
        "smlad r6, r12, r10, r6",
        "smlad r7, r12, r11, r7",
        "smlad r8, lr, r10, r8",
        "smlad r9, lr, r11, r9",
        ".endr",
        "ldr r10, [sp]",
        "cmp r1, r10",
        "blo 1b",
        "2:",
        "ldr r10, [sp, #4]",
        "cmp r1, r10",
        "bhs 4f",
        "3:",
        "ldr r10, [r1], #4",
        "ldr r11, [r2], #4",
        "ldm r3!, {{r0, r12, lr}}",
        "smlad r4, r0, r10, r4",
        "smlad r5, r0, r11, r5",
        "smlad r6, r12, r10, r6",
        "smlad r7, r12, r11, r7",
        "smlad r8, lr, r10, r8",
        "smlad r9, lr, r11, r9",
        "ldr r10, [sp, #4]",
        "cmp r1, r10",
        "blo 3b",
        "4:",
        "ldr r0, [sp, #8]",
        "stm r0, {{r4-r9}}",
        "add sp, sp, #12",
        "pop {{r4-r11, pc}}",
        ".size tedi_mac_3x2, . - tedi_mac_3x2",
    );
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    fn naive(acc: &mut [i32; 6], x0: &[i16], x1: &[i16], w: &[i16]) {
        for i in 0..x0.len() {
            let (pair, e) = (i / 2, i % 2);
            for o in 0..3 {
                let wv = w[pair * 6 + 2 * o + e] as i64;
                acc[2 * o] = (acc[2 * o] as i64 + wv * x0[i] as i64) as i32;
                acc[2 * o + 1] = (acc[2 * o + 1] as i64 + wv * x1[i] as i64) as i32;
            }
        }
    }

    #[test]
    fn blocked_sums_equal_the_naive_sums() {
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        for n in [0usize, 2, 4, 14, 16, 18, 130, 512] {
            let x0: Vec<i16> = (0..n).map(|_| next() as i16).collect();
            let x1: Vec<i16> = (0..n).map(|_| next() as i16).collect();
            let w: Vec<i16> = (0..3 * n).map(|_| (next() % 509) as i16 - 254).collect();
            let start = [next() as i32 >> 8, 1, -7, 0, i32::MAX >> 2, i32::MIN >> 2];
            let (mut a, mut b) = (start, start);
            mac_3x2(&mut a, &x0, &x1, &w).unwrap();
            naive(&mut b, &x0, &x1, &w);
            assert_eq!(a, b, "n = {n}");
        }
        // Extremes: every product at its largest magnitude.
        let x = [i16::MIN; 8];
        let w = [-254i16; 24];
        let mut a = [0; 6];
        let mut b = [0; 6];
        mac_3x2(&mut a, &x, &x, &w).unwrap();
        naive(&mut b, &x, &x, &w);
        assert_eq!(a, b);
        assert_eq!(a[0], 8 * 254 * 32768);
    }

    #[test]
    fn mismatched_lengths_are_refused_and_leave_acc_alone() {
        let mut a = [5; 6];
        assert_eq!(mac_3x2(&mut a, &[1, 2], &[1], &[0; 6]), Err(LengthMismatch { x0: 2, x1: 1, w: 6 }));
        assert!(mac_3x2(&mut a, &[1, 2, 3], &[1, 2, 3], &[0; 9]).is_err(), "odd length");
        assert!(mac_3x2(&mut a, &[1, 2], &[1, 2], &[0; 4]).is_err(), "short weights");
        assert_eq!(a, [5; 6]);
    }
}
