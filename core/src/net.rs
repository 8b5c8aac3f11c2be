//! The integer U-Net forward pass over the motion buffer (one pass = one streaming step).
//!
//! Number formats (every scale is folded into weights and multipliers by the tool, so the
//! device only multiplies, adds and shifts):
//! - activations are i16; each tensor has its own calibrated scale, except the outputs of
//!   GroupNorm+SiLU, which are always Q10 (range +-32), so one SiLU table serves every layer;
//! - weights are i8 per output channel; a conv's input scale (per input channel, so the two
//!   halves of a concatenated skip keep their own scales) is folded into its weights;
//! - accumulators are i32: `|sum w x| <= 127 * 32768 * fan_in`, and the parser rejects any
//!   layer whose fan-in plus bias could exceed `i32::MAX`, so they cannot overflow;
//! - requantisation: [`crate::fixed::Requant::apply`] (round half up), then a clamp to i16 that is counted
//!   per layer in [`Stats::saturations`];
//! - GroupNorm: exact i64 sums, one integer square root and one division per group, then
//!   `z = d * R >> s` per value (z in Q10), the affine `z * a` requantised plus `b` (Q10);
//! - SiLU: [`SILU_Q10`] interpolated linearly in steps of 1/16 (error below 1 LSB + 2.5e-4).
//!
//! The layers live in `conv.rs` and `norm.rs`, each as a scalar reference (the definition)
//! and a fast path over `tedi_kernels`; [`crate::check`] proves them bit-identical per layer.

use crate::arena::{Regions, View};
use crate::blob::{ConvLayer, Layer, Model, NormLayer, ScheduleView, MAX_CHANNELS, MAX_LAYERS};
use crate::conv::{conv, Scratch, Skip, Span};
use crate::graph::{walk, Block, ConvShape, Visitor};
use crate::guaranteed;
use crate::norm::group_norm_silu;
use crate::style::{FilmOffset, StyleMix, StyleTable};

/// Per-layer saturation counts (values clamped to i16), indexed like `Model::layers`.
#[derive(Clone, Debug)]
pub struct Stats {
    pub saturations: [u32; MAX_LAYERS],
    pub passes: u64,
}

impl Default for Stats {
    fn default() -> Self {
        Stats { saturations: [0; MAX_LAYERS], passes: 0 }
    }
}

impl Stats {
    pub fn total_saturations(&self) -> u64 {
        self.saturations.iter().map(|&s| s as u64).sum()
    }
    fn add(&mut self, layer: usize, n: u32) {
        if let Some(s) = self.saturations.get_mut(layer) {
            *s = s.saturating_add(n);
        }
    }
}

/// Copies the rows of `from` to `to` (the same length and channels; `to` never overlaps it).
fn copy_rows(arena: &mut [i16], from: View, to: View) {
    let ch = from.ch.min(to.ch);
    for t in 0..from.len.min(to.len) {
        let (s, d) = (from.row(t), to.row(t));
        let ok = s + ch <= arena.len() && d + ch <= arena.len();
        debug_assert!(ok, "net: a copy outside the arena (validation bug)");
        if ok {
            arena.copy_within(s..s + ch, d);
        }
    }
}

/// Where a tensor lives.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Loc {
    /// The motion buffer (the input).
    Ring,
    Work(usize),
    /// The whole concat buffer of a level (both halves).
    Concat(usize),
    /// The skip half (second half) of a level's concat buffer.
    SkipHalf(usize),
}

/// One pass as a visitor of [`crate::graph::walk`]: each step runs its layers from the arena
/// into a free buffer.
struct Pass<'m, 'a, 's, F> {
    model: &'m Model<'a>,
    sched: &'s ScheduleView<'a>,
    regions: &'m Regions,
    arena: &'m mut [i16],
    ring_start: usize,
    stats: &'m mut Stats,
    scratch: Scratch,
    style: Option<(&'m StyleTable<'a>, StyleMix)>,
    sink: F,
}

/// Blob layer `i` as a conv (the walk and the parser agree on every layer's kind, so a
/// mismatch is a validation bug: loud in tests, a skipped layer otherwise).
fn conv_at<'m, 'a>(model: &'m Model<'a>, i: usize) -> Option<&'m ConvLayer<'a>> {
    let layer = model.layers.get(i);
    debug_assert!(matches!(layer, Some(Layer::Conv(_))), "net: layer {i} is not a conv (validation bug)");
    match layer {
        Some(Layer::Conv(c)) => Some(c),
        _ => None,
    }
}

