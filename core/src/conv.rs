//! The network's convolutions: [`conv_reference`], the scalar definition (one output channel
//! and position at a time), and [`conv`], the fast path the forward pass runs, which must give
//! the same bits (checked layer by layer by [`crate::check::check_layer`], also on the part).
//!
//! The fast path blocks three output channels x two positions per kernel call
//! ([`tedi_kernels::mac_3x2`]): the weights of each group of three channels are widened to i16
//! and packed once per layer call, then every position pair reuses them. With the `[t][c]`
//! layout the `k` taps of a position are `k` consecutive rows, so an interior position's whole
//! fan-in is one contiguous run. The positions near the edges, whose first or last taps read
//! the convolution's zero padding, are summed one at a time ([`tedi_kernels::mac_3x1`]) over
//! their taps inside the input only. Nearest-neighbour x2 upsampling followed by a
//! k = 3 conv is folded exactly into two k = 2 convs: even outputs `2m` see rows `m-1, m` with
//! weights `(w0, w1 + w2)`, odd outputs `2m+1` rows `m, m+1` with `(w0 + w1, w2)` (a third
//! fewer multiplies there). Integer sums are exact, so folding and reordering change no bit.

use crate::arena::View;
use crate::blob::{ConvLayer, MAX_CHANNELS, MAX_FAN_IN, MAX_WINDOW};
use crate::fixed::{clamp_i16, clamp_i16_word, HighWord, Requant};
use tedi_kernels::{dot16, mac_3x1, mac_3x2_rows, mac_3x2_rows_store, packed_index, Rows, Store, OUTS};

/// How a conv's output is combined with a residual skip path before the clamp.
#[derive(Clone, Copy)]
pub(crate) enum Skip<'l, 'a> {
    None,
    /// Identity residual, rescaled: `+ q(x[t][o])`.
    Rescale(Requant, View),
    /// 1x1 conv residual over the view, requantised per channel.
    Conv(&'l ConvLayer<'a>, View),
}

/// Output positions `begin..end`; position `t` is written at row `t - begin` of the output view.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Span {
    pub begin: usize,
    pub end: usize,
}

/// The input row a tap of output position `t` reads, if any (the reference's definition of
/// stride, padding and nearest upsampling).
#[inline]
fn tap_row(x: &View, c: &ConvLayer, t: usize, j: usize) -> Option<usize> {
    let pad = c.kernel / 2;
    if c.upsample {
        (t + j).checked_sub(pad).filter(|&v| v < 2 * x.len).map(|v| v / 2)
    } else {
        (t * c.stride + j).checked_sub(pad).filter(|&v| v < x.len)
    }
}

/// Accumulator of output channel `o` at position `t`, with the channel's weights widened to
/// i16 (`w`, `[kernel][cin]`). No overflow: the parser bounds `127 * 32768 * fan_in + |bias|`
/// below `i32::MAX`.
fn acc_one(arena: &[i16], x: View, c: &ConvLayer, w: &[i16], o: usize, t: usize) -> i32 {
    let cin = c.cin;
    let mut acc = c.bias.get(o);
    for j in 0..c.kernel {
        let Some(u) = tap_row(&x, c, t, j) else { continue };
        let r = x.row(u);
        if let (Some(xrow), Some(wrow)) = (arena.get(r..r + cin), w.get(j * cin..(j + 1) * cin)) {
            acc = acc.wrapping_add(dot16(wrow, xrow));
        }
    }
    acc
}

/// Output channel `o`'s int8 weights as i16.
fn widen(c: &ConvLayer, o: usize, out: &mut [i16]) {
    let n = c.kernel * c.cin;
    if let (Some(src), Some(dst)) = (c.weights.get(o * n..(o + 1) * n), out.get_mut(..n)) {
        for (d, &s) in dst.iter_mut().zip(src) {
            *d = s as i8 as i16;
        }
    }
}

