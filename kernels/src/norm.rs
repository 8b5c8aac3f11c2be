//! One row of a group norm: normalise, clamp, affine, clamp, SiLU. The arithmetic is the
//! core's (`tedi_core::norm`, whose reference defines it):
//!
//! - `d = count x - sum`, `z = clamp_i16((high_word(d low) + d + round) >> shift)` (the high
//!   word of `d (low + 2^32)`, i.e. of `d` times the reciprocal square root);
//! - `h = clamp_i16(((high_word(z a multiplier) + affine_round) >> affine_shift) + b)`;
//! - `y = T[i] + (((T[i + 1] - T[i]) frac + 32) >> 6)` with `u = h + 32768`, `i = u >> 6`,
//!   `frac = u & 63` (the SiLU table, 1025 entries, read as [`Silu`]'s pairs `(T[i], T[i + 1] -
//!   T[i])`, one word per entry).
//!
//! Every clamp that changes a value is counted. On Armv7E-M two passes keep every constant in
//! a register: the source row through normalise and affine (SMLABT, SMMLA, SSAT) into a
//! scratch row, then the table from the scratch row into the destination. A clamp is detected
//! by the Q flag after the first pass, before anything is written, and the row is then done by
//! the counting portable loop; so the source and destination may be the same row, and no
//! copy of either is made.

use crate::LengthMismatch;

/// A group's constants as the core computes them (the normaliser and the affine's high-word
/// requantiser).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NormParams {
    pub count: i32,
    pub sum: i32,
    /// The reciprocal square root minus 2^32 (in (-2^31, 0]).
    pub low: i32,
    pub round: i32,
    pub shift: i32,
    pub multiplier: i32,
    pub affine_round: i32,
    pub affine_shift: i32,
}

/// A group's constants, checked once ([`NormRow::new`]) and packed as the assembly reads them
/// (one `LDM` of seven words): `count << 16 | affine_shift` (a register shift reads the low
/// byte, `SMLABT` the high half), `-sum`, `low`, `round`, `shift`, `multiplier`,
/// `affine_round`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NormRow([i32; 7]);

impl NormRow {
    /// Every constant zero, for filling arrays before the real rows are known.
    pub const ZERO: NormRow = NormRow([0; 7]);

    /// `None` when the count is outside 0..=32767 (it multiplies as a halfword) or a shift
    /// outside 0..=31.
    pub const fn new(p: &NormParams) -> Option<NormRow> {
        let shifts = p.shift >= 0 && p.shift < 32 && p.affine_shift >= 0 && p.affine_shift < 32;
        if p.count < 0 || p.count > i16::MAX as i32 || !shifts {
            return None;
        }
        Some(NormRow([
            p.count << 16 | p.affine_shift,
            p.sum.wrapping_neg(),
            p.low,
            p.round,
            p.shift,
            p.multiplier,
            p.affine_round,
        ]))
    }

    pub const fn params(&self) -> NormParams {
        let [ca, neg_sum, low, round, shift, multiplier, affine_round] = self.0;
        NormParams {
            count: ca >> 16,
            sum: neg_sum.wrapping_neg(),
            low,
            round,
            shift,
            multiplier,
            affine_round,
            affine_shift: ca & 0xFF,
        }
    }
}

/// Entries of the SiLU table (`u >> 6` and the next, for `u < 2^16`).
pub const SILU_ENTRIES: usize = 1025;

/// The SiLU table as 1024 words `T[i] | (T[i + 1] - T[i]) << 16`: an entry and its step in one
/// load. Built at compile time ([`Silu::new`]) from a table whose steps fit an i16.
pub struct Silu([u32; SILU_ENTRIES - 1]);

impl Silu {
    /// `None` when a step `T[i + 1] - T[i]` does not fit an i16.
    pub const fn new(table: &[i16; SILU_ENTRIES]) -> Option<Silu> {
        let mut words = [0u32; SILU_ENTRIES - 1];
        let mut i = 0;
        while i < SILU_ENTRIES - 1 {
            let step = table[i + 1] as i32 - table[i] as i32;
            if step < i16::MIN as i32 || step > i16::MAX as i32 {
                return None;
            }
            words[i] = table[i] as u16 as u32 | (step as u32) << 16;
            i += 1;
        }
        Some(Silu(words))
    }