fn norm_at<'m, 'a>(model: &'m Model<'a>, i: usize) -> Option<&'m NormLayer<'a>> {
    let layer = model.layers.get(i);
    debug_assert!(matches!(layer, Some(Layer::Norm(_))), "net: layer {i} is not a group norm (validation bug)");
    match layer {
        Some(Layer::Norm(n)) => Some(n),
        _ => None,
    }
}

impl<'m, 'a, F: FnMut(usize, &[i16], &mut [i16])> Pass<'m, 'a, '_, F> {
    fn view(&self, loc: Loc, level: usize, ch: usize) -> View {
        let d = &self.model.dims;
        let len = d.window >> level;
        let w = guaranteed(d.widths.get(level).copied(), 0);
        let concat = guaranteed(self.regions.concat.get(level).copied(), 0);
        match loc {
            Loc::Ring => View {
                base: self.regions.ring,
                len: d.window,
                ch: d.channels,
                stride: d.channels,
                rot: self.ring_start,
            },
            Loc::Work(i) => {
                View { base: guaranteed(self.regions.work.get(i).copied(), 0), len, ch, stride: ch, rot: 0 }
            }
            Loc::Concat(_) => View { base: concat, len, ch: 2 * w, stride: 2 * w, rot: 0 },
            Loc::SkipHalf(_) => View { base: concat + w, len, ch: w, stride: 2 * w, rot: 0 },
        }
    }

    /// A work buffer other than `x` (and other than `also`).
    fn free(x: Loc, also: Option<usize>) -> usize {
        (0..3).find(|&i| Loc::Work(i) != x && Some(i) != also).unwrap_or(0)
    }

    fn conv_layer(&mut self, i: usize, x: View, y: View) {
        if let Some(c) = conv_at(self.model, i) {
            let mut sat = 0;
            conv(self.arena, x, y, c, Skip::None, Span { begin: 0, end: y.len }, &mut sat, &mut self.scratch);
            self.stats.add(i, sat);
        }
    }

    /// GroupNorm + affine + SiLU; `film`: the affine is the schedule's FiLM table `film`.
    fn norm_layer(&mut self, i: usize, film: Option<usize>, x: View, y: View) {
        let Some(n) = norm_at(self.model, i) else { return };
        let affine = match film {
            Some(f) => self.sched.film.get(f).copied(),
            None => n.affine,
        };
        debug_assert!(affine.is_some(), "net: layer {i} has no affine (validation bug)");
        // A FiLM layer's style offsets, built only when a style moves it.
        let offset = match (film, &self.style) {
            (Some(f), Some((table, mix))) => {
                let mut o = FilmOffset::new();
                table.offsets(f, mix, &mut o).then_some(o)
            }
            _ => None,
        };
        if let Some(a) = affine {
            let mut sat = 0;
            group_norm_silu(self.arena, x, y, n, &a, film.is_some(), offset.as_ref(), &mut sat);
            self.stats.add(i, sat);
        }
    }
}