/// The definition: output channel outer, position inner, one dot product per tap.
pub(crate) fn conv_reference(
    arena: &mut [i16],
    x: View,
    y: View,
    c: &ConvLayer,
    skip: Skip,
    span: Span,
    sat: &mut u32,
) {
    let mut w = [0i16; MAX_FAN_IN];
    let mut ws = [0i16; MAX_FAN_IN];
    for o in 0..c.cout {
        widen(c, o, &mut w);
        if let Skip::Conv(s, _) = &skip {
            widen(s, o, &mut ws);
        }
        let r = c.requant(o);
        for t in span.begin..span.end {
            let mut v = r.apply(acc_one(arena, x, c, &w, o, t));
            match &skip {
                Skip::None => {}
                Skip::Rescale(q, sx) => v += q.apply(arena.get(sx.row(t) + o).copied().unwrap_or(0) as i32),
                Skip::Conv(s, sx) => v += s.requant(o).apply(acc_one(arena, *sx, s, &ws, o, t)),
            }
            let out = clamp_i16(v, sat);
            if let Some(d) = arena.get_mut(y.row(t - span.begin) + o) {
                *d = out;
            }
        }
    }
}

/// The requantisers of output channels `o0..o0 + OUTS` (unused channels: zero).
fn high_words(o0: usize, cout: usize, r: impl Fn(usize) -> Requant) -> Option<[HighWord; OUTS]> {
    let mut out = [HighWord::NONE; OUTS];
    for (o, h) in out.iter_mut().enumerate() {
        if o0 + o < cout {
            *h = HighWord::of(r(o0 + o))?;
        }
    }
    Some(out)
}

/// Widened, packed weights of one group of [`OUTS`] output channels (the layout of
/// [`tedi_kernels::mac3x2`]); 4-byte aligned for the kernel's word loads.
#[repr(align(4))]
struct Packed([i16; OUTS * MAX_FAN_IN]);

/// Position pairs of one phase of a layer at most.
const MAX_PAIRS: usize = MAX_WINDOW / 2 + 1;

/// The fast path's working memory, made once per network pass (about 15 KiB of stack) so no
/// layer call clears it again: packed weights (main taps, the odd phase of an upsampling
/// conv, the skip conv) and the raw sums of one phase's position pairs.
pub(crate) struct Scratch {
    wa: Packed,
    wb: Packed,
    ws: Packed,
    acc: [i32; 6 * MAX_PAIRS],
    sacc: [i32; 6 * MAX_PAIRS],
}

impl Scratch {
    pub(crate) const fn new() -> Scratch {
        Scratch {
            wa: Packed([0; OUTS * MAX_FAN_IN]),
            wb: Packed([0; OUTS * MAX_FAN_IN]),
            ws: Packed([0; OUTS * MAX_FAN_IN]),
            acc: [0; 6 * MAX_PAIRS],
            sacc: [0; 6 * MAX_PAIRS],
        }
    }
}

/// The weights of the channels past `cout` in a group's last pack.
static ZERO_WEIGHTS: [u8; MAX_FAN_IN] = [0; MAX_FAN_IN];

/// Packs output channels `o0..o0 + OUTS` of `c` (zeros past `cout`) into `dst`; returns the
/// fan-in packed (`kernel x cin`).
fn pack(c: &ConvLayer, o0: usize, dst: &mut Packed) -> usize {
    let n = c.kernel * c.cin;
    let src = |o: usize| {
        let oc = o0 + o;
        if oc < c.cout {
            c.weights.get(oc * n..(oc + 1) * n).unwrap_or(&[])
        } else {
            ZERO_WEIGHTS.get(..n).unwrap_or(&[])
        }
    };
    let r = tedi_kernels::widen_3(&mut dst.0, [src(0), src(1), src(2)]);
    debug_assert!(r.is_ok(), "conv: widening {r:?}");
    n
}

