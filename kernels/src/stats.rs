//! A group norm's statistics: the sum and the sum of squares of `cg` channels over `rows`
//! evenly spaced rows. On Armv7E-M one activation pair is one load, one `SMLAD` against
//! (1, 1) for the sum and one `SMLALD` of the pair with itself for the 64-bit sum of squares.
//!
//! The sum is an i32 (the caller bounds `rows x cg` so that it cannot wrap: the core's groups
//! hold at most 2^14 values of 2^15), the sum of squares an exact i64.

use crate::LengthMismatch;

/// Where the values are: row `t` holds `cg` values from `start + t * stride`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GroupRows {
    pub start: usize,
    pub stride: usize,
    pub rows: usize,
    pub cg: usize,
}

/// `(sum x, sum x^2)` over the group's values.
///
/// # Errors
/// [`LengthMismatch`] when a row would leave `x`; nothing is computed then.
pub fn group_stats(x: &[i16], g: GroupRows) -> Result<(i32, i64), LengthMismatch> {
    let end = g.rows.checked_sub(1).map_or(Some(0), |last| {
        last.checked_mul(g.stride).and_then(|o| o.checked_add(g.start)).and_then(|o| o.checked_add(g.cg))
    });
    if end.is_none_or(|e| e > x.len()) {
        return Err(LengthMismatch { x0: g.cg, x1: x.len(), w: g.rows });
    }
    if g.rows == 0 || g.cg == 0 {
        return Ok((0, 0));
    }
    #[cfg(tedi_dsp)]
    {
        let even = |v: usize| v % 2 == 0;
        if x.as_ptr() as usize % 4 == 0 && even(g.start) && even(g.stride) && even(g.cg) {
            let mut out = [0i32; 3];
            // SAFETY: every row `start + t * stride .. + cg` for t < rows lies inside `x`
            // (the last one checked above, the others before it); start, stride and cg are even
            // and `x` 4-byte aligned, so every word load is aligned; `out` is 3 words. The
            // routine follows the AAPCS and writes nothing but `out`.
            unsafe {
                dsp::tedi_group_stats(
                    x.as_ptr().add(g.start),
                    &[g.rows, 2 * g.cg, 2 * g.stride] as *const usize,
                    out.as_mut_ptr(),
                )
            };
            let [sum, lo, hi] = out;
            return Ok((sum, ((hi as i64) << 32) | lo as u32 as i64));
        }
    }
    let (mut s, mut q) = (0i32, 0i64);
    for t in 0..g.rows {
        let r = g.start + t * g.stride;
        for &v in x.get(r..r + g.cg).unwrap_or(&[]) {
            s = s.wrapping_add(v as i32);
            q += v as i64 * v as i64;
        }
    }
    Ok((s, q))
}

#[cfg(tedi_dsp)]
mod dsp {
    extern "C" {
        /// r0 = first row, r1 = [rows (> 0), bytes per row (> 0, even pairs), row stride in
        /// bytes], r2 = out [sum, sum of squares low word, high word].
        pub fn tedi_group_stats(x: *const i16, shape: *const usize, out: *mut i32);
    }

    // Registers: r4 the sum, r5:r6 the sum of squares, r7 the pair (1, 1), r8 a value pair,
    // r0 the value pointer, r1 the row's end, r3 rows left, r9 bytes per row, r10 the stride
    // minus one row.
    core::arch::global_asm!(
        ".section .text.tedi_group_stats,\"ax\",%progbits",
        ".syntax unified",
        ".thumb",
        ".global tedi_group_stats",
        ".type tedi_group_stats,%function",
        ".p2align 2",
        ".thumb_func",
        "tedi_group_stats:",
        "push {{r4-r10, lr}}",
        "ldm r1, {{r3, r9, r10}}",
        "sub r10, r10, r9",
        "movs r4, #0",
        "movs r5, #0",
        "movs r6, #0",
        "mov r7, #0x00010001",
        "1:",
        "add r1, r0, r9",
        "2:",
        "ldr r8, [r0], #4",
        "smlad r4, r8, r7, r4",
        "smlald r5, r6, r8, r8",
        "cmp r0, r1",
        "blo 2b",
        "add r0, r0, r10",
        "subs r3, r3, #1",
        "bne 1b",
        "stm r2, {{r4-r6}}",
        "pop {{r4-r10, pc}}",
        ".size tedi_group_stats, . - tedi_group_stats",
    );
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    #[test]
    fn sums_equal_the_naive_sums_and_bad_shapes_are_refused() {
        let mut s = 0x2545_F491_4F6C_DD1Du64;
        let x: Vec<i16> = (0..4096)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                s as i16
            })
            .collect();
        for g in [
            GroupRows { start: 0, stride: 64, rows: 56, cg: 8 },
            GroupRows { start: 6, stride: 130, rows: 31, cg: 130 },
            GroupRows { start: 1, stride: 3, rows: 9, cg: 3 },
            GroupRows { start: 4000, stride: 0, rows: 5, cg: 96 },
        ] {
            let (mut sum, mut sq) = (0i64, 0i64);
            for t in 0..g.rows {
                for &v in &x[g.start + t * g.stride..][..g.cg] {
                    sum += v as i64;
                    sq += v as i64 * v as i64;
                }
            }
            assert_eq!(group_stats(&x, g), Ok((sum as i32, sq)), "{g:?}");
        }
        assert!(group_stats(&x, GroupRows { start: 4000, stride: 10, rows: 10, cg: 8 }).is_err());
        assert_eq!(group_stats(&x, GroupRows { start: 4096, stride: 1, rows: 0, cg: 8 }), Ok((0, 0)));
    }
}
