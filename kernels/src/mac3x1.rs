//! Three output channels x one position: `acc[o] += sum_i w_o[offset + i] x[i]`, over the
//! packed weights of [`crate::mac3x2`]. For the positions a pair would waste work on: an edge,
//! whose taps that read the zero padding are skipped instead of multiplied, and a lone last
//! position. One step of two inputs is one activation load, one `LDM` of the three weight
//! pairs and three `SMLAD` (6 multiply-accumulates in 5 instructions).
//!
//! Arithmetic wraps modulo 2^32 as in [`crate::mac3x2`].

use crate::{dot16, packed_index, LengthMismatch, OUTS};

/// `acc[o] += sum_i w_o[offset + i] x[i]` for `o` in 0..3: taps `offset..offset + x.len()` of
/// a packed fan-in of `fan` weights (`w.len() == 3 fan`), `x` of even length. The assembly
/// runs where the slices are 4-byte aligned; otherwise the portable loop does.
///
/// # Errors
/// [`LengthMismatch`] when the lengths do not fit together; `acc` is left unchanged.
#[inline]
pub fn mac_3x1(acc: &mut [i32; OUTS], x: &[i16], w: &[i16], fan: usize, offset: usize) -> Result<(), LengthMismatch> {
    let n = x.len();
    if n % 2 != 0 || offset % 2 != 0 || offset + n > fan || w.len() != OUTS * fan {
        return Err(LengthMismatch { x0: n, x1: n, w: w.len() });
    }
    #[cfg(tedi_dsp)]
    {
        let w = w.get(OUTS * offset..OUTS * (offset + n)).unwrap_or(&[]);
        let aligned = |p: *const i16| p as usize % 4 == 0;
        if aligned(x.as_ptr()) && aligned(w.as_ptr()) && w.len() == OUTS * n {
            if n > 0 {
                // SAFETY: `x` holds 2 * pairs values and `w` the 6 * pairs interleaved weights
                // of these taps (lengths checked above), so the routine's reads (pairs words of
                // x, 3 * pairs words of w) stay inside them; both are 4-byte aligned for its word
                // loads; `acc` is a valid, exclusive `[i32; 3]`. The routine follows the AAPCS and
                // touches no other memory.
                unsafe { dsp::tedi_mac_3x1(acc.as_mut_ptr(), x.as_ptr(), w.as_ptr(), n / 2) };
            }
            return Ok(());
        }
    }
    #[cfg(tedi_x86)]
    if !crate::PACKED_BY_PAIR {
        let wo = |o: usize| w.get(packed_index(o, offset, fan)..packed_index(o, offset, fan) + n).unwrap_or(&[]);
        if crate::x86::mac_3x1(acc, x, [wo(0), wo(1), wo(2)]).is_some() {
            return Ok(());
        }
    }
    for (o, a) in acc.iter_mut().enumerate() {
        if crate::PACKED_BY_PAIR {
            for (i, p) in x.chunks_exact(2).enumerate() {
                let k = packed_index(o, offset + 2 * i, fan);
                if let (Some(wp), [x0, x1]) = (w.get(k..k + 2), p) {
                    *a = a.wrapping_add(dot16(wp, &[*x0, *x1]));
                }
            }
        } else {
            let start = packed_index(o, offset, fan);
            if let Some(wo) = w.get(start..start + n) {
                *a = a.wrapping_add(dot16(wo, x));
            }
        }
    }
    Ok(())
}

#[cfg(tedi_dsp)]
mod dsp {
    extern "C" {
        /// r0 = acc (3 x i32), r1 = x, r2 = w, r3 = pairs (> 0).
        pub fn tedi_mac_3x1(acc: *mut i32, x: *const i16, w: *const i16, pairs: usize);
    }

    /// One step: an activation pair, three weight pairs, three SMLAD.
    macro_rules! step {
        () => {
            "ldr r10, [r1], #4\n\
             ldm r2!, {{r7, r8, r9}}\n\
             smlad r4, r7, r10, r4\n\
             smlad r5, r8, r10, r5\n\
             smlad r6, r9, r10, r6"
        };
    }

    // Registers: r4-r6 the sums, r10 the activation pair, r7-r9 the weight pairs, r1/r2 the
    // x/w pointers, r3 the end of the 4-step part, r12 the end of x.
    core::arch::global_asm!(
        ".section .text.tedi_mac_3x1,\"ax\",%progbits",
        ".syntax unified",
        ".thumb",
        ".global tedi_mac_3x1",
        ".type tedi_mac_3x1,%function",
        ".p2align 2",
        ".thumb_func",
        "tedi_mac_3x1:",
        "push {{r4-r10, lr}}",
        "add r12, r1, r3, lsl #2",
        "bic r3, r3, #3",
        "add r3, r1, r3, lsl #2",
        "ldm r0, {{r4-r6}}",
        "cmp r1, r3",
        "bhs 2f",
        "1:",
        ".rept 4",
        step!(),
        ".endr",
        "cmp r1, r3",
        "blo 1b",
        "2:",
        "cmp r1, r12",
        "bhs 4f",
        "3:",
        step!(),
        "cmp r1, r12",
        "blo 3b",
        "4:",
        "stm r0, {{r4-r6}}",
        "pop {{r4-r10, pc}}",
        ".size tedi_mac_3x1, . - tedi_mac_3x1",
    );
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    #[test]
    fn one_position_equals_the_pair_kernel_on_one_position() {
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        for (fan, offset, n) in [(2, 0, 2), (16, 4, 8), (18, 0, 18), (192, 64, 128), (512, 0, 512), (6, 6, 0)] {
            let x: Vec<i16> = (0..n).map(|_| next() as i16).collect();
            let w: Vec<i16> = (0..3 * fan).map(|_| (next() % 509) as i16 - 254).collect();
            let start = [next() as i32 >> 8, -7, i32::MAX >> 2];
            let mut pair = [start[0], 0, start[1], 0, start[2], 0];
            crate::mac_3x2(&mut pair, &x, &x, &w, fan, offset).unwrap();
            let mut one = start;
            mac_3x1(&mut one, &x, &w, fan, offset).unwrap();
            assert_eq!(one, [pair[0], pair[2], pair[4]], "fan {fan} offset {offset}");
        }
        let mut a = [1; 3];
        assert!(mac_3x1(&mut a, &[1, 2, 3], &[0; 9], 3, 0).is_err(), "odd length");
        assert!(mac_3x1(&mut a, &[1, 2], &[0; 12], 4, 4).is_err(), "taps past the fan-in");
        assert_eq!(a, [1; 3]);
    }
}