/// The two folds of a k = 3 conv over an upsampled input for output channels `o0..o0 + OUTS`:
/// `even` gets taps `(w0, w1 + w2)`, `odd` `(w0 + w1, w2)`, each a packed fan-in of `2 cin`
/// (returned). The three taps are widened once into `tmp`, then combined: in the interleaved
/// layout a tap's weights of all three channels are one block of `3 cin` values, so each fold
/// is two block copies or sums; otherwise value by value.
fn pack_folds(c: &ConvLayer, o0: usize, even: &mut Packed, odd: &mut Packed, tmp: &mut Packed) -> usize {
    let cin = c.cin;
    let (full, fan) = (pack(c, o0, tmp), 2 * cin);
    debug_assert!(c.kernel == 3 && full == 3 * cin);
    let add = |d: &mut [i16], a: &[i16], b: &[i16]| {
        let r = d.get_mut(..a.len()).map(|d| tedi_kernels::add_16(d, a, b));
        debug_assert!(matches!(r, Some(Ok(()))), "conv: fold lengths {r:?}");
    };
    let b = OUTS * cin;
    if tedi_kernels::PACKED_BY_PAIR {
        let t = |j: usize| tmp.0.get(j * b..(j + 1) * b).unwrap_or(&[]);
        let (ev0, ev1) = even.0.split_at_mut(b);
        let (od0, od1) = odd.0.split_at_mut(b);
        ev0.copy_from_slice(t(0));
        add(ev1, t(1), t(2));
        add(od0, t(0), t(1));
        if let Some(d) = od1.get_mut(..b) {
            d.copy_from_slice(t(2));
        }
    } else {
        let w = |o: usize, j: usize, i: usize| tmp.0.get(packed_index(o, j * cin + i, full)).copied().unwrap_or(0);
        for o in 0..OUTS {
            for i in 0..cin {
                let (lo, hi) = (packed_index(o, i, fan), packed_index(o, cin + i, fan));
                let (w0, w1, w2) = (w(o, 0, i), w(o, 1, i), w(o, 2, i));
                for (d, lo_v, hi_v) in [(&mut even.0, w0, w1 + w2), (&mut odd.0, w0 + w1, w2)] {
                    if let Some(v) = d.get_mut(lo) {
                        *v = lo_v;
                    }
                    if let Some(v) = d.get_mut(hi) {
                        *v = hi_v;
                    }
                }
            }
        }
    }
    fan
}

/// `len` activations from `start`.
#[inline]
fn run(arena: &[i16], start: usize, len: usize) -> &[i16] {
    let got = arena.get(start..start + len);
    debug_assert!(got.is_some(), "conv: a run outside the arena (validation bug)");
    got.unwrap_or(&[])
}

/// The rows a position reads: `taps` consecutive input rows from `first` (signed: a padding
/// tap may precede row 0). Returns the arena offset of its whole fan-in when that is one
/// contiguous run inside the input.
#[inline]
fn contiguous(x: &View, cin: usize, taps: usize, first: isize) -> Option<usize> {
    if first < 0 || first as usize + taps > x.len || x.stride != cin {
        return None;
    }
    let (a, b) = (x.row(first as usize), x.row(first as usize + taps - 1));
    (b == a + (taps - 1) * cin).then_some(a)
}

