//! One group's values of one row of a group norm: normalise, clamp, affine, clamp, SiLU, in
//! place. The arithmetic is the core's (`tedi_core::norm`, whose reference defines it):
//!
//! - `d = count x - sum`, `z = clamp_i16((high_word(d low) + d + round) >> shift)` (the high
//!   word of `d (low + 2^32)`, i.e. of `d` times the reciprocal square root);
//! - `h = clamp_i16(((high_word(z a multiplier) + affine_round) >> affine_shift) + b)`;
//! - `y = T[i] + (((T[i + 1] - T[i]) frac + 32) >> 6)` with `u = h + 32768`, `i = u >> 6`,
//!   `frac = u & 63` (the SiLU table, 1025 entries).
//!
//! Every clamp that changes a value is counted. On Armv7E-M two passes (normalise and affine
//! with SMMLA and SSAT, then the table) keep every constant in a register; a clamp is detected
//! by the Q flag and the row redone by the portable loop, which counts it.

use crate::LengthMismatch;

/// A group's constants (the core's normaliser and the affine's high-word requantiser).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NormRow {
    pub count: i32,
    pub sum: i32,
    /// The reciprocal square root minus 2^32 (in (-2^31, 0]).
    pub low: i32,
    pub round: i32,
    /// In 0..=31.
    pub shift: i32,
    pub multiplier: i32,
    pub affine_round: i32,
    /// In 0..=31.
    pub affine_shift: i32,
}

/// Entries of the SiLU table the kernel indexes (`u >> 6` and the next, for `u < 2^16`).
pub const SILU_ENTRIES: usize = 1025;

fn check(vals: &[i16], scale: &[u8], shift: &[u8], p: &NormRow, silu: &[i16]) -> Result<(), LengthMismatch> {
    let n = vals.len();
    let shifts = (0..32).contains(&p.shift) && (0..32).contains(&p.affine_shift);
    if scale.len() == 2 * n && shift.len() == 2 * n && silu.len() >= SILU_ENTRIES && shifts {
        Ok(())
    } else {
        Err(LengthMismatch { x0: n, x1: scale.len().min(shift.len()), w: silu.len() })
    }
}

/// The portable path.
fn portable(vals: &mut [i16], scale: &[u8], shift: &[u8], p: &NormRow, silu: &[i16]) -> u32 {
    let mut clamps = 0u32;
    let mut clamp = |v: i32| {
        let c = v.clamp(i16::MIN as i32, i16::MAX as i32);
        clamps += u32::from(c != v);
        c
    };
    let t = |i: usize| silu.get(i).copied().unwrap_or(0) as i32;
    for (v, (a, b)) in vals.iter_mut().zip(scale.chunks_exact(2).zip(shift.chunks_exact(2))) {
        let (a, b) = match (a, b) {
            (&[a0, a1], &[b0, b1]) => (i16::from_le_bytes([a0, a1]) as i32, i16::from_le_bytes([b0, b1]) as i32),
            _ => (0, 0),
        };
        let d = p.count.wrapping_mul(*v as i32).wrapping_sub(p.sum);
        let high = (((d as i64 * p.low as i64) >> 32) as i32).wrapping_add(d);
        let z = clamp(high.wrapping_add(p.round) >> p.shift);
        let za = z.wrapping_mul(a);
        let h = ((((za as i64 * p.multiplier as i64) >> 32) as i32).wrapping_add(p.affine_round) >> p.affine_shift)
            .wrapping_add(b);
        let u = (clamp(h) + 32768) as usize;
        let (i, frac) = (u >> 6, (u & 63) as i32);
        *v = (t(i) + (((t(i + 1) - t(i)) * frac + 32) >> 6)) as i16;
    }
    clamps
}