    /// SiLU of a clamped value (the table at `u = h + 32768`, interpolated).
    #[inline(always)]
    fn at(&self, h: i32) -> i16 {
        let u = (h + 32768) as usize;
        let w = self.0.get(u >> 6).copied().unwrap_or(0);
        let (t, step) = (w as u16 as i16 as i32, (w >> 16) as u16 as i16 as i32);
        (t + ((step * (u & 63) as i32 + 32) >> 6)) as i16
    }

    #[cfg(any(tedi_dsp, tedi_x86))]
    pub(crate) fn words(&self) -> &[u32; SILU_ENTRIES - 1] {
        &self.0
    }
}

/// The portable path, in place over one group.
fn portable(vals: &mut [i16], scale: &[u8], shift: &[u8], p: &NormParams, silu: &Silu) -> u32 {
    let mut clamps = 0u32;
    let mut clamp = |v: i32| {
        let c = v.clamp(i16::MIN as i32, i16::MAX as i32);
        clamps += u32::from(c != v);
        c
    };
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
        *v = silu.at(clamp(h));
    }
    clamps
}

/// Normalises, scales and applies SiLU to one row: the `n` values of `arena` from `src`, in
/// `groups.len()` groups of `n / groups.len()` channels (group `g` normalised by `groups[g]`),
/// written to `arena` from `dst` (`src` and `dst` may be equal, or overlap). `scale` and
/// `shift`: the affine's little-endian i16 per value. Returns the clamps counted.
///
/// `scratch` (at least `n` long, its contents irrelevant) is working memory for the assembly;
/// with a shorter one the portable loop runs.
///
/// # Errors
/// [`LengthMismatch`] when there are no groups or the row does not split into them, the affine
/// does not hold two bytes per value, or either row leaves `arena`; nothing is written then.
#[allow(clippy::too_many_arguments)]
pub fn norm_affine_silu(
    arena: &mut [i16],
    src: usize,
    dst: usize,
    n: usize,
    scale: &[u8],
    shift: &[u8],
    groups: &[NormRow],
    silu: &Silu,
    scratch: &mut [i16],
) -> Result<u32, LengthMismatch> {
    let bad = LengthMismatch { x0: n, x1: groups.len(), w: arena.len() };
    let cg = n.checked_div(groups.len()).ok_or(bad)?;
    let inside = |at: usize| at.checked_add(n).is_some_and(|e| e <= arena.len());
    if cg * groups.len() != n || scale.len() != 2 * n || shift.len() != 2 * n || !inside(src) || !inside(dst) {
        return Err(bad);
    }
    if cg == 0 {
        return Ok(0);
    }
    #[cfg(tedi_dsp)]
    if scratch.len() >= n {
        let args = dsp::Args {
            groups: groups.as_ptr(),
            group_bytes: 2 * cg,
            scale: scale.as_ptr(),
            shift: shift.as_ptr(),
            // Entry 512: the signed `h >> 6` indexes from here.
            silu: silu.words().as_ptr().wrapping_add(512),
            scratch: scratch.as_mut_ptr(),
        };
        let base = arena.as_mut_ptr();
        // SAFETY: the checks above gave groups of `cg` > 0 values that tile the `n` values,
        // two affine bytes per value, and both rows inside `arena`; `scratch` holds `n`
        // values and is not part of `arena` (two live borrows). The routine reads `n`
        // halfwords from the source row, `scale` and `shift` (halfword loads, allowed at any
        // address on the M4), one `NormRow` per group (seven words, word-aligned by
        // `repr(C)`), table words at `silu + (h >> 6)` for `h` in i16, i.e. entries 0..=1023
        // of the 1024; it writes `n` halfwords of `scratch`, then, only when no SSAT clamped,
        // `n` halfwords of the destination row; every shift is below 32 (`NormRow::new`). It
        // follows the AAPCS and touches no other memory (the Q flag it clears is not preserved
        // by the AAPCS, and Rust code does not read it).
        let clamped = unsafe { dsp::tedi_norm_affine_silu(base.add(src), base.add(dst), n, &args) };
        if clamped == 0 {
            return Ok(0);
        }
    }
    #[cfg(not(tedi_dsp))]
    let _ = scratch;
    if src != dst {
        arena.copy_within(src..src + n, dst);
    }
    let row = arena.get_mut(dst..dst + n).ok_or(bad)?;
    let mut clamps = 0u32;
    for (((v, a), b), g) in
        row.chunks_exact_mut(cg).zip(scale.chunks_exact(2 * cg)).zip(shift.chunks_exact(2 * cg)).zip(groups)
    {
        let p = g.params();
        #[cfg(tedi_x86)]
        if let Some(c) = crate::x86::norm_group(v, a, b, &p, silu, |v, a, b| portable(v, a, b, &p, silu)) {
            clamps = clamps.saturating_add(c);
            continue;
        }
        clamps = clamps.saturating_add(portable(v, a, b, &p, silu));
    }
    Ok(clamps)
}

