//! Three output channels x two positions: `acc[2 o + p] += sum_i w_o[i] x_p[i]`.
//!
//! Register blocking: each activation pair is loaded once for three output channels and each
//! weight pair once for two positions, so one step of two inputs is 2 activation loads, one
//! `LDM` of three weight pairs and six `SMLAD` (12 multiply-accumulates in 9 instructions).
//! Three channels (not four) because 6 accumulators, 2 activation words, 3 weight words and 3
//! pointers are the 14 registers Thumb code has; the loop bound lives on the stack.
//!
//! Weights are pre-widened to i16 and packed ([`crate::widen`], [`packed_index`]) in the
//! layout the build's kernel reads: on Armv7E-M interleaved per input pair `i` as the words
//! `(w_0[2i], w_0[2i+1])`, `(w_1[2i], w_1[2i+1])`, `(w_2[2i], w_2[2i+1])`; in the portable
//! build channel by channel (`w_0`, then `w_1`, then `w_2`), so each sum is a dot product of
//! two contiguous slices, which compilers vectorise. Either way a fan-in of `n` takes `3 n`.
//!
//! Arithmetic: every product and sum wraps modulo 2^32 (as `SMLAD` does); the core's blob
//! parser bounds `|bias| + 127 * 32768 * fan_in` below `i32::MAX`, so nothing wraps in use.

use crate::LengthMismatch;

/// Output channels per call.
pub const OUTS: usize = 3;

/// Where weight `f` of output channel `o` lives in a packed fan-in of `fan` weights.
#[inline(always)]
pub const fn packed_index(o: usize, f: usize, fan: usize) -> usize {
    if crate::PACKED_BY_PAIR {
        (f / 2) * 2 * OUTS + 2 * o + f % 2
    } else {
        o * fan + f
    }
}

/// `sum w x` over the common length, written as pairs so the compiler vectorises it (or uses
/// SMLAD on Cortex-M), in wrapping arithmetic: the portable kernels' and the core's reference
/// conv's one dot product.
#[inline]
pub fn dot16(w: &[i16], x: &[i16]) -> i32 {
    let mut acc = 0i32;
    for (a, b) in w.chunks_exact(2).zip(x.chunks_exact(2)) {
        if let (&[a0, a1], &[b0, b1]) = (a, b) {
            acc = acc.wrapping_add((a0 as i32 * b0 as i32).wrapping_add(a1 as i32 * b1 as i32));
        }
    }
    for (a, b) in w.chunks_exact(2).remainder().iter().zip(x.chunks_exact(2).remainder()) {
        acc = acc.wrapping_add(*a as i32 * *b as i32);
    }
    acc
}

/// The portable path over the portable layout; the same sums, in the same wrapping arithmetic,
/// as the assembly (tested against naive sums here and against the core's reference conv).
fn mac_3x2_portable(acc: &mut [i32; 6], x0: &[i16], x1: &[i16], w: &[i16], fan: usize, offset: usize) {
    let n = x0.len();
    #[cfg(tedi_x86)]
    {
        let wo = |o: usize| w.get(packed_index(o, offset, fan)..packed_index(o, offset, fan) + n).unwrap_or(&[]);
        if crate::x86::mac_3x2(acc, x0, x1, [wo(0), wo(1), wo(2)]).is_some() {
            return;
        }
    }
    for (o, pair) in acc.chunks_exact_mut(2).enumerate() {
        let start = packed_index(o, offset, fan);
        if let (Some(wo), [a0, a1]) = (w.get(start..start + n), pair) {
            *a0 = a0.wrapping_add(dot16(wo, x0));
            *a1 = a1.wrapping_add(dot16(wo, x1));
        }
    }
}

fn check(x0: &[i16], x1: &[i16], w: &[i16], fan: usize, offset: usize) -> Result<(), LengthMismatch> {
    let n = x0.len();
    if x1.len() == n && n % 2 == 0 && offset % 2 == 0 && offset + n <= fan && w.len() == OUTS * fan {
        Ok(())
    } else {
        Err(LengthMismatch { x0: n, x1: x1.len(), w: w.len() })
    }
}