/// Normalises, scales and applies SiLU to one row in place: `vals` holds `groups.len()`
/// groups of `vals.len() / groups.len()` channels, group `g` normalised by `groups[g]`
/// (`scale` and `shift`: the affine's little-endian i16 per value; `silu`: the Q10 table).
/// Returns the clamps counted. One call per row keeps the per-call cost off small groups.
///
/// `backup` (at least `vals.len()` long, its contents irrelevant) is working memory: the
/// assembly does not count clamps as it goes but learns from the Q flag whether any happened,
/// and then the row is restored from this copy and redone by the counting portable loop.
/// With a shorter `backup` the portable loop runs.
///
/// # Errors
/// [`LengthMismatch`] when the row does not split into the groups, the affine does not hold
/// two bytes per value, the table is shorter than [`SILU_ENTRIES`] or a shift is outside
/// 0..=31; nothing is written then.
pub fn norm_affine_silu(
    vals: &mut [i16],
    scale: &[u8],
    shift: &[u8],
    groups: &[NormRow],
    silu: &[i16],
    backup: &mut [i16],
) -> Result<u32, LengthMismatch> {
    let bad = LengthMismatch { x0: vals.len(), x1: groups.len(), w: silu.len() };
    let cg = vals.len().checked_div(groups.len()).ok_or(bad)?;
    if cg * groups.len() != vals.len() {
        return Err(bad);
    }
    for g in groups {
        check(
            vals.get(..cg).unwrap_or(&[]),
            scale.get(..2 * cg).unwrap_or(&[]),
            shift.get(..2 * cg).unwrap_or(&[]),
            g,
            silu,
        )?;
    }
    if scale.len() != 2 * vals.len() || shift.len() != 2 * vals.len() {
        return Err(bad);
    }
    #[cfg(tedi_dsp)]
    if let Some(backup) = backup.get_mut(..vals.len()) {
        if cg > 0 {
            backup.copy_from_slice(vals);
            let args = dsp::Args {
                groups: groups.as_ptr(),
                group_bytes: 2 * cg,
                scale: scale.as_ptr(),
                shift: shift.as_ptr(),
                silu: silu.as_ptr(),
            };
            // SAFETY: the checks above gave groups of `cg` > 0 values that tile `vals` exactly,
            // two affine bytes per value and a table of at least 1025 entries; the routine reads
            // `vals.len()` halfwords from `vals`, `scale` and `shift` (halfword loads, allowed at
            // any address on the M4), one `NormRow` per group, table entries below index 1025
            // (u < 2^16), and writes `vals` in place; every shift is below 32. It follows the
            // AAPCS and touches no other memory (the Q flag it clears is not preserved by the
            // AAPCS, and Rust code does not read it).
            if unsafe { dsp::tedi_norm_affine_silu(vals.as_mut_ptr(), vals.len(), &args) } == 0 {
                return Ok(0);
            }
            vals.copy_from_slice(backup);
        } else {
            return Ok(0);
        }
    }
    #[cfg(not(tedi_dsp))]
    let _ = backup;
    {
        let mut clamps = 0u32;
        for (((v, a), b), g) in vals
            .chunks_exact_mut(cg.max(1))
            .zip(scale.chunks_exact(2 * cg.max(1)))
            .zip(shift.chunks_exact(2 * cg.max(1)))
            .zip(groups)
        {
            #[cfg(tedi_x86)]
            if let Some(c) = crate::x86::norm_group(v, a, b, g, silu, |v, a, b| portable(v, a, b, g, silu)) {
                clamps = clamps.saturating_add(c);
                continue;
            }
            clamps = clamps.saturating_add(portable(v, a, b, g, silu));
        }
        Ok(clamps)
    }
}

#[cfg(tedi_dsp)]
mod dsp {
    /// Read by `tedi_norm_affine_silu` (offsets 0-16).
    #[repr(C)]
    pub struct Args {
        pub groups: *const super::NormRow,
        pub group_bytes: usize,
        pub scale: *const u8,
        pub shift: *const u8,
        pub silu: *const i16,
    }

    extern "C" {
        /// r0 = values, r1 = count of values (> 0), r2 = the arguments. Returns 0, or 1 when
        /// an SSAT clamped a value: then the row is left half done (normalised and affine, no
        /// table) for the caller to redo with counting.
        pub fn tedi_norm_affine_silu(vals: *mut i16, n: usize, args: *const Args) -> u32;
    }