#[cfg(tedi_dsp)]
mod dsp {
    /// Read by `tedi_norm_affine_silu` (offsets 0-20).
    #[repr(C)]
    pub struct Args {
        pub groups: *const super::NormRow,
        pub group_bytes: usize,
        pub scale: *const u8,
        pub shift: *const u8,
        pub silu: *const u32,
        pub scratch: *mut i16,
    }

    extern "C" {
        /// r0 = source row, r1 = destination row, r2 = count of values (> 0), r3 = the
        /// arguments. Returns 0, or 1 when an SSAT clamped a value: then only the scratch row
        /// was written.
        pub fn tedi_norm_affine_silu(src: *const i16, dst: *mut i16, n: usize, args: *const Args) -> u32;
    }

    // Pass 1, group by group, source to scratch: r0 source pointer, r1 the group's end, r2/r3
    // scale and shift pointers, r4-r10 the group's packed constants (one LDM), r11 the scratch
    // pointer, r12/lr temps. Stack: [0] destination, [4] scratch start, [8] table centre,
    // [12] source end, [16] next group's constants, [20] bytes per group, [24] n. Clamps are
    // not counted value by value: SSAT sets the sticky Q flag when it clamps (SMLABT would
    // too on an overflow, which the core's bounds rule out), cleared on entry and read after
    // pass 1. Pass 2, scratch to destination, two values a step after an odd one: the table
    // word at the centre plus `h >> 6` holds T[i] (low half) and its step (high half);
    // `h & 63` is `u & 63`.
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
        "movs r12, #0",
        "msr APSR_nzcvq, r12",
        "str r1, [sp, #0]",
        "add r1, r0, r2, lsl #1",
        "str r1, [sp, #12]",
        "str r2, [sp, #24]",
        "mov lr, r3",
        "ldr r12, [lr, #16]",
        "str r12, [sp, #8]",
        "ldr r12, [lr, #4]",
        "str r12, [sp, #20]",
        "ldr r11, [lr, #20]",
        "str r11, [sp, #4]",
        "ldr r2, [lr, #8]",
        "ldr r3, [lr, #12]",
        "ldr r12, [lr]",
        "0:",
        "ldm r12!, {{r4-r10}}",
        "str r12, [sp, #16]",
        "ldr r1, [sp, #20]",
        "add r1, r0, r1",
        "1:",
        "ldrsh r12, [r0], #2",
        "smlabt r12, r12, r4, r5",
        "smmla lr, r12, r6, r12",
        "add lr, lr, r7",
        "asr lr, lr, r8",
        "ssat r12, #16, lr",
        "ldrsh lr, [r2], #2",
        "smulbb r12, r12, lr",
        "smmla r12, r12, r9, r10",
        "asr r12, r12, r4",
        "ldrsh lr, [r3], #2",
        "add lr, r12, lr",
        "ssat r12, #16, lr",
        "strh r12, [r11], #2",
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
        "ldr r1, [sp, #0]",
        "ldr r2, [sp, #8]",
        "ldr r12, [sp, #24]",
        "add r3, r0, r12, lsl #1",
        "movs r6, #32",
        "tst r12, #1",
        "beq 2f",
        "ldrsh r4, [r0], #2",
        "asr r5, r4, #6",
        "and r4, r4, #63",
        "ldr r5, [r2, r5, lsl #2]",
        "smlatb r4, r5, r4, r6",
        "sxth r5, r5",
        "add r5, r5, r4, asr #6",
        "strh r5, [r1], #2",
        "2:",
        "cmp r0, r3",
        "bhs 4f",
        "3:",
        "ldrsh r4, [r0], #2",
        "ldrsh r7, [r0], #2",
        "asr r5, r4, #6",
        "and r4, r4, #63",
        "asr r8, r7, #6",
        "and r7, r7, #63",
        "ldr r5, [r2, r5, lsl #2]",
        "ldr r8, [r2, r8, lsl #2]",
        "smlatb r4, r5, r4, r6",
        "smlatb r7, r8, r7, r6",
        "sxth r5, r5",
        "sxth r8, r8",
        "add r5, r5, r4, asr #6",
        "add r8, r8, r7, asr #6",
        "strh r5, [r1], #2",
        "strh r8, [r1], #2",
        "cmp r0, r3",
        "blo 3b",
        "4:",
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
    use crate::tests::xorshift;
    use std::vec::Vec;