/// The sums of one position pair that is not a regular pair (an edge, a wrap of a rotated
/// view, a lone last position): position by position with [`mac_3x1`], skipping the taps that
/// read the zero padding; the taps inside the input in one call where their rows are one run.
#[allow(clippy::too_many_arguments)]
fn edge_sums(arena: &[i16], x: &View, cin: usize, taps: usize, w: &[i16], ua: isize, ub: isize, acc: &mut [i32; 6]) {
    let fan = taps * cin;
    let positions = if ua == ub { 1 } else { 2 };
    for (p, first) in [ua, ub].into_iter().enumerate().take(positions) {
        // The taps j0..j1 read rows inside the input.
        let j0 = (-first).clamp(0, taps as isize) as usize;
        let j1 = (x.len as isize - first).clamp(j0 as isize, taps as isize) as usize;
        let mut one = [0i32; OUTS];
        let row = |j: usize| x.row((first + j as isize) as usize);
        let whole = j1 > j0 && contiguous(x, cin, j1 - j0, first + j0 as isize).is_some();
        let runs = if whole { j0..j0 + 1 } else { j0..j1 };
        for j in runs {
            let len = if whole { (j1 - j0) * cin } else { cin };
            let r = mac_3x1(&mut one, run(arena, row(j), len), w, fan, j * cin);
            debug_assert!(r.is_ok(), "conv: kernel lengths {r:?}");
        }
        for (o, v) in one.into_iter().enumerate() {
            if let Some(a) = acc.get_mut(2 * o + p) {
                *a = a.wrapping_add(v);
            }
        }
    }
}

/// The run of pairs `r0..r1` whose fan-ins `at` gives, as the rows kernels read it (the
/// spacing from the first two pairs; a regular run is evenly spaced by construction).
fn run_of(at: &impl Fn(usize) -> Option<(usize, usize)>, r0: usize, r1: usize, len: usize) -> Option<Rows> {
    let (xa, xb) = at(r0)?;
    let step = if r1 - r0 > 1 { at(r0 + 1).map_or(0, |(ya, _)| ya.saturating_sub(xa)) } else { 0 };
    Some(Rows { start: xa, x1: xb as isize - xa as isize, step, count: r1 - r0, len })
}

/// Raw sums (no bias) of `pairs` position pairs into `acc[6 i..]`: maximal runs of pairs whose
/// fan-ins are contiguous and evenly spaced go to one [`mac_3x2_rows`] call each; the others
/// (`None` from `at`) are summed tap by tap by `edge`.
#[allow(clippy::too_many_arguments)]
fn sum_pairs(
    arena: &[i16],
    acc: &mut [i32],
    pairs: usize,
    len: usize,
    w: &[i16],
    at: impl Fn(usize) -> Option<(usize, usize)>,
    edge: impl Fn(usize, &mut [i32; 6]),
    regular: Option<(usize, usize)>,
    done: Option<(usize, usize)>,
) {
    let mut i = 0;
    while i < pairs {
        // Pairs already requantised and stored by the fused kernel.
        if let Some((d0, d1)) = done.filter(|&(d0, _)| d0 == i) {
            i = d1.max(d0 + 1);
            continue;
        }
        // A run known to be regular (interior pairs of an unrotated view) needs no detection.
        if let Some(((r0, r1), rows)) = regular
            .filter(|&(r0, r1)| r0 == i && r1 > r0)
            .and_then(|(r0, r1)| Some(((r0, r1), run_of(&at, r0, r1, len)?)))
        {
            let r = acc.get_mut(6 * r0..6 * r1).map(|a| mac_3x2_rows(a, arena, rows, w));
            debug_assert!(matches!(r, Some(Ok(()))), "conv: run {rows:?} {r:?}");
            i = r1;
            continue;
        }
        let Some((xa, xb)) = at(i) else {
            let mut one = [0; 6];
            edge(i, &mut one);
            if let Some(a) = acc.get_mut(6 * i..6 * i + 6) {
                a.copy_from_slice(&one);
            }
            i += 1;
            continue;
        };
        let off = xb as isize - xa as isize;
        let mut j = i + 1;
        let mut step = 0;
        while j < pairs {
            let Some((ya, yb)) = at(j) else { break };
            if yb as isize - ya as isize != off || ya < xa {
                break;
            }
            if j == i + 1 {
                step = ya - xa;
            } else if ya != xa + (j - i) * step {
                break;
            }
            j += 1;
        }
        let rows = Rows { start: xa, x1: off, step, count: j - i, len };
        let r = acc.get_mut(6 * i..6 * j).map(|a| mac_3x2_rows(a, arena, rows, w));
        debug_assert!(matches!(r, Some(Ok(()))), "conv: run {rows:?} {r:?}");
        i = j;
    }
}