/// `acc[2 o + p] += sum_i w_o[offset + i] x_p[i]` for `o` in 0..3, `p` in 0..2: the taps
/// `offset..offset + len` of a packed fan-in of `fan` weights (`w.len() == 3 fan`), with `x0`,
/// `x1` of one even length `len`. The assembly runs where the slices are 4-byte aligned;
/// otherwise the portable loop does (the portable layout then: see [`packed_index`]).
///
/// # Errors
/// [`LengthMismatch`] when the lengths do not fit together; `acc` is left unchanged.
#[inline]
pub fn mac_3x2(
    acc: &mut [i32; 6],
    x0: &[i16],
    x1: &[i16],
    w: &[i16],
    fan: usize,
    offset: usize,
) -> Result<(), LengthMismatch> {
    check(x0, x1, w, fan, offset)?;
    #[cfg(tedi_dsp)]
    {
        let w = w.get(OUTS * offset..OUTS * (offset + x0.len())).unwrap_or(&[]);
        let aligned = |p: *const i16| p as usize % 4 == 0;
        if aligned(x0.as_ptr()) && aligned(x1.as_ptr()) && aligned(w.as_ptr()) && w.len() == OUTS * x0.len() {
            if !x0.is_empty() {
                // SAFETY: `check` gave x0.len() == x1.len() == 2 * pairs, and `w` is the
                // 6 * pairs interleaved weights of these taps (length checked just above), so
                // the kernel's reads (pairs words from x0 and x1, 3 * pairs words from w) stay
                // inside the slices; all three are 4-byte aligned for its word loads; `acc` is a
                // valid, exclusive `[i32; 6]`. The routine follows the AAPCS (saves r4-r11, keeps
                // the stack 8-byte aligned) and touches no other memory.
                unsafe { dsp::tedi_mac_3x2(acc.as_mut_ptr(), x0.as_ptr(), x1.as_ptr(), w.as_ptr(), x0.len() / 2) };
            }
            return Ok(());
        }
        // Misaligned: the interleaved layout summed without the assembly.
        for (i, (a, b)) in x0.chunks_exact(2).zip(x1.chunks_exact(2)).enumerate() {
            for (o, pair) in acc.chunks_exact_mut(2).enumerate() {
                let k = 6 * i + 2 * o;
                if let (Some(&[u, v]), [p0, p1], &[a0, a1], &[b0, b1]) = (w.get(k..k + 2), pair, a, b) {
                    *p0 = p0.wrapping_add((u as i32 * a0 as i32).wrapping_add(v as i32 * a1 as i32));
                    *p1 = p1.wrapping_add((u as i32 * b0 as i32).wrapping_add(v as i32 * b1 as i32));
                }
            }
        }
        return Ok(());
    }
    #[allow(unreachable_code)]
    {
        mac_3x2_portable(acc, x0, x1, w, fan, offset);
        Ok(())
    }
}

/// A run of position pairs at a constant stride, for [`mac_3x2_rows`]: pair `i` reads
/// `len` activations from `start + i * step` (position 0) and from `start + i * step + x1`
/// (position 1), all offsets in i16 elements of the activation slice.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rows {
    pub start: usize,
    pub x1: isize,
    pub step: usize,
    pub count: usize,
    pub len: usize,
}

impl Rows {
    /// The element range pair `i` reads for one position (offset `extra` from its x0).
    fn range(&self, i: usize, extra: isize) -> Option<(usize, usize)> {
        let a = (self.start + i * self.step) as isize + extra;
        (a >= 0).then(|| (a as usize, a as usize + self.len))
    }

    /// Every read inside `x` (the reads are linear in `i`: the first and the last pair bound them).
    fn fits(&self, x: &[i16]) -> bool {
        let last = self.count.saturating_sub(1);
        [self.range(0, 0), self.range(0, self.x1), self.range(last, 0), self.range(last, self.x1)]
            .iter()
            .all(|r| r.is_some_and(|(_, end)| end <= x.len()))
    }
}