    /// A table of small random steps (SiLU's own are below 80).
    fn walk_table(next: &mut impl FnMut() -> u64) -> [i16; SILU_ENTRIES] {
        let mut t = [0i16; SILU_ENTRIES];
        let mut v = -8000i32;
        for e in t.iter_mut() {
            v = (v + (next() % 4001) as i32 - 1800).clamp(i16::MIN as i32, i16::MAX as i32);
            *e = v as i16;
        }
        t
    }

    fn params() -> NormParams {
        NormParams {
            count: 512,
            sum: 0,
            low: -(1 << 30),
            round: 1,
            shift: 2,
            multiplier: 1 << 30,
            affine_round: 0,
            affine_shift: 3,
        }
    }

    #[test]
    fn refuses_wide_counts_and_shifts_steep_tables_and_rows_that_do_not_fit() {
        let p = params();
        assert!(NormRow::new(&p).is_some());
        for bad in [
            NormParams { shift: 32, ..p },
            NormParams { affine_shift: 32, ..p },
            NormParams { shift: -1, ..p },
            NormParams { count: 1 << 15, ..p },
            NormParams { count: -1, ..p },
        ] {
            assert_eq!(NormRow::new(&bad), None, "{bad:?}");
        }
        let mut steep = [0i16; SILU_ENTRIES];
        steep[700] = 20000;
        steep[701] = -20000;
        assert!(Silu::new(&steep).is_none(), "a step of -40000");
        let silu = Silu::new(&[0; SILU_ENTRIES]).unwrap();
        let g = NormRow::new(&p).unwrap();
        let mut a = [1i16, 2, 3, 4, 5, 6];
        let mut s = [0i16; 4];
        assert!(norm_affine_silu(&mut a, 0, 0, 4, &[0; 6], &[0; 8], &[g, g], &silu, &mut s).is_err());
        assert!(norm_affine_silu(&mut a, 0, 0, 4, &[0; 8], &[0; 8], &[g, g, g], &silu, &mut s).is_err(), "3 groups");
        assert!(norm_affine_silu(&mut a, 0, 0, 4, &[0; 8], &[0; 8], &[], &silu, &mut s).is_err(), "no groups");
        assert!(norm_affine_silu(&mut a, 0, 3, 4, &[0; 8], &[0; 8], &[g, g], &silu, &mut s).is_err(), "dst leaves");
        assert!(norm_affine_silu(&mut a, 3, 0, 4, &[0; 8], &[0; 8], &[g, g], &silu, &mut s).is_err(), "src leaves");
        assert_eq!(a, [1, 2, 3, 4, 5, 6], "nothing written on a refusal");
        assert!(
            norm_affine_silu(&mut a, 0, 2, 4, &[0; 8], &[0; 8], &[g, g], &silu, &mut s).is_ok(),
            "overlapping rows"
        );
    }

