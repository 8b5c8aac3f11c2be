//! The network's convolutions: [`conv_reference`], the scalar definition (one output channel
//! and position at a time), and [`conv`], the fast path the forward pass runs, which must give
//! the same bits (checked layer by layer by [`crate::net::check_layer`], also on the part).
//!
//! The fast path blocks three output channels x two positions per kernel call
//! ([`tedi_kernels::mac_3x2`]): the weights of each group of three channels are widened to i16
//! and interleaved once per layer call, then every position pair reuses them. With the `[t][c]`
//! layout the `k` taps of a position are `k` consecutive rows, so an interior position's whole
//! fan-in is one contiguous run; positions whose taps fall outside the input read a zero row
//! (the convolution's zero padding) tap by tap. Nearest-neighbour x2 upsampling followed by a
//! k = 3 conv is folded exactly into two k = 2 convs: even outputs `2m` see rows `m-1, m` with
//! weights `(w0, w1 + w2)`, odd outputs `2m+1` rows `m, m+1` with `(w0 + w1, w2)` (a third
//! fewer multiplies there). Integer sums are exact, so folding and reordering change no bit.

use crate::blob::{ConvLayer, MAX_CHANNELS, MAX_FAN_IN};
use crate::fixed::{clamp_i16, Requant};
use crate::net::View;
use tedi_kernels::{mac_3x2, OUTS};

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

/// `sum w x` over i16 pairs, for the reference path.
#[inline]
fn dot16(w: &[i16], x: &[i16]) -> i32 {
    w.iter().zip(x).fold(0i32, |acc, (&a, &b)| acc.wrapping_add(a as i32 * b as i32))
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
/// i16 (`w`, `[kernel][cin]`).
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

/// Widened, interleaved weights of one group of [`OUTS`] output channels (the layout of
/// [`tedi_kernels::mac3x2`]); 4-byte aligned for the kernel's word loads.
#[repr(align(4))]
struct Packed([i16; OUTS * MAX_FAN_IN]);

/// Zero activations: the rows a tap outside the input reads.
#[repr(align(4))]
struct ZeroRow([i16; MAX_CHANNELS]);
static ZERO_ROW: ZeroRow = ZeroRow([0; MAX_CHANNELS]);
static ZERO_WEIGHTS: [u8; MAX_FAN_IN] = [0; MAX_FAN_IN];

/// Which weights a packed group holds.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Fold {
    /// The layer's own taps.
    None,
    /// Upsampled input, even outputs: taps `(w0, w1 + w2)`.
    Even,
    /// Upsampled input, odd outputs: taps `(w0 + w1, w2)`.
    Odd,
}

/// Packs output channels `o0..o0 + OUTS` of `c` (zeros past `cout`) into `dst`; returns the
/// fan-in packed (`kernel x cin`, or `2 x cin` for a fold).
fn pack(c: &ConvLayer, o0: usize, fold: Fold, dst: &mut Packed) -> usize {
    let (n, cin) = (c.kernel * c.cin, c.cin);
    let src = |o: usize| {
        let oc = o0 + o;
        if oc < c.cout {
            c.weights.get(oc * n..(oc + 1) * n).unwrap_or(&[])
        } else {
            ZERO_WEIGHTS.get(..n).unwrap_or(&[])
        }
    };
    let (s0, s1, s2) = (src(0), src(1), src(2));
    if fold == Fold::None {
        for (d, ((a, b), e)) in
            dst.0.chunks_exact_mut(6).zip(s0.chunks_exact(2).zip(s1.chunks_exact(2)).zip(s2.chunks_exact(2)))
        {
            if let ([d0, d1, d2, d3, d4, d5], [a0, a1], [b0, b1], [e0, e1]) = (d, a, b, e) {
                (*d0, *d1) = (*a0 as i8 as i16, *a1 as i8 as i16);
                (*d2, *d3) = (*b0 as i8 as i16, *b1 as i8 as i16);
                (*d4, *d5) = (*e0 as i8 as i16, *e1 as i8 as i16);
            }
        }
        return n;
    }
    // Folds exist for k = 3 only (the caller checks): fan-in 2 x cin.
    let w = |s: &[u8], j: usize, i: usize| s.get(j * cin + i).map_or(0, |&v| v as i8 as i16);
    for (o, s) in [s0, s1, s2].into_iter().enumerate() {
        for f in 0..2 * cin {
            let (tap, i) = (f / cin, f % cin);
            let v = match (fold, tap) {
                (Fold::Even, 0) => w(s, 0, i),
                (Fold::Even, _) => w(s, 1, i) + w(s, 2, i),
                (_, 0) => w(s, 0, i) + w(s, 1, i),
                _ => w(s, 2, i),
            };
            if let Some(d) = dst.0.get_mut((f / 2) * 2 * OUTS + 2 * o + f % 2) {
                *d = v;
            }
        }
    }
    2 * cin
}