/// The position pairs of one phase (positions `t0, t0 + step, ..` below `end`): first the
/// pairs of consecutive interior positions (every tap inside the input: a regular run for
/// the rows kernels), then the rest paired in order, two edges in one pair where there are two
/// and a last one alone as `(t, t)`. Returns the pair count and how many leading pairs are
/// interior. Pairing changes no sum, only which positions share a kernel call.
fn pair_table(
    t0: usize,
    step: usize,
    end: usize,
    inside: impl Fn(usize) -> bool,
    out: &mut [(usize, usize)],
) -> (usize, usize) {
    let npos = end.saturating_sub(t0).div_ceil(step.max(1));
    let t = |k: usize| t0 + k * step;
    let lo = (0..npos).find(|&k| inside(t(k))).unwrap_or(npos);
    let hi = (lo..npos).find(|&k| !inside(t(k))).unwrap_or(npos);
    let full = (hi - lo) / 2;
    let mut n = 0;
    let mut push = |p: (usize, usize)| {
        if let Some(slot) = out.get_mut(n) {
            *slot = p;
            n += 1;
        }
    };
    for j in 0..full {
        push((t(lo + 2 * j), t(lo + 2 * j + 1)));
    }
    let mut waiting = None;
    for k in (0..lo).chain(lo + 2 * full..npos) {
        match waiting.take() {
            None => waiting = Some(t(k)),
            Some(a) => push((a, t(k))),
        }
    }
    if let Some(a) = waiting {
        push((a, a));
    }
    debug_assert!(n <= MAX_PAIRS, "conv: more pairs than the scratch holds");
    (n, full)
}

