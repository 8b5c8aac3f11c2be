//! `dst[i] = saturate_i16(src[i] + off[i])` over little-endian i16 bytes: a FiLM table row
//! moved by a style's per-channel offsets before the group-norm kernel reads it. On Armv7E-M
//! `QADD16` adds two halfword pairs with saturation in one instruction: four values take
//! seven instructions (two `LDM`, two `QADD16`, `STM`, the loop test) against about eleven a
//! value for the compiled loop.

use crate::LengthMismatch;

/// The portable reference: `i16::saturating_add` per value.
///
/// # Errors
/// [`LengthMismatch`] unless `src` and `dst` hold two bytes per value of `off`; nothing is
/// written then.
pub fn add_sat_16_portable(dst: &mut [u8], src: &[u8], off: &[i16]) -> Result<(), LengthMismatch> {
    check(dst, src, off)?;
    for ((d, s), &o) in dst.chunks_exact_mut(2).zip(src.chunks_exact(2)).zip(off) {
        if let ([d0, d1], &[s0, s1]) = (d, s) {
            [*d0, *d1] = i16::from_le_bytes([s0, s1]).saturating_add(o).to_le_bytes();
        }
    }
    Ok(())
}

fn check(dst: &[u8], src: &[u8], off: &[i16]) -> Result<(), LengthMismatch> {
    if dst.len() == 2 * off.len() && src.len() == 2 * off.len() {
        Ok(())
    } else {
        Err(LengthMismatch { x0: src.len(), x1: off.len(), w: dst.len() })
    }
}

/// [`add_sat_16_portable`]'s values; the assembly runs where the value count is a multiple of
/// 4 and the three slices are 4-byte aligned (its `LDM`/`STM`), the portable loop elsewhere.
///
/// # Errors
/// As [`add_sat_16_portable`].
#[inline]
pub fn add_sat_16(dst: &mut [u8], src: &[u8], off: &[i16]) -> Result<(), LengthMismatch> {
    #[cfg(tedi_dsp)]
    {
        check(dst, src, off)?;
        let n = off.len();
        let aligned = |p: usize| p % 4 == 0;
        if n % 4 == 0
            && aligned(dst.as_ptr() as usize)
            && aligned(src.as_ptr() as usize)
            && aligned(off.as_ptr() as usize)
        {
            if n > 0 {
                // SAFETY: `check` gave `dst` and `src` 2 n bytes and `off` n values, n a positive
                // multiple of 4 (the routine's step), all three 4-byte aligned (checked) for its
                // LDM/STM; it reads 2 n bytes of `src` and `off` and writes 2 n bytes of `dst`
                // (an exclusive borrow: no overlap). It follows the AAPCS, touches no other
                // memory, and QADD16 leaves the Q flag alone.
                unsafe { dsp::tedi_add_sat_16(dst.as_mut_ptr(), src.as_ptr(), off.as_ptr(), n) };
            }
            return Ok(());
        }
    }
    add_sat_16_portable(dst, src, off)
}

#[cfg(tedi_dsp)]
mod dsp {
    extern "C" {
        /// r0 = dst, r1 = src, r2 = off, r3 = values (a positive multiple of 4).
        pub fn tedi_add_sat_16(dst: *mut u8, src: *const u8, off: *const i16, n: usize);
    }

    core::arch::global_asm!(
        ".section .text.tedi_add_sat_16,\"ax\",%progbits",
        ".syntax unified",
        ".global tedi_add_sat_16",
        ".type tedi_add_sat_16,%function",
        ".thumb_func",
        "tedi_add_sat_16:",
        "push {{r4-r7}}",
        // r3 = the end of src (2 bytes a value).
        "add r3, r1, r3, lsl #1",
        "1:",
        "ldm r1!, {{r4, r5}}",
        "ldm r2!, {{r6, r7}}",
        "qadd16 r4, r4, r6",
        "qadd16 r5, r5, r7",
        "stm r0!, {{r4, r5}}",
        "cmp r1, r3",
        "blo 1b",
        "pop {{r4-r7}}",
        "bx lr",
        ".size tedi_add_sat_16, . - tedi_add_sat_16",
    );
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    #[test]
    fn each_value_is_the_saturated_sum() {
        let vals: Vec<i16> = (0..64).map(|i: i32| ((i * 9973) % 65536 - 32768) as i16).collect();
        let off: Vec<i16> = (0..64).map(|i: i32| ((i * 7919 + 12345) % 65536 - 32768) as i16).collect();
        let src: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        let mut dst = std::vec![0u8; 128];
        add_sat_16(&mut dst, &src, &off).unwrap();
        for i in 0..64 {
            let got = i16::from_le_bytes([dst[2 * i], dst[2 * i + 1]]);
            let want = (vals[i] as i32 + off[i] as i32).clamp(-32768, 32767) as i16;
            assert_eq!(got, want, "value {i}");
        }
        assert!(add_sat_16(&mut dst[..126], &src, &off).is_err());
        assert!(add_sat_16(&mut dst, &src[..2], &off).is_err());
    }
}
