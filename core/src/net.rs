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

use crate::blob::{Dims, Layer, Model, ScheduleView, MAX_CHANNELS, MAX_LAYERS};
use crate::conv::{conv, Scratch, Skip, Span};
use crate::fixed::round_shift;
use crate::norm::group_norm_silu;
use crate::tables::SILU_Q10;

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

/// Where a tensor lives in the arena: position `t`, channel `c` is at
/// `base + ((t + rot) % len) * stride + c` (`rot` is the ring offset of the motion buffer).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct View {
    pub base: usize,
    pub len: usize,
    pub ch: usize,
    pub stride: usize,
    pub rot: usize,
}

impl View {
    #[inline]
    pub(crate) fn row(&self, t: usize) -> usize {
        if self.rot == 0 && t < self.len {
            return self.base + t * self.stride;
        }
        let p = if self.len == 0 { 0 } else { (t + self.rot) % self.len };
        self.base + p * self.stride
    }
}

/// Arena regions (offsets in i16 elements), fixed for a model; see [`Regions::of`].
#[derive(Clone, Copy, Debug)]
pub struct Regions {
    pub ring: usize,
    pub x0_root: usize,
    pub pending: usize,
    pub concat: [usize; crate::blob::MAX_LEVELS],
    pub work: [usize; 3],
    pub total: usize,
}

impl Regions {
    pub fn of(d: &Dims, max_block: usize) -> Regions {
        let (k, c) = (d.window, d.channels);
        let mut at = 0;
        let mut take = |n: usize| {
            let s = at;
            at += n;
            s
        };
        let ring = take(k * c);
        let x0_root = take(3 * k);
        let pending = take(max_block * c);
        let mut concat = [0; crate::blob::MAX_LEVELS];
        let mut work_len = 0;
        for l in 0..d.levels {
            let w = d.widths.get(l).copied().unwrap_or(0);
            if l + 1 < d.levels {
                if let Some(slot) = concat.get_mut(l) {
                    *slot = take((k >> l) * 2 * w);
                }
                work_len = work_len.max((k >> l) * 2 * w);
            } else {
                work_len = work_len.max((k >> l) * w);
            }
        }
        let work = [take(work_len), take(work_len), take(work_len)];
        Regions { ring, x0_root, pending, concat, work, total: at }
    }
}

/// SiLU of a Q10 value, Q10.
#[inline]
pub fn silu_q10(v: i16) -> i16 {
    let u = (v as i32 + 32768) as usize;
    let (i, frac) = (u >> 6, (u & 63) as i64);
    let a = SILU_Q10.get(i).copied().unwrap_or(0) as i64;
    let b = SILU_Q10.get(i + 1).copied().unwrap_or(0) as i64;
    (a + round_shift((b - a) * frac, 6)) as i16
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

/// Where a block's tensors live.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Loc {
    Work(usize),
    /// The whole concat buffer of a level (both halves).
    Concat(usize),
    /// The skip half (second half) of a level's concat buffer.
    SkipHalf(usize),
}

struct Pass<'m, 'a, 's> {
    model: &'m Model<'a>,
    sched: &'s ScheduleView<'a>,
    regions: &'m Regions,
    stats: &'m mut Stats,
    layer: usize,
    film: usize,
    scratch: Scratch,
}

impl<'m, 'a> Pass<'m, 'a, '_> {
    fn view(&self, loc: Loc, level: usize, ch: usize) -> View {
        let d = &self.model.dims;
        let len = d.window >> level;
        let w = d.widths.get(level).copied().unwrap_or(0);
        let concat = self.regions.concat.get(level).copied().unwrap_or(0);
        match loc {
            Loc::Work(i) => View { base: self.regions.work.get(i).copied().unwrap_or(0), len, ch, stride: ch, rot: 0 },
            Loc::Concat(_) => View { base: concat, len, ch: 2 * w, stride: 2 * w, rot: 0 },
            Loc::SkipHalf(_) => View { base: concat + w, len, ch: w, stride: 2 * w, rot: 0 },
        }
    }

    fn next(&mut self) -> (usize, Option<&'m Layer<'a>>) {
        let i = self.layer;
        self.layer += 1;
        (i, self.model.layers.get(i))
    }

    fn conv_layer(&mut self, arena: &mut [i16], x: View, y: View) {
        let (i, layer) = self.next();
        if let Some(Layer::Conv(c)) = layer {
            let mut sat = 0;
            conv(arena, x, y, c, Skip::None, Span { begin: 0, end: y.len }, &mut sat, &mut self.scratch);
            self.stats.add(i, sat);
        }
    }

    fn norm_layer(&mut self, arena: &mut [i16], x: View, y: View) {
        let (i, layer) = self.next();
        if let Some(Layer::Norm(n)) = layer {
            let (affine, film) = match n.affine {
                Some(a) => (Some(a), false),
                None => {
                    let a = self.sched.film.get(self.film).copied();
                    self.film += 1;
                    (a, true)
                }
            };
            if let Some(a) = affine {
                let mut sat = 0;
                group_norm_silu(arena, x, y, n, &a, film, &mut sat);
                self.stats.add(i, sat);
            }
        }
    }

    /// GN, SiLU, conv, GN+FiLM, SiLU, conv, plus the skip path; input at `x`, output in a free
    /// work buffer (returned).
    fn res_block(&mut self, arena: &mut [i16], x: Loc, cin: usize, cout: usize, level: usize) -> Loc {
        let free: heapless::Vec<usize, 3> = (0..3).filter(|&i| Loc::Work(i) != x).collect();
        let (a, b) = (free.first().copied().unwrap_or(0), free.get(1).copied().unwrap_or(1));
        let xv = self.view(x, level, cin);
        let av = self.view(Loc::Work(a), level, cin);
        self.norm_layer(arena, xv, av);
        let bv = self.view(Loc::Work(b), level, cout);
        self.conv_layer(arena, av, bv);
        self.norm_layer(arena, bv, bv);
        let out = Loc::Work(a);
        let ov = self.view(out, level, cout);
        let (i2, conv2) = self.next();
        let (i3, skip) = self.next();
        if let Some(Layer::Conv(c2)) = conv2 {
            let skip = match skip {
                Some(Layer::Rescale(r)) => Skip::Rescale(*r, xv),
                Some(Layer::Conv(s)) => Skip::Conv(s, xv),
                _ => Skip::None,
            };
            let mut sat = 0;
            conv(arena, bv, ov, c2, skip, Span { begin: 0, end: ov.len }, &mut sat, &mut self.scratch);
            // Saturation happens once, on the sum: count it against the second conv.
            self.stats.add(i2, sat);
        }
        let _ = i3;
        out
    }
}