    #[test]
    fn packed_rows_and_table_words_give_back_what_they_were_built_from() {
        let mut next = xorshift(0x1234_5678_9ABC_DEF1);
        for _ in 0..1000 {
            let p = NormParams {
                count: (next() % 32768) as i32,
                sum: next() as i32,
                low: next() as i32,
                round: next() as i32,
                shift: (next() % 32) as i32,
                multiplier: next() as i32,
                affine_round: next() as i32,
                affine_shift: (next() % 32) as i32,
            };
            assert_eq!(NormRow::new(&p).map(|r| r.params()), Some(p));
        }
        let table = walk_table(&mut next);
        let silu = Silu::new(&table).unwrap();
        for h in i16::MIN..=i16::MAX {
            let u = (h as i32 + 32768) as usize;
            let (a, b) = (table[u >> 6] as i32, table[(u >> 6) + 1] as i32);
            assert_eq!(silu.at(h as i32), (a + (((b - a) * (u & 63) as i32 + 32) >> 6)) as i16, "h {h}");
        }
    }

    /// The entry point (AVX2 on an x86_64 host that has it, the assembly on the part) against
    /// the portable loop: random rows of group sizes 1 to 40 (whole eights and tails), random
    /// parameters across their ranges with clamps on both sides, a random table; the source
    /// and destination rows the same, apart, or overlapping either way.
    #[test]
    fn the_fast_paths_equal_the_portable_loop_value_for_value_and_clamp_for_clamp() {
        let mut next = xorshift(0x9E37_79B9_7F4A_7C15);
        let silu = Silu::new(&walk_table(&mut next)).unwrap();
        let (mut total, mut clamped) = (0u64, 0u64);
        for case in 0..3000 {
            let cg = 1 + (next() % 40) as usize;
            let ng = 1 + (next() % 4) as usize;
            let n = cg * ng;
            let mut arena: Vec<i16> = (0..3 * n).map(|_| next() as i16).collect();
            let src = n;
            let dst = match case % 4 {
                0 => src,
                1 => (next() % (2 * n as u64 + 1)) as usize,
                2 => src + 1 + (next() % n as u64) as usize,
                _ => src - 1 - (next() % n as u64) as usize,
            };
            let scale: Vec<u8> = (0..2 * n).map(|_| next() as u8).collect();
            let shift: Vec<u8> = (0..2 * n).map(|_| next() as u8).collect();
            let params: Vec<NormParams> = (0..ng)
                .map(|_| NormParams {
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
            let groups: Vec<NormRow> = params.iter().map(|p| NormRow::new(p).unwrap()).collect();
            let mut row = arena[src..src + n].to_vec();
            let mut want_clamps = 0u32;
            for (((v, a), b), p) in
                row.chunks_exact_mut(cg).zip(scale.chunks_exact(2 * cg)).zip(shift.chunks_exact(2 * cg)).zip(&params)
            {
                want_clamps += portable(v, a, b, p, &silu);
            }
            let mut want = arena.clone();
            want[dst..dst + n].copy_from_slice(&row);
            let mut scratch = std::vec![0i16; n];
            let got = norm_affine_silu(&mut arena, src, dst, n, &scale, &shift, &groups, &silu, &mut scratch).unwrap();
            assert_eq!(arena, want, "case {case}: {cg} x {ng}, {src} -> {dst}");
            assert_eq!(got, want_clamps, "case {case}: clamps");
            total += n as u64;
            clamped += u64::from(got);
        }
        // Both the clamping and the unclamped arithmetic were exercised.
        assert!(clamped > total / 20 && clamped < total, "{clamped} clamps of {total} values");
    }
}