/// For each pair `i` of `rows`: `acc[6 i + 2 o + p] = sum_j w_o[j] x_p[j]` (overwritten, not
/// accumulated: the caller adds the bias), with `w` the packed fan-in of `len`. One call
/// covers a whole row of a layer's positions, so the per-call cost is paid once per row.
///
/// # Errors
/// [`LengthMismatch`] when `acc` is not `6 x count`, `w` not `3 x len`, `len` odd, or a read
/// would leave `x`; nothing is written then.
pub fn mac_3x2_rows(acc: &mut [i32], x: &[i16], rows: Rows, w: &[i16]) -> Result<(), LengthMismatch> {
    if acc.len() != 6 * rows.count || w.len() != OUTS * rows.len || rows.len % 2 != 0 || !rows.fits(x) {
        return Err(LengthMismatch { x0: rows.len, x1: x.len(), w: w.len() });
    }
    if rows.count == 0 {
        return Ok(());
    }
    #[cfg(tedi_dsp)]
    {
        let aligned = |p: usize| p % 4 == 0;
        let base = x.as_ptr() as usize;
        let even = |v: isize| v % 2 == 0;
        if rows.len > 0
            && aligned(base)
            && aligned(w.as_ptr() as usize)
            && even(rows.start as isize)
            && even(rows.x1)
            && even(rows.step as isize)
        {
            let p = dsp::RowsArgs {
                pairs: rows.len / 2,
                x1_bytes: 2 * rows.x1,
                step_bytes: 2 * rows.step,
                count: rows.count,
            };
            // SAFETY: `fits` checked that pair 0 and pair count-1 read inside `x` for both
            // positions, and the reads of the pairs between lie between those (linear in i);
            // `start`, `x1` and `step` are even and `x` and `w` 4-byte aligned, so every word
            // load is aligned; `w` holds 3 x len values and `acc` 6 x count (checked above). The
            // routine follows the AAPCS and writes nothing but `acc`.
            unsafe { dsp::tedi_mac_3x2_rows(acc.as_mut_ptr(), x.as_ptr().add(rows.start), w.as_ptr(), &p) };
            return Ok(());
        }
    }
    #[cfg(tedi_x86)]
    if w.len() == OUTS * rows.len && !crate::PACKED_BY_PAIR && crate::x86::rows_3x2(acc, x, &rows, w) {
        return Ok(());
    }
    for (i, a) in acc.chunks_exact_mut(6).enumerate() {
        let (Some((a0, e0)), Some((a1, e1))) = (rows.range(i, 0), rows.range(i, rows.x1)) else { continue };
        let mut sums = [0i32; 6];
        if let (Some(x0), Some(x1)) = (x.get(a0..e0), x.get(a1..e1)) {
            mac_3x2(&mut sums, x0, x1, w, rows.len, 0)?;
        }
        a.copy_from_slice(&sums);
    }
    Ok(())
}

/// Where [`mac_3x2_rows_store`] writes: pair `i`'s outputs for position 0 start at element
/// `out + i * step` of the arena, those for position 1 `b` elements further; three channels each.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Store {
    pub out: usize,
    pub b: usize,
    pub step: usize,
}

/// Per output channel `[bias, multiplier, round, shift]`: the output is
/// `clamp_i16((high_word((acc + bias) * multiplier) + round) >> shift)`, the core's
/// requantisation on the high word (`tedi_core::fixed::HighWord`); `shift` in 0..=31.
pub type Requant3 = [[i32; 4]; OUTS];

#[inline(always)]
fn requant_one(acc: i32, extra: i32, q: &[i32; 4], sat: &mut u32) -> i16 {
    let [bias, m, round, shift] = *q;
    let high = ((acc.wrapping_add(bias) as i64 * m as i64) >> 32) as i32;
    let v = (high.wrapping_add(round) >> (shift as u32 & 31)).wrapping_add(extra);
    let c = v.clamp(i16::MIN as i32, i16::MAX as i32);
    *sat += u32::from(c != v);
    c as i16
}