/// The fast path: the same outputs, saturation count included, as [`conv_reference`].
/// Layers it does not block (odd input channel counts, upsampling with k != 3, conv
/// requantisation shifts outside [`HighWord`]'s range) run the reference.
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv(
    arena: &mut [i16],
    x: View,
    y: View,
    c: &ConvLayer,
    skip: Skip,
    span: Span,
    sat: &mut u32,
    scratch: &mut Scratch,
) {
    let shapes_ok = match &skip {
        Skip::Conv(s, _) => s.kernel == 1 && s.stride == 1 && !s.upsample && s.cin % 2 == 0 && s.cout == c.cout,
        _ => true,
    } && c.cin % 2 == 0
        && (!c.upsample || c.kernel == 3)
        && c.cin <= MAX_CHANNELS;
    let scales_ok = (0..c.cout).all(|o| {
        HighWord::of(c.requant(o)).is_some()
            && match &skip {
                Skip::Conv(s, _) => HighWord::of(s.requant(o)).is_some(),
                _ => true,
            }
    });
    if !shapes_ok || !scales_ok {
        return conv_reference(arena, x, y, c, skip, span, sat);
    }
    let Scratch { wa, wb, ws, acc, sacc } = scratch;
    let has_skip = !matches!(skip, Skip::None);
    let (taps, phases) = if c.upsample { (2, 2) } else { (c.kernel, 1) };
    let first_row = |t: usize| {
        if c.upsample {
            (t / 2) as isize - 1 + (t % 2) as isize
        } else {
            (t * c.stride) as isize - (c.kernel / 2) as isize
        }
    };
    // The position pairs of each phase, the same for every channel group.
    let mut tables = [[(0usize, 0usize); MAX_PAIRS]; 2];
    let mut counts = [(0usize, 0usize); 2];
    for (phase, (table, count)) in tables.iter_mut().zip(counts.iter_mut()).enumerate().take(phases) {
        let t0 = span.begin + (phases + phase - span.begin % phases) % phases;
        let inside = |t: usize| first_row(t) >= 0 && first_row(t) + taps as isize <= x.len as isize;
        *count = pair_table(t0, phases, span.end, inside, table);
    }
    let mut o0 = 0;
    while o0 < c.cout {
        let outs = OUTS.min(c.cout - o0);
        // `ws` is free until the skip conv's weights are packed below.
        let fan = if c.upsample { pack_folds(c, o0, wa, wb, ws) } else { pack(c, o0, wa) };
        let (Some(rq), Some(srq)) = (
            high_words(o0, c.cout, |o| c.requant(o)),
            match &skip {
                Skip::Conv(s, _) => high_words(o0, c.cout, |o| s.requant(o)),
                _ => Some([HighWord::NONE; OUTS]),
            },
        ) else {
            debug_assert!(false, "conv: scales were checked above");
            return;
        };
        let bias = [0, 1, 2].map(|o| if o0 + o < c.cout { c.bias.get(o0 + o) } else { 0 });
        let sbias = match &skip {
            Skip::Conv(s, _) => {
                pack(s, o0, ws);
                [0, 1, 2].map(|o| if o0 + o < c.cout { s.bias.get(o0 + o) } else { 0 })
            }
            _ => [0; OUTS],
        };
        for phase in 0..phases {
            let w = if phase == 0 { &wa.0 } else { &wb.0 };
            let w = w.get(..OUTS * fan).unwrap_or(&[]);
            // Pair i of this phase, interior pairs first (see `pair_table`).
            let (Some(&(pairs, interior_pairs)), Some(table)) = (counts.get(phase), tables.get(phase)) else {
                continue;
            };
            let pos = |i: usize| table.get(i).copied().unwrap_or((span.begin, span.begin));
            let at = |i: usize| {
                let (ta, tb) = pos(i);
                Some((contiguous(&x, c.cin, taps, first_row(ta))?, contiguous(&x, c.cin, taps, first_row(tb))?))
            };
            // The interior pairs of an unrotated view form one regular run: first rows linear
            // in the pair index, both positions of a pair a fixed distance apart.
            let regular = (x.rot == 0 && x.stride == c.cin).then_some((0, interior_pairs));
            if let Skip::Conv(s, sx) = &skip {
                let sw = ws.0.get(..OUTS * s.cin).unwrap_or(&[]);
                let sat_ = |i: usize| {
                    let (ta, tb) = pos(i);
                    Some((contiguous(sx, s.cin, 1, ta as isize)?, contiguous(sx, s.cin, 1, tb as isize)?))
                };
                let sedge = |i: usize, a: &mut [i32; 6]| {
                    let (ta, tb) = pos(i);
                    edge_sums(arena, sx, s.cin, 1, sw, ta as isize, tb as isize, a);
                };
                let regular = (sx.rot == 0 && sx.stride == s.cin).then_some((0, interior_pairs));
                sum_pairs(arena, &mut sacc[..], pairs, s.cin, sw, sat_, sedge, regular, None);
            }
            // The skip term of every output into `sacc`, before the main sums: the fused store
            // adds it.
            match &skip {
                Skip::None => {}
                Skip::Conv(..) => {
                    for s in sacc.chunks_exact_mut(6).take(pairs) {
                        // Entry k is channel k / 2, position k % 2.
                        for (o, v) in s.iter_mut().enumerate() {
                            let (r, b) = (srq.get(o / 2).copied(), sbias.get(o / 2).copied());
                            *v = r.zip(b).map_or(0, |(r, b)| r.apply(v.wrapping_add(b)));
                        }
                    }
                }
                Skip::Rescale(q, sx) => {
                    // The term is held in an i32: for an i16 input and a shift of 16..=31
                    // (identity residuals: about 31) `(v m + 2^(s-1)) >> s` fits one and is
                    // computed directly; otherwise `apply`, clamped to +-2^30, beyond which the
                    // sum clamps the same way and counts the same saturation.
                    let s = 31 - q.shift as i64;
                    let (m, round) = (q.multiplier as i64, if (16..=31).contains(&s) { 1i64 << (s - 1) } else { 0 });
                    let term = |v: i16| {
                        if round != 0 {
                            ((v as i64 * m + round) >> s) as i32
                        } else {
                            q.apply(v as i32).clamp(-(1 << 30), 1 << 30) as i32
                        }
                    };
                    for (i, s) in sacc.chunks_exact_mut(6).take(pairs).enumerate() {
                        let (ta, tb) = pos(i);
                        let (ra, rb) = (sx.row(ta) + o0, sx.row(tb) + o0);
                        let (xa, xb) =
                            (arena.get(ra..ra + outs).unwrap_or(&[]), arena.get(rb..rb + outs).unwrap_or(&[]));
                        for ((v, &a), &b) in s.chunks_exact_mut(2).zip(xa).zip(xb) {
                            v.copy_from_slice(&[term(a), term(b)]);
                        }
                    }
                }
            }
            let terms = |r0: usize, r1: usize| if has_skip { sacc.get(6 * r0..6 * r1) } else { None };
            // A full group's regular run is requantised, given its skip term and stored by the
            // kernel itself (`mac_3x2_rows_store`); the edges and the odd pair go through `acc`.
            let done = match regular {
                Some((r0, r1)) if outs == OUTS && r1 > r0 && y.rot == 0 => {
                    let (ta, tb) = pos(r0);
                    let (ya, yb) = (y.row(ta - span.begin), y.row(tb - span.begin));
                    let step = if r1 - r0 > 1 { y.row(pos(r0 + 1).0 - span.begin) - ya } else { 0 };
                    let q = [0, 1, 2].map(|o| {
                        let [m, round, shift] = rq.get(o).map_or([0; 3], |r| r.parts());
                        [bias.get(o).copied().unwrap_or(0), m, round, shift]
                    });
                    let store = Store { out: ya + o0, b: yb - ya, step };
                    let done = run_of(&at, r0, r1, taps * c.cin)
                        .and_then(|rows| mac_3x2_rows_store(arena, rows, store, w, &q, terms(r0, r1)).ok());
                    debug_assert!(done.is_some(), "conv: fused run refused");
                    done.map(|clamps| {
                        *sat = sat.saturating_add(clamps);
                        (r0, r1)
                    })
                }
                _ => None,
            };
            let edge = |i: usize, a: &mut [i32; 6]| {
                let (ta, tb) = pos(i);
                edge_sums(arena, &x, c.cin, taps, w, first_row(ta), first_row(tb), a);
            };
            sum_pairs(arena, &mut acc[..], pairs, taps * c.cin, w, at, edge, regular, done);
            // The pairs the fused run did not store: before and after it.
            let (d0, d1) = done.unwrap_or((0, 0));
            for i in (0..d0.min(pairs)).chain(d1.max(d0)..pairs) {
                let (Some(a), Some(sa)) = (acc.get(6 * i..6 * i + 6), sacc.get(6 * i..6 * i + 6)) else { continue };
                let (ta, tb) = pos(i);
                for p in 0..1 + usize::from(tb != ta) {
                    let t = if p == 0 { ta } else { tb };
                    let row = y.row(t - span.begin) + o0;
                    let Some(out) = arena.get_mut(row..row + outs) else { continue };
                    for (o, (d, (r, b))) in out.iter_mut().zip(rq.iter().zip(bias)).enumerate() {
                        let k = 2 * o + p;
                        let sum = a.get(k).copied().unwrap_or(0).wrapping_add(b);
                        let extra = if has_skip { sa.get(k).copied().unwrap_or(0) } else { 0 };
                        // |r(sum)| < 2^30 and |extra| <= 2^30: no overflow.
                        *d = clamp_i16_word(r.apply(sum) + extra, sat);
                    }
                }
            }
        }
        o0 += OUTS;
    }
}