impl<'m, 'a, F: FnMut(usize, &[i16], &mut [i16])> Visitor for Pass<'m, 'a, '_, F> {
    type T = Loc;

    fn input(&mut self, index: usize, shape: ConvShape, x: Loc) -> Loc {
        let out = Loc::Work(0);
        let (xv, yv) = (self.view(x, 0, shape.cin), self.view(out, 0, shape.cout));
        self.conv_layer(index, xv, yv);
        out
    }

    /// GN, SiLU, conv, GN+FiLM, SiLU, conv, plus the skip path summed into the second conv's
    /// requantisation; input at `x`, output in a free work buffer.
    fn block(&mut self, b: Block, x: Loc) -> Loc {
        let (level, cin, cout, i) = (b.level, b.cin, b.cout, b.first);
        let a = Self::free(x, None);
        let c = Self::free(x, Some(a));
        let xv = self.view(x, level, cin);
        let av = self.view(Loc::Work(a), level, cin);
        self.norm_layer(i, None, xv, av);
        let bv = self.view(Loc::Work(c), level, cout);
        self.conv_layer(i + 1, av, bv);
        self.norm_layer(i + 2, Some(b.film), bv, bv);
        let out = Loc::Work(a);
        let ov = self.view(out, level, cout);
        if let Some(c2) = conv_at(self.model, i + 3) {
            let skip = match self.model.layers.get(i + 4) {
                Some(Layer::Rescale(r)) => Skip::Rescale(*r, xv),
                Some(Layer::Conv(s)) => Skip::Conv(s, xv),
                _ => {
                    debug_assert!(false, "net: layer {} is not a skip (validation bug)", i + 4);
                    Skip::None
                }
            };
            let mut sat = 0;
            conv(self.arena, bv, ov, c2, skip, Span { begin: 0, end: ov.len }, &mut sat, &mut self.scratch);
            // Saturation happens once, on the sum: count it against the second conv.
            self.stats.add(i + 3, sat);
        }
        out
    }

    /// The level's output is copied into the concat buffer's second half, so the down conv
    /// reads it from a contiguous work buffer (one run of rows per position) instead of from
    /// that strided half.
    fn keep_skip(&mut self, level: usize, x: Loc) -> Loc {
        let w = guaranteed(self.model.dims.widths.get(level).copied(), 0);
        copy_rows(self.arena, self.view(x, level, w), self.view(Loc::SkipHalf(level), level, w));
        x
    }

    fn down(&mut self, index: usize, shape: ConvShape, level: usize, x: Loc) -> Loc {
        let out = Loc::Work(Self::free(x, None));
        let (xv, yv) = (self.view(x, level, shape.cin), self.view(out, level + 1, shape.cout));
        self.conv_layer(index, xv, yv);
        out
    }

    /// The up conv writes the first half of the level's concat buffer; its second half still
    /// holds the skip kept on the way down.
    fn up(&mut self, index: usize, shape: ConvShape, level: usize, x: Loc) -> Loc {
        let xv = self.view(x, level + 1, shape.cin);
        let yv = View { ch: shape.cout, ..self.view(Loc::Concat(level), level, 2 * shape.cout) };
        self.conv_layer(index, xv, yv);
        Loc::Concat(level)
    }

    fn head(&mut self, norm: usize, channels: usize, index: usize, _: ConvShape, x: Loc) -> Loc {
        let d = self.model.dims;
        let regions = self.regions;
        let out_idx = Self::free(x, None);
        let out = Loc::Work(out_idx);
        let y = self.view(out, 0, channels);
        self.norm_layer(norm, None, self.view(x, 0, channels), y);
        let Some(c) = conv_at(self.model, index) else { return out };
        // The output conv writes its rows into dead arena space (the pending area, the concat
        // buffers and the work buffers other than its input), as many positions per tile as
        // fit, so its weights are widened once per tile; then the rows go to the sink in
        // position order. The sink writes only the ring and the x0 root area.
        let work = |i: usize| regions.work.get(i).copied().unwrap_or(regions.total);
        let work_len = work(1) - work(0);
        let low = (regions.pending, work(out_idx).saturating_sub(regions.pending));
        let high = (work(out_idx) + work_len, regions.total.saturating_sub(work(out_idx) + work_len));
        let (base, room) = if low.1 >= high.1 { low } else { high };
        let cout = c.cout.min(MAX_CHANNELS);
        let rows = (room / cout.max(1)).clamp(1, d.window);
        let mut row = [0i16; MAX_CHANNELS];
        let mut sat = 0;
        let mut t0 = 0;
        while t0 < d.window {
            let t1 = (t0 + rows).min(d.window);
            let tile = View { base, len: t1 - t0, ch: cout, stride: cout, rot: 0 };
            conv(self.arena, y, tile, c, Skip::None, Span { begin: t0, end: t1 }, &mut sat, &mut self.scratch);
            for t in t0..t1 {
                let src = base + (t - t0) * cout;
                if let (Some(dst), Some(s)) = (row.get_mut(..cout), self.arena.get(src..src + cout)) {
                    dst.copy_from_slice(s);
                }
                (self.sink)(t, guaranteed(row.get(..cout), &[]), self.arena);
            }
            t0 = t1;
        }
        self.stats.add(index, sat);
        out
    }
}

/// One network pass: reads the motion buffer (ring at `regions.ring`, logical frame 0 at
/// physical frame `ring_start`), and calls `sink(t, x0_row, arena)` with the predicted clean
/// frame of every buffer position `t` in order, in the buffer format. The ring is read only by
/// the first layer, so the sink may update it. `style`: the mix of the blob's styles (none, or
/// a blob without a style table: unstyled).
#[allow(clippy::too_many_arguments)]
pub fn forward(
    model: &Model,
    sched: &ScheduleView,
    style: Option<&StyleMix>,
    regions: &Regions,
    arena: &mut [i16],
    ring_start: usize,
    stats: &mut Stats,
    sink: impl FnMut(usize, &[i16], &mut [i16]),
) {
    let d = model.dims;
    let style = model.styles.as_ref().zip(style.copied()).filter(|(_, m)| !m.is_any());
    let mut p = Pass { model, sched, regions, arena, ring_start, stats, scratch: Scratch::new(), style, sink };
    walk(&d, &mut p, Loc::Ring);
    p.stats.passes += 1;
}