/// [`mac_3x2_rows`] with the requantisation and the store fused: each pair's six sums are
/// requantised by `q`, a residual term `extra[6 i + 2 o + p]` is added when given (a skip
/// path's requantised value; the caller keeps `|term| <= 2^30`, so the i32 sum cannot wrap),
/// then the value is clamped and written to the arena as [`Store`] says. Returns the number
/// of clamped outputs. The activations and the outputs live in one arena and must not overlap.
///
/// # Errors
/// [`LengthMismatch`] for the same shape errors as [`mac_3x2_rows`], when `extra` is not
/// `6 x count` long, and when a write would leave the arena or the written range overlaps the
/// rows read; nothing is written then.
pub fn mac_3x2_rows_store(
    arena: &mut [i16],
    rows: Rows,
    store: Store,
    w: &[i16],
    q: &Requant3,
    extra: Option<&[i32]>,
) -> Result<u32, LengthMismatch> {
    let bad = LengthMismatch { x0: rows.len, x1: arena.len(), w: w.len() };
    if w.len() != OUTS * rows.len
        || rows.len % 2 != 0
        || !rows.fits(arena)
        || extra.is_some_and(|e| e.len() != 6 * rows.count)
    {
        return Err(bad);
    }
    if rows.count == 0 {
        return Ok(0);
    }
    let last = rows.count - 1;
    let (y0, y1) = (store.out, store.out + last * store.step + store.b + OUTS);
    let (x0, x1) = match (rows.range(0, 0), rows.range(0, rows.x1), rows.range(last, 0), rows.range(last, rows.x1)) {
        (Some(a), Some(b), Some(c), Some(d)) => (a.0.min(b.0).min(c.0).min(d.0), a.1.max(b.1).max(c.1).max(d.1)),
        _ => return Err(bad),
    };
    if y1 > arena.len() || (y0 < x1 && x0 < y1) {
        return Err(bad);
    }
    #[cfg(tedi_dsp)]
    {
        let even = |v: usize| v % 2 == 0;
        let base = arena.as_mut_ptr() as usize;
        if base % 4 == 0
            && w.as_ptr() as usize % 4 == 0
            && even(rows.start)
            && rows.x1 % 2 == 0
            && even(rows.step)
            && q.iter().all(|c| (0..32).contains(&c[3]))
        {
            let p = dsp::RowsStoreArgs {
                pairs: rows.len / 2,
                x1_bytes: 2 * rows.x1,
                step_bytes: 2 * rows.step,
                count: rows.count,
                // SAFETY (pointer arithmetic only): `out` is inside the arena (checked: y1 <= len).
                out: unsafe { arena.as_mut_ptr().add(store.out) },
                b_bytes: 2 * store.b,
                out_step_bytes: 2 * store.step,
                q: q.as_ptr().cast(),
                extra: extra.map_or(core::ptr::null(), |e| e.as_ptr()),
            };
            // SAFETY: the reads are those of `mac_3x2_rows` (bounds, alignment and lengths
            // checked the same way), plus 6 x count words of `extra` when given (its length
            // checked above; an i32 slice is 4-byte aligned); the writes are 3 halfwords at
            // out + i * step and at out + i * step + b for every pair, inside the arena
            // (y1 <= len) and disjoint from every read (checked; `extra` is a separate borrow),
            // so no Rust reference sees them change; `q` is 12 words. The routines follow the
            // AAPCS and write nothing else.
            let x = unsafe { arena.as_ptr().add(rows.start) };
            return Ok(unsafe {
                if extra.is_some() {
                    dsp::tedi_mac_3x2_rows_store_add(x, w.as_ptr(), &p)
                } else {
                    dsp::tedi_mac_3x2_rows_store(x, w.as_ptr(), &p)
                }
            });
        }
    }
    let mut sat = 0u32;
    // The sums of up to 32 pairs at a time as `mac_3x2_rows` forms them, then their stores.
    let mut chunk = [0i32; 6 * 32];
    for i in 0..rows.count {
        if i % 32 == 0 {
            let k = (rows.count - i).min(32);
            let part = Rows { start: rows.start + i * rows.step, count: k, ..rows };
            mac_3x2_rows(chunk.get_mut(..6 * k).unwrap_or(&mut []), arena, part, w)?;
        }
        let sums = chunk.get(6 * (i % 32)..6 * (i % 32) + 6).unwrap_or(&[0; 6]);
        let e = extra.and_then(|e| e.get(6 * i..6 * i + 6)).unwrap_or(&[0; 6]);
        let o = store.out + i * store.step;
        for (p, start) in [o, o + store.b].into_iter().enumerate() {
            if let Some(out) = arena.get_mut(start..start + OUTS) {
                for (k, (d, c)) in out.iter_mut().zip(q).enumerate() {
                    let (s, t) = (sums.get(2 * k + p), e.get(2 * k + p));
                    *d = requant_one(s.copied().unwrap_or(0), t.copied().unwrap_or(0), c, &mut sat);
                }
            }
        }
    }
    Ok(sat)
}

#[cfg(tedi_dsp)]
mod dsp {
    /// The run's shape, read by `tedi_mac_3x2_rows` (field offsets 0, 4, 8, 12).
    #[repr(C)]
    pub struct RowsArgs {
        pub pairs: usize,
        pub x1_bytes: isize,
        pub step_bytes: usize,
        pub count: usize,
    }