    // Pass 1, group by group: r0 value pointer, r1 the group's end, r2/r3 scale and shift
    // pointers, r4-r11 the group's constants (count, sum, low, round, shift, multiplier, affine
    // round, affine shift, loaded by one LDM), r12/lr temps. Stack: [4] row start, [8] table,
    // [12] row end, [16] next group's constants, [20] bytes per group. Clamps are not counted
    // value by value: SSAT sets the sticky Q flag when it clamps, which is cleared on entry and
    // read after pass 1 (a clamp is the rare case). Pass 2: the table over the whole row.
    core::arch::global_asm!(
        ".section .text.tedi_norm_affine_silu,\"ax\",%progbits",
        ".syntax unified",
        ".thumb",
        ".global tedi_norm_affine_silu",
        ".type tedi_norm_affine_silu,%function",
        ".p2align 2",
        ".thumb_func",
        "tedi_norm_affine_silu:",
        "push {{r4-r11, lr}}",
        "sub sp, sp, #28",
        "movs r3, #0",
        "msr APSR_nzcvq, r3",
        "str r0, [sp, #4]",
        "add r1, r0, r1, lsl #1",
        "str r1, [sp, #12]",
        "mov lr, r2",
        "ldr r12, [lr, #16]",
        "str r12, [sp, #8]",
        "ldr r12, [lr, #4]",
        "str r12, [sp, #20]",
        "ldr r12, [lr]",
        "ldr r3, [lr, #12]",
        "ldr r2, [lr, #8]",
        "0:",
        "ldm r12!, {{r4-r11}}",
        "str r12, [sp, #16]",
        "ldr r1, [sp, #20]",
        "add r1, r0, r1",
        "1:",
        "ldrsh r12, [r0]",
        "mul r12, r12, r4",
        "sub r12, r12, r5",
        "smmla lr, r12, r6, r12",
        "add lr, lr, r7",
        "asr lr, lr, r8",
        "ssat r12, #16, lr",
        "ldrsh lr, [r2], #2",
        "mul r12, r12, lr",
        "smmla r12, r12, r9, r10",
        "asr r12, r12, r11",
        "ldrsh lr, [r3], #2",
        "add lr, r12, lr",
        "ssat r12, #16, lr",
        "strh r12, [r0], #2",
        "cmp r0, r1",
        "blo 1b",
        "ldr r12, [sp, #16]",
        "ldr r1, [sp, #12]",
        "cmp r0, r1",
        "blo 0b",
        "mrs r12, APSR",
        "tst r12, #0x08000000",
        "bne 9f",
        "ldr r0, [sp, #4]",
        "ldr r2, [sp, #8]",
        "2:",
        "ldrsh r3, [r0]",
        "add r3, r3, #32768",
        "lsr r4, r3, #6",
        "and r3, r3, #63",
        "add r4, r2, r4, lsl #1",
        "ldrsh r5, [r4]",
        "ldrsh r4, [r4, #2]",
        "sub r4, r4, r5",
        "mul r4, r4, r3",
        "add r4, r4, #32",
        "add r5, r5, r4, asr #6",
        "strh r5, [r0], #2",
        "cmp r0, r1",
        "blo 2b",
        "movs r0, #0",
        "add sp, sp, #28",
        "pop {{r4-r11, pc}}",
        "9:",
        "movs r0, #1",
        "add sp, sp, #28",
        "pop {{r4-r11, pc}}",
        ".size tedi_norm_affine_silu, . - tedi_norm_affine_silu",
    );
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    #[test]
    fn refuses_short_affines_tables_and_wide_shifts() {
        let p = NormRow {
            count: 512,
            sum: 0,
            low: -(1 << 30),
            round: 1,
            shift: 2,
            multiplier: 1 << 30,
            affine_round: 0,
            affine_shift: 3,
        };
        let silu = [0i16; SILU_ENTRIES];
        let mut v = [1i16, 2, 3, 4];
        assert!(norm_affine_silu(&mut v, &[0; 8], &[0; 8], &[p, p], &silu, &mut [0; 4]).is_ok());
        assert!(norm_affine_silu(&mut v, &[0; 6], &[0; 8], &[p, p], &silu, &mut [0; 4]).is_err());
        assert!(
            norm_affine_silu(&mut v, &[0; 8], &[0; 8], &[p, p, p], &silu, &mut [0; 4]).is_err(),
            "4 values in 3 groups"
        );
        assert!(norm_affine_silu(&mut v, &[0; 8], &[0; 8], &[p, p], &silu[..1024], &mut [0; 4]).is_err());
        assert!(
            norm_affine_silu(&mut v, &[0; 8], &[0; 8], &[p, NormRow { shift: 32, ..p }], &silu, &mut [0; 4]).is_err()
        );
    }

    /// The entry point (AVX2 on an x86_64 host that has it, the assembly on the part) against
    /// the portable loop: random rows of group sizes 1 to 40 (whole eights and tails), random
    /// parameters across their ranges with clamps on both sides, a random table.
    #[test]
    fn the_fast_paths_equal_the_portable_loop_value_for_value_and_clamp_for_clamp() {
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let silu: std::vec::Vec<i16> = (0..SILU_ENTRIES).map(|_| next() as i16).collect();
        let (mut total, mut clamped) = (0u64, 0u64);
        for case in 0..3000 {
            let cg = 1 + (next() % 40) as usize;
            let ng = 1 + (next() % 4) as usize;
            let n = cg * ng;
            let mut vals: std::vec::Vec<i16> = (0..n).map(|_| next() as i16).collect();
            let scale: std::vec::Vec<u8> = (0..2 * n).map(|_| next() as u8).collect();
            let shift: std::vec::Vec<u8> = (0..2 * n).map(|_| next() as u8).collect();
            let groups: std::vec::Vec<NormRow> = (0..ng)
                .map(|_| NormRow {
                    count: (next() % 4096) as i32,
                    sum: next() as i32,
                    low: -((next() % (1 << 31)) as i32),
                    round: (next() % 1024) as i32,
                    shift: (next() % 32) as i32,
                    multiplier: next() as i32,
                    affine_round: (next() % 1024) as i32,
                    affine_shift: (next() % 32) as i32,
                })
                .collect();
            let mut want = vals.clone();
            let mut want_clamps = 0u32;
            for (((v, a), b), g) in
                want.chunks_exact_mut(cg).zip(scale.chunks_exact(2 * cg)).zip(shift.chunks_exact(2 * cg)).zip(&groups)
            {
                want_clamps += portable(v, a, b, g, &silu);
            }
            let mut backup = std::vec![0i16; n];
            let got = norm_affine_silu(&mut vals, &scale, &shift, &groups, &silu, &mut backup).unwrap();
            assert_eq!(vals, want, "case {case}: {cg} x {ng}");
            assert_eq!(got, want_clamps, "case {case}: clamps");
            total += n as u64;
            clamped += u64::from(got);
        }
        // Both the clamping and the unclamped arithmetic were exercised.
        assert!(clamped > total / 20 && clamped < total, "{clamped} clamps of {total} values");
    }
}