/// `len` activations from `start`, or the zero row where a tap is outside the input.
#[inline]
fn run(arena: &[i16], start: Option<usize>, len: usize) -> &[i16] {
    let got = match start {
        Some(s) => arena.get(s..s + len),
        None => ZERO_ROW.0.get(..len),
    };
    debug_assert!(got.is_some(), "conv: a run outside the arena (validation bug)");
    got.unwrap_or(&[])
}

/// Adds one kernel call's sums; a length mismatch is a bug in this module.
#[inline]
fn mac(acc: &mut [i32; 6], x0: &[i16], x1: &[i16], w: &[i16]) {
    let r = mac_3x2(acc, x0, x1, w);
    debug_assert!(r.is_ok(), "conv: kernel lengths {r:?}");
}

/// The taps one position pair reads: `taps` rows from `first` (input row index, may be
/// negative or past the end), with `w` packed for those taps.
struct Taps<'w> {
    taps: usize,
    w: &'w [i16],
}

/// Accumulates the conv sums of output positions `ta`, `tb` whose first taps are input rows
/// `ua`, `ub` (signed: a zero-padding tap may precede row 0).
fn accumulate(arena: &[i16], x: &View, cin: usize, tp: &Taps, ua: isize, ub: isize, acc: &mut [i32; 6]) {
    let k = tp.taps as isize;
    let inside = |u: isize| u >= 0 && u + k <= x.len as isize;
    let rows = |u: isize| (u as usize, x.row(u as usize), x.row((u + k - 1) as usize));
    if inside(ua) && inside(ub) && x.stride == cin {
        let ((_, ra, la), (_, rb, lb)) = (rows(ua), rows(ub));
        let span = (tp.taps - 1) * cin;
        if la == ra + span && lb == rb + span {
            // Interior: the whole fan-in of each position is one contiguous run.
            let n = tp.taps * cin;
            mac(acc, run(arena, Some(ra), n), run(arena, Some(rb), n), tp.w.get(..OUTS * n).unwrap_or(&[]));
            return;
        }
    }
    let row = |u: isize| (u >= 0 && u < x.len as isize).then(|| x.row(u as usize));
    for j in 0..tp.taps {
        let w = tp.w.get(OUTS * j * cin..OUTS * (j + 1) * cin).unwrap_or(&[]);
        let (a, b) = (row(ua + j as isize), row(ub + j as isize));
        if a.is_none() && b.is_none() {
            continue;
        }
        mac(acc, run(arena, a, cin), run(arena, b, cin), w);
    }
}

/// [`Requant::apply`] on the high word of the product, for `s = 31 - shift` in 33..=62
/// (scales from 2^-31 to 2^-2, where every conv of a calibrated blob lies):
/// `floor((p + 2^(s-1)) / 2^s) = (floor(p / 2^32) + 2^(s-33)) >> (s - 32)`, since the low word
/// only adds a fraction below one to the numerator. A multiply-high, an add and a shift.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct HighWord {
    multiplier: i32,
    round: i32,
    shift: u32,
}

impl HighWord {
    pub(crate) const NONE: HighWord = HighWord { multiplier: 0, round: 0, shift: 0 };

    pub(crate) fn of(r: Requant) -> Option<HighWord> {
        let s = 31 - r.shift as i64;
        (33..=62).contains(&s).then(|| HighWord {
            multiplier: r.multiplier,
            round: 1 << (s - 33),
            shift: (s - 32) as u32,
        })
    }