    /// The fused run's shape and output, read by the `tedi_mac_3x2_rows_store` routines
    /// (offsets 0..32).
    #[repr(C)]
    pub struct RowsStoreArgs {
        pub pairs: usize,
        pub x1_bytes: isize,
        pub step_bytes: usize,
        pub count: usize,
        pub out: *mut i16,
        pub b_bytes: usize,
        pub out_step_bytes: usize,
        pub q: *const i32,
        /// 6 x count residual terms, or null (`tedi_mac_3x2_rows_store` ignores it).
        pub extra: *const i32,
    }

    extern "C" {
        /// r0 = x0 of pair 0, r1 = w, r2 = the run and its output; returns the clamps.
        pub fn tedi_mac_3x2_rows_store(x: *const i16, w: *const i16, args: *const RowsStoreArgs) -> u32;
        /// The same, adding `extra` (not null) to each requantised value before the clamp.
        pub fn tedi_mac_3x2_rows_store_add(x: *const i16, w: *const i16, args: *const RowsStoreArgs) -> u32;
        /// r0 = acc (6 x i32), r1 = x0, r2 = x1, r3 = w, [sp] = pairs (> 0).
        pub fn tedi_mac_3x2(acc: *mut i32, x0: *const i16, x1: *const i16, w: *const i16, pairs: usize);
        /// r0 = acc (6 x count i32), r1 = x0 of pair 0, r2 = w, r3 = the run (pairs, count > 0).
        pub fn tedi_mac_3x2_rows(acc: *mut i32, x: *const i16, w: *const i16, args: *const RowsArgs);
    }

    /// One step of the inner loop: two activation pairs, three weight pairs, six SMLAD
    /// (12 multiply-accumulates in 9 instructions); shared by the three routines.
    macro_rules! mac_step {
        () => {
            "ldr r10, [r1], #4\n\
             ldr r11, [r2], #4\n\
             ldm r3!, {{r0, r12, lr}}\n\
             smlad r4, r0, r10, r4\n\
             smlad r5, r0, r11, r5\n\
             smlad r6, r12, r10, r6\n\
             smlad r7, r12, r11, r7\n\
             smlad r8, lr, r10, r8\n\
             smlad r9, lr, r11, r9"
        };
    }

    /// One pair's six sums in r4-r9, for the rows routines (their stack: [0] end of the 16-step
    /// part, [4] end of x0, [12] w, [16] x0 of this pair, [24] x1 - x0, [32] bytes of one
    /// run, [36] bytes of its 16-step part): set the pointers and ends, clear the sums, run the
    /// 16-step loop, then the single steps.
    macro_rules! pair_sums {
        () => {
            concat!(
                "ldr r1, [sp, #16]\n",
                "ldr r2, [sp, #24]\n",
                "add r2, r1, r2\n",
                "ldr r3, [sp, #12]\n",
                "ldr r10, [sp, #32]\n",
                "add r10, r1, r10\n",
                "str r10, [sp, #4]\n",
                "ldr r10, [sp, #36]\n",
                "add r10, r1, r10\n",
                "str r10, [sp]\n",
                "movs r4, #0\n",
                "movs r5, #0\n",
                "movs r6, #0\n",
                "movs r7, #0\n",
                "mov r8, r4\n",
                "mov r9, r4\n",
                "cmp r1, r10\n",
                "bhs 3f\n",
                "2:\n",
                ".rept 16\n",
                mac_step!(),
                "\n.endr\n",
                "ldr r10, [sp]\n",
                "cmp r1, r10\n",
                "blo 2b\n",
                "3:\n",
                "ldr r10, [sp, #4]\n",
                "cmp r1, r10\n",
                "bhs 5f\n",
                "4:\n",
                mac_step!(),
                "\n",
                "ldr r10, [sp, #4]\n",
                "cmp r1, r10\n",
                "blo 4b"
            )
        };
    }

    /// The rows routines' step to the next pair: its x0 (stack [16]) moves by the step ([28]),
    /// the pairs left ([20]) go down by one, and the loop at `1:` runs again while any are left.
    macro_rules! next_pair {
        () => {
            "ldr r0, [sp, #16]\n\
             ldr r10, [sp, #28]\n\
             add r0, r0, r10\n\
             str r0, [sp, #16]\n\
             ldr r0, [sp, #20]\n\
             subs r0, r0, #1\n\
             str r0, [sp, #20]\n\
             bne 1b"
        };
    }