/// One network pass: reads the motion buffer (ring at `regions.ring`, logical frame 0 at
/// physical frame `ring_start`), and calls `sink(t, x0_row, arena)` with the predicted clean
/// frame of every buffer position `t` in order, in the buffer format. The ring is read only by
/// the first layer, so the sink may update it.
pub fn forward(
    model: &Model,
    sched: &ScheduleView,
    regions: &Regions,
    arena: &mut [i16],
    ring_start: usize,
    stats: &mut Stats,
    mut sink: impl FnMut(usize, &[i16], &mut [i16]),
) {
    let d = model.dims;
    let n = d.levels;
    let w = |l: usize| d.widths.get(l).copied().unwrap_or(0);
    let mut p = Pass { model, sched, regions, stats, layer: 0, film: 0, scratch: Scratch::new() };
    let ring = View { base: regions.ring, len: d.window, ch: d.channels, stride: d.channels, rot: ring_start };
    let mut cur = Loc::Work(0);
    let v0 = p.view(cur, 0, w(0));
    p.conv_layer(arena, ring, v0);
    for l in 0..n {
        for _ in 0..d.blocks {
            cur = p.res_block(arena, cur, w(l), w(l), l);
        }
        if l + 1 < n && d.blocks > 0 {
            // The level's output is saved for the skip connection by a copy into the concat
            // buffer's second half, so the down conv below reads it from a contiguous work
            // buffer (one run of rows per position) instead of from that strided half.
            copy_rows(arena, p.view(cur, l, w(l)), p.view(Loc::SkipHalf(l), l, w(l)));
        }
        if l + 1 < n {
            let x = p.view(cur, l, w(l));
            let next = Loc::Work((0..3).find(|&i| Loc::Work(i) != cur).unwrap_or(0));
            let y = p.view(next, l + 1, w(l + 1));
            p.conv_layer(arena, x, y);
            cur = next;
        }
    }
    for _ in 0..d.mid_blocks {
        cur = p.res_block(arena, cur, w(n - 1), w(n - 1), n - 1);
    }
    for l in (0..n.saturating_sub(1)).rev() {
        let x = p.view(cur, l + 1, w(l + 1));
        // The up conv writes the first half of the level's concat buffer; its second half
        // still holds the skip saved on the way down.
        let y = View { ch: w(l), ..p.view(Loc::Concat(l), l, 2 * w(l)) };
        p.conv_layer(arena, x, y);
        cur = Loc::Concat(l);
        for k in 0..d.blocks.max(1) {
            let cin = if k == 0 { 2 * w(l) } else { w(l) };
            cur = p.res_block(arena, cur, cin, w(l), l);
        }
    }
    let x = p.view(cur, 0, w(0));
    let out = Loc::Work((0..3).find(|&i| Loc::Work(i) != cur).unwrap_or(0));
    let y = p.view(out, 0, w(0));
    p.norm_layer(arena, x, y);
    let (i, layer) = p.next();
    if let Some(Layer::Conv(c)) = layer {
        // The output conv writes its rows into dead arena space (the pending area, the concat
        // buffers and the work buffers other than its input), as many positions per tile as
        // fit, so its weights are widened once per tile; then the rows go to the sink in
        // position order. The sink writes only the ring and the x0 root area.
        let out_idx = (0..3).find(|&i| Loc::Work(i) == out).unwrap_or(0);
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
            conv(arena, y, tile, c, Skip::None, Span { begin: t0, end: t1 }, &mut sat, &mut p.scratch);
            for t in t0..t1 {
                let src = base + (t - t0) * cout;
                if let (Some(dst), Some(s)) = (row.get_mut(..cout), arena.get(src..src + cout)) {
                    dst.copy_from_slice(s);
                }
                sink(t, row.get(..cout).unwrap_or(&[]), arena);
            }
            t0 = t1;
        }
        p.stats.add(i, sat);
    }
    p.stats.passes += 1;
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    #[test]
    fn silu_table_is_silu() {
        let mut worst = 0f64;
        for v in i16::MIN..=i16::MAX {
            let x = v as f64 / 1024.0;
            let exact = x / (1.0 + (-x).exp());
            let got = silu_q10(v) as f64 / 1024.0;
            // Clamped at the top: silu(32) = 32 does not fit Q10.
            if exact < 31.99 {
                worst = worst.max((got - exact).abs());
            }
        }
        // Table rounding (half an LSB) plus linear interpolation (h^2/8 max|f''| = 2.4e-4)
        // plus the interpolation rounding (half an LSB).
        assert!(worst < 1.0 / 1024.0 + 2.5e-4, "worst {worst}");
    }
}