    /// `|result| < 2^30`: the high word is below 2^30 in magnitude and the shift at least 1.
    #[inline(always)]
    pub(crate) fn apply(self, acc: i32) -> i32 {
        ((((acc as i64 * self.multiplier as i64) >> 32) as i32) + self.round) >> self.shift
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

/// One position's outputs of a channel group: requantised sum plus skip term, clamped.
#[inline(always)]
fn store(out: &mut [i16], acc: [i32; OUTS], rq: &[HighWord; OUTS], add: [i64; OUTS], sat: &mut u32) {
    for ((d, (a, r)), s) in out.iter_mut().zip(acc.iter().zip(rq)).zip(add) {
        *d = clamp_i16(r.apply(*a) as i64 + s, sat);
    }
}

/// The fast path: the same outputs, saturation count included, as [`conv_reference`].
/// Layers it does not block (odd input channel counts, upsampling with k != 3, conv
/// requantisation shifts outside [`HighWord`]'s range) run the reference.
pub(crate) fn conv(arena: &mut [i16], x: View, y: View, c: &ConvLayer, skip: Skip, span: Span, sat: &mut u32) {
    let shapes_ok = match &skip {
        Skip::Conv(s, _) => s.kernel == 1 && s.stride == 1 && !s.upsample && s.cin % 2 == 0 && s.cout == c.cout,
        Skip::Rescale(..) => true,
        Skip::None => true,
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
    let mut wa = Packed([0; OUTS * MAX_FAN_IN]);
    let mut wb = Packed([0; OUTS * MAX_FAN_IN]);
    let mut ws = Packed([0; OUTS * MAX_FAN_IN]);
    let (taps, phases) = if c.upsample { (2, 2) } else { (c.kernel, 1) };
    let mut o0 = 0;
    while o0 < c.cout {
        let outs = OUTS.min(c.cout - o0);
        let na = if c.upsample {
            pack(c, o0, Fold::Odd, &mut wb);
            pack(c, o0, Fold::Even, &mut wa)
        } else {
            pack(c, o0, Fold::None, &mut wa)
        };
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
                pack(s, o0, Fold::None, &mut ws);
                [0, 1, 2].map(|o| if o0 + o < c.cout { s.bias.get(o0 + o) } else { 0 })
            }
            _ => [0; OUTS],
        };
        for phase in 0..phases {
            let w = if phase == 0 { &wa.0 } else { &wb.0 };
            let tp = Taps { taps, w: w.get(..OUTS * na).unwrap_or(&[]) };
            // The first position of this phase at or after span.begin.
            let mut t = span.begin + (phases + phase - span.begin % phases) % phases;
            while t < span.end {
                let second = t + phases < span.end;
                let tb = if second { t + phases } else { t };
                let first_row = |t: usize| {
                    if c.upsample {
                        (t / 2) as isize - 1 + (t % 2) as isize
                    } else {
                        (t * c.stride) as isize - (c.kernel / 2) as isize
                    }
                };
                let [b0, b1, b2] = bias;
                let mut acc = [b0, b0, b1, b1, b2, b2];
                accumulate(arena, &x, c.cin, &tp, first_row(t), first_row(tb), &mut acc);
                let mut add = [[0i64; OUTS]; 2];
                match &skip {
                    Skip::None => {}
                    Skip::Rescale(q, sx) => {
                        for (p, tt) in [t, tb].into_iter().enumerate() {
                            let src = arena.get(sx.row(tt) + o0..sx.row(tt) + o0 + outs).unwrap_or(&[]);
                            if let Some(a) = add.get_mut(p) {
                                for (a, &v) in a.iter_mut().zip(src) {
                                    *a = q.apply(v as i32);
                                }
                            }
                        }
                    }
                    Skip::Conv(s, sx) => {
                        let [b0, b1, b2] = sbias;
                        let mut sacc = [b0, b0, b1, b1, b2, b2];
                        let w = ws.0.get(..OUTS * s.cin).unwrap_or(&[]);
                        mac(&mut sacc, run(arena, Some(sx.row(t)), s.cin), run(arena, Some(sx.row(tb)), s.cin), w);
                        let [s00, s01, s10, s11, s20, s21] = sacc;
                        let [r0, r1, r2] = srq;
                        let f = |r: HighWord, a: i32| r.apply(a) as i64;
                        add = [[f(r0, s00), f(r1, s10), f(r2, s20)], [f(r0, s01), f(r1, s11), f(r2, s21)]];
                    }
                }
                let [a00, a01, a10, a11, a20, a21] = acc;
                let [add0, add1] = add;
                let row = y.row(t - span.begin) + o0;
                if let Some(out) = arena.get_mut(row..row + outs) {
                    store(out, [a00, a10, a20], &rq, add0, sat);
                }
                if second {
                    let row = y.row(tb - span.begin) + o0;
                    if let Some(out) = arena.get_mut(row..row + outs) {
                        store(out, [a01, a11, a21], &rq, add1, sat);
                    }
                }
                t += 2 * phases;
            }
        }
        o0 += OUTS;
    }
}