    /// From the pair count at `[$args]`: the bytes of one run to [sp, #32] and of its 16-step
    /// part to [sp, #36], for `pair_sums`.
    macro_rules! run_bytes {
        ($args:literal) => {
            concat!(
                "ldr r4, [",
                $args,
                "]\n",
                "lsl r5, r4, #2\n",
                "str r5, [sp, #32]\n",
                "bic r4, r4, #15\n",
                "lsl r4, r4, #2\n",
                "str r4, [sp, #36]"
            )
        };
    }

    /// Requantises, clamps (counted in r12) and stores one sum register, for the
    /// `tedi_mac_3x2_rows_store` routines: r0 walks the channels' [bias, multiplier, round,
    /// shift], lr the output. `add` also adds the pair's residual term at byte `$off` of the
    /// terms pointer in [sp, #60] (r1 is free once the bias is added).
    macro_rules! store_sum {
        ($kind:ident, $r:literal, $off:literal) => {
            concat!(
                "ldm r0!, {{r1, r2, r3, r10}}\n",
                "add ",
                $r,
                ", ",
                $r,
                ", r1\n",
                "smmla ",
                $r,
                ", ",
                $r,
                ", r2, r3\n",
                "asr ",
                $r,
                ", ",
                $r,
                ", r10\n",
                add_extra!($kind, $r, $off),
                "ssat r11, #16, ",
                $r,
                "\n",
                "cmp r11, ",
                $r,
                "\n",
                "it ne\n",
                "addne r12, r12, #1\n",
                "strh r11, [lr], #2"
            )
        };
    }

    macro_rules! add_extra {
        (plain, $r:literal, $off:literal) => {
            ""
        };
        (add, $r:literal, $off:literal) => {
            concat!("ldr r1, [sp, #60]\n", "ldr r1, [r1, #", $off, "]\n", "add ", $r, ", ", $r, ", r1\n")
        };
    }

    /// After a pair's stores, the `add` routine moves its terms pointer to the next pair.
    macro_rules! next_extra {
        (plain) => {
            ""
        };
        (add) => {
            "ldr r1, [sp, #60]\nadd r1, r1, #24\nstr r1, [sp, #60]"
        };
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
        mac_step!(),
        ".endr",
        "ldr r10, [sp]",
        "cmp r1, r10",
        "blo 1b",
        "2:",
        "ldr r10, [sp, #4]",
        "cmp r1, r10",
        "bhs 4f",
        "3:",
        mac_step!(),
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

    // The same inner loop (unrolled 16 times: rows are long), run for `count` position pairs.
    // Stack: [0] end of the 16-step part,
    // [4] end of x0, [8] acc, [12] w, [16] x0 of this pair, [20] pairs left, [24] x1 - x0,
    // [28] step, [32] bytes of one run, [36] bytes of its 16-step part (44 with padding).
    core::arch::global_asm!(
        ".section .text.tedi_mac_3x2_rows,\"ax\",%progbits",
        ".syntax unified",
        ".thumb",
        ".global tedi_mac_3x2_rows",
        ".type tedi_mac_3x2_rows,%function",
        ".p2align 2",
        ".thumb_func",
        "tedi_mac_3x2_rows:",
        "push {{r4-r11, lr}}",
        "sub sp, sp, #44",
        "str r0, [sp, #8]",
        "str r2, [sp, #12]",
        "str r1, [sp, #16]",
        "ldr r4, [r3, #4]",
        "str r4, [sp, #24]",
        "ldr r4, [r3, #8]",
        "str r4, [sp, #28]",
        "ldr r4, [r3, #12]",
        "str r4, [sp, #20]",
        run_bytes!("r3"),
        "1:",
        pair_sums!(),
        "5:",
        "ldr r0, [sp, #8]",
        "stm r0!, {{r4-r9}}",
        "str r0, [sp, #8]",
        next_pair!(),
        "add sp, sp, #44",
        "pop {{r4-r11, pc}}",
        ".size tedi_mac_3x2_rows, . - tedi_mac_3x2_rows",
    );

    // The rows loop with the requantisation fused: after a pair's sums, for each channel
    // `LDM` its [bias, multiplier, round, shift], add, SMMLA (high word plus round), shift,
    // (`add`: plus the residual term), SSAT to i16 (a changed value counts a clamp) and store.
    // Stack: as `tedi_mac_3x2_rows` (no acc pointer) plus [40] q, [44] clamps, [48] output of
    // position 0, [52] position 1's offset, [56] output step, [60] terms (68 bytes with
    // padding).
    macro_rules! rows_store_routine {
        ($name:literal, $kind:ident) => {
            core::arch::global_asm!(
                concat!(".section .text.", $name, ",\"ax\",%progbits"),
                ".syntax unified",
                ".thumb",
                concat!(".global ", $name),
                concat!(".type ", $name, ",%function"),
                ".p2align 2",
                ".thumb_func",
                concat!($name, ":"),
                "push {{r4-r11, lr}}",
                "sub sp, sp, #68",
                "str r1, [sp, #12]",
                "str r0, [sp, #16]",
                "ldr r4, [r2, #4]",
                "str r4, [sp, #24]",
                "ldr r4, [r2, #8]",
                "str r4, [sp, #28]",
                "ldr r4, [r2, #12]",
                "str r4, [sp, #20]",
                "ldr r4, [r2, #16]",
                "str r4, [sp, #48]",
                "ldr r4, [r2, #20]",
                "str r4, [sp, #52]",
                "ldr r4, [r2, #24]",
                "str r4, [sp, #56]",
                "ldr r4, [r2, #28]",
                "str r4, [sp, #40]",
                "ldr r4, [r2, #32]",
                "str r4, [sp, #60]",
                "movs r4, #0",
                "str r4, [sp, #44]",
                run_bytes!("r2"),
                "1:",
                pair_sums!(),
                "5:",
                "ldr r0, [sp, #40]",
                "ldr r12, [sp, #44]",
                "ldr lr, [sp, #48]",
                store_sum!($kind, "r4", "0"),
                store_sum!($kind, "r6", "8"),
                store_sum!($kind, "r8", "16"),
                "ldr r0, [sp, #40]",
                "ldr lr, [sp, #48]",
                "ldr r1, [sp, #52]",
                "add lr, lr, r1",
                store_sum!($kind, "r5", "4"),
                store_sum!($kind, "r7", "12"),
                store_sum!($kind, "r9", "20"),
                next_extra!($kind),
                "str r12, [sp, #44]",
                "ldr r0, [sp, #48]",
                "ldr r1, [sp, #56]",
                "add r0, r0, r1",
                "str r0, [sp, #48]",
                next_pair!(),
                "ldr r0, [sp, #44]",
                "add sp, sp, #68",
                "pop {{r4-r11, pc}}",
                concat!(".size ", $name, ", . - ", $name),
            );
        };
    }

    rows_store_routine!("tedi_mac_3x2_rows_store", plain);
    rows_store_routine!("tedi_mac_3x2_rows_store_add", add);
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec;
    use std::vec::Vec;

    fn naive(acc: &mut [i32; 6], x0: &[i16], x1: &[i16], w: &[i16]) {
        let fan = x0.len();
        for i in 0..fan {
            for o in 0..3 {
                let wv = w[packed_index(o, i, fan)] as i64;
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
            mac_3x2(&mut a, &x0, &x1, &w, n, 0).unwrap();
            naive(&mut b, &x0, &x1, &w);
            assert_eq!(a, b, "n = {n}");
            // Two halves as taps of one packed fan-in give the same sums.
            if n >= 4 && n % 4 == 0 {
                let mut c = start;
                mac_3x2(&mut c, &x0[..n / 2], &x1[..n / 2], &w, n, 0).unwrap();
                mac_3x2(&mut c, &x0[n / 2..], &x1[n / 2..], &w, n, n / 2).unwrap();
                assert_eq!(c, b, "n = {n} in two taps");
            }
        }
        // Extremes: every product at its largest magnitude.
        let x = [i16::MIN; 8];
        let w = [-254i16; 24];
        let mut a = [0; 6];
        let mut b = [0; 6];
        mac_3x2(&mut a, &x, &x, &w, 8, 0).unwrap();
        naive(&mut b, &x, &x, &w);
        assert_eq!(a, b);
        assert_eq!(a[0], 8 * 254 * 32768);
    }

    #[test]
    fn a_run_of_pairs_equals_one_call_per_pair() {
        let mut s = 0x2545_F491_4F6C_DD1Du64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        let x: Vec<i16> = (0..4096).map(|_| next() as i16).collect();
        for (len, x1, step, count, start) in
            [(2, 2, 4, 1, 0), (16, 16, 32, 7, 6), (192, 64, 64, 31, 0), (130, 260, 520, 3, 2), (18, -18, 36, 5, 40)]
        {
            let w: Vec<i16> = (0..3 * len).map(|_| (next() % 509) as i16 - 254).collect();
            let rows = Rows { start, x1, step, count, len };
            let mut acc = vec![7; 6 * count];
            mac_3x2_rows(&mut acc, &x, rows, &w).unwrap();
            for i in 0..count {
                let a = start + i * step;
                let b = (a as isize + x1) as usize;
                let mut one = [0; 6];
                naive(&mut one, &x[a..a + len], &x[b..b + len], &w);
                assert_eq!(w.len(), 3 * len);
                assert_eq!(acc[6 * i..6 * i + 6], one, "len {len} pair {i}");
            }
        }
        let rows = Rows { start: 4092, x1: 2, step: 2, count: 1, len: 4 };
        assert!(mac_3x2_rows(&mut [0; 6], &x, rows, &[0; 12]).is_err(), "a read past the end");
        let rows = Rows { start: 0, x1: -2, step: 2, count: 1, len: 4 };
        assert!(mac_3x2_rows(&mut [0; 6], &x, rows, &[0; 12]).is_err(), "a read before the start");
    }

    #[test]
    fn the_fused_store_equals_sums_then_requantisation() {
        let mut s = 0x6A09_E667_F3BC_C909u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        let (len, count) = (96, 9);
        let mut arena: Vec<i16> = (0..8192).map(|_| next() as i16).collect();
        let w: Vec<i16> = (0..3 * len).map(|_| (next() % 509) as i16 - 254).collect();
        let rows = Rows { start: 0, x1: 64, step: 128, count, len };
        let store = Store { out: 4096, b: 70, step: 140 };
        // Scales that clamp some outputs and not others.
        let q = [[1000, 1 << 30, 1 << 5, 6], [-5000, (1 << 30) + 12345, 1 << 9, 10], [7, i32::MAX, 0, 0]];
        let mut sums = vec![0; 6 * count];
        mac_3x2_rows(&mut sums, &arena, rows, &w).unwrap();
        // Residual terms up to the bound of 2^30 in magnitude, some pushing into the clamp.
        let terms: Vec<i32> = (0..6 * count)
            .map(|k| match k % 4 {
                0 => 0,
                1 => (next() as i32) >> 2,
                2 => -(1 << 30),
                _ => (next() % 70_000) as i32 - 35_000,
            })
            .collect();
        for extra in [None, Some(&terms[..])] {
            let mut arena = arena.clone();
            let mut want = arena.clone();
            let mut sat = 0;
            for i in 0..count {
                for p in 0..2 {
                    for o in 0..3 {
                        let k = 6 * i + 2 * o + p;
                        let at = store.out + i * store.step + p * store.b + o;
                        want[at] = requant_one(sums[k], extra.map_or(0, |e| e[k]), &q[o], &mut sat);
                    }
                }
            }
            let got = mac_3x2_rows_store(&mut arena, rows, store, &w, &q, extra).unwrap();
            assert_eq!(arena, want, "terms {}", extra.is_some());
            assert_eq!(got, sat);
            assert!(sat > 0 && sat < 54, "some outputs clamp, not all: {sat}");
        }
        let overlapping = Store { out: 100, b: 3, step: 6 };
        assert!(mac_3x2_rows_store(&mut arena, rows, overlapping, &w, &q, None).is_err(), "writes over the rows read");
        let outside = Store { out: 8190, b: 3, step: 6 };
        assert!(mac_3x2_rows_store(&mut arena, Rows { count: 1, ..rows }, outside, &w, &q, None).is_err());
        let short = &terms[..6 * count - 1];
        assert!(mac_3x2_rows_store(&mut arena, rows, store, &w, &q, Some(short)).is_err(), "too few terms");
    }

    #[test]
    fn mismatched_lengths_are_refused_and_leave_acc_alone() {
        let mut a = [5; 6];
        assert_eq!(mac_3x2(&mut a, &[1, 2], &[1], &[0; 6], 2, 0), Err(LengthMismatch { x0: 2, x1: 1, w: 6 }));
        assert!(mac_3x2(&mut a, &[1, 2, 3], &[1, 2, 3], &[0; 9], 3, 0).is_err(), "odd length");
        assert!(mac_3x2(&mut a, &[1, 2], &[1, 2], &[0; 4], 2, 0).is_err(), "short weights");
        assert!(mac_3x2(&mut a, &[1, 2], &[1, 2], &[0; 12], 4, 4).is_err(), "taps past the fan-in");
        assert_eq!(a, [5; 6]);
    }
}
