//! Quantisation: the float (burn) model -> the core's weight blob.
//!
//! 1. [`FloatNet`] copies the burn weights into plain f64 arrays in the order of the core's
//!    walk (`tedi_core::graph::walk`) and runs that walk in f64, layer for layer,
//!    position-major; it is the float side of the float-vs-fixed comparison and checked
//!    against burn in the tests.
//! 2. Calibration runs it on real primers noised by each schedule's ramp and on buffers met
//!    along float streaming rollouts; every layer output keeps its largest magnitude. Noise
//!    levels differ per buffer position, so all positions of real streaming buffers are
//!    covered (not only clean or only noisy frames).
//! 3. Each tensor gets a scale `max * margin / 32767`; GroupNorm+SiLU outputs are Q10; conv
//!    input scales are folded into int8 weights per output channel; everything constant for a
//!    schedule (level embeddings, FiLM, posterior coefficients) is precomputed here.

use crate::bundle::Bundle;
use crate::config::InferenceSchedule;
use crate::diffusion::{level_features, Schedule};
use crate::model::{ResBlock, Tedi};
use crate::sampler::Sampler;
use anyhow::{bail, Context, Result};
use burn::nn::conv::Conv1d;
use burn::nn::{GroupNorm, Linear};
use burn::prelude::*;
use tedi_core::blob::{self, Dims};
use tedi_core::blob_write::{name_field, AffineSpec, JointSpec, LayerSpec, PrimerSpec, ScheduleSpec, Spec};
use tedi_core::fixed::Requant;
use tedi_core::graph::{walk, Block, ConvShape, Expected, Plan, Visitor};
use tedi_motion::features;

fn values<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default().into_iter().map(f64::from).collect()
}

#[derive(Clone, Debug)]
pub struct FConv {
    pub cin: usize,
    pub cout: usize,
    pub k: usize,
    pub stride: usize,
    pub upsample: bool,
    /// `[out][in][k]` (burn's layout).
    pub w: Vec<f64>,
    pub b: Vec<f64>,
}

#[derive(Clone, Debug)]
pub struct FNorm {
    pub channels: usize,
    pub groups: usize,
    pub eps: f64,
    pub gamma: Vec<f64>,
    pub beta: Vec<f64>,
}

#[derive(Clone, Debug)]
pub struct FLinear {
    pub din: usize,
    pub dout: usize,
    /// `[in][out]` (burn's layout).
    pub w: Vec<f64>,
    pub b: Vec<f64>,
}

impl FLinear {
    fn of(l: &Linear) -> FLinear {
        let [din, dout] = l.weight.val().dims();
        let b = l.bias.as_ref().map(|b| values(b.val())).unwrap_or_else(|| vec![0.0; dout]);
        FLinear { din, dout, w: values(l.weight.val()), b }
    }
    fn apply(&self, x: &[f64]) -> Vec<f64> {
        (0..self.dout)
            .map(|o| self.b[o] + (0..self.din).map(|i| x[i] * self.w[i * self.dout + o]).sum::<f64>())
            .collect()
    }
}

#[derive(Clone, Debug)]
pub enum FLayer {
    Conv(FConv),
    Norm(FNorm),
    /// Identity residual (no weights).
    Identity,
}

fn fconv(c: &Conv1d, upsample: bool) -> FConv {
    let [cout, cin, k] = c.weight.val().dims();
    let b = c.bias.as_ref().map(|b| values(b.val())).unwrap_or_else(|| vec![0.0; cout]);
    FConv { cin, cout, k, stride: c.stride, upsample, w: values(c.weight.val()), b }
}

fn fnorm(n: &GroupNorm) -> FNorm {
    let c = n.num_channels;
    FNorm {
        channels: c,
        groups: n.num_groups,
        eps: n.epsilon,
        gamma: n.gamma.as_ref().map(|g| values(g.val())).unwrap_or_else(|| vec![1.0; c]),
        beta: n.beta.as_ref().map(|b| values(b.val())).unwrap_or_else(|| vec![0.0; c]),
    }
}

/// The network as plain arrays, in the core's layer order (see `tedi_core::blob::Plan`).
#[derive(Clone, Debug)]
pub struct FloatNet {
    pub dims: Dims,
    pub layers: Vec<FLayer>,
    /// FiLM linear of each residual block, in layer order.
    pub film: Vec<FLinear>,
    pub embed1: FLinear,
    pub embed2: FLinear,
    pub level_features: usize,
}

/// A position-major tensor `[len][ch]` with the scale of each channel (quantisation walk).
#[derive(Clone, Debug)]
struct T {
    len: usize,
    ch: usize,
    v: Vec<f64>,
    s: Vec<f64>,
}

/// What one walk of the graph records or uses.
#[derive(Clone, Debug, Default)]
pub struct Walk {
    /// Largest |output| per layer (block sums at the second conv's index), and of the
    /// pre-SiLU values at GroupNorm layers.
    pub max: Vec<f64>,
    /// Output scale per layer, when quantising.
    pub scales: Option<Vec<f64>>,
    /// Per-input-channel scales each layer saw.
    pub in_scales: Vec<Vec<f64>>,
    /// Per-input-channel sums of each conv's input (real units) and the number of positions
    /// summed, over the calibration walks: the input means that bias correction needs.
    pub in_sum: Vec<Vec<f64>>,
    pub in_count: Vec<f64>,
}

impl Walk {
    fn add_input(&mut self, i: usize, x: &T) {
        if self.scales.is_some() {
            return;
        }
        let sums = &mut self.in_sum[i];
        if sums.len() != x.ch {
            *sums = vec![0.0; x.ch];
        }
        for row in x.v.chunks_exact(x.ch.max(1)) {
            for (s, v) in sums.iter_mut().zip(row) {
                *s += v;
            }
        }
        self.in_count[i] += x.len as f64;
    }

    /// Mean input per channel of conv layer `i` (empty if it was never walked).
    pub fn input_mean(&self, i: usize) -> Vec<f64> {
        let n = self.in_count.get(i).copied().unwrap_or(0.0);
        self.in_sum.get(i).map_or(Vec::new(), |s| if n > 0.0 { s.iter().map(|v| v / n).collect() } else { Vec::new() })
    }
}

pub const Q10: f64 = 1.0 / 1024.0;

fn silu(x: f64) -> f64 {
    x / (1.0 + (-x).exp())
}

/// Collects the burn model's modules in the order of the core's walk, so the f64 mirror's
/// layer list is the blob's by construction.
struct Collect<'m> {
    model: &'m Tedi,
    blocks: std::iter::Chain<
        std::iter::Chain<std::slice::Iter<'m, ResBlock>, std::slice::Iter<'m, ResBlock>>,
        std::slice::Iter<'m, ResBlock>,
    >,
    ups: std::slice::Iter<'m, Conv1d>,
    layers: Vec<FLayer>,
    film: Vec<FLinear>,
    missing: Vec<String>,
}

impl Collect<'_> {
    fn conv(&mut self, index: usize, c: Option<&Conv1d>, shape: ConvShape, what: &str) {
        match c {
            Some(c) => {
                let f = fconv(c, shape.upsample);
                if (f.cin, f.cout, f.k, f.stride) != (shape.cin, shape.cout, shape.kernel, shape.stride) {
                    self.missing.push(format!(
                        "layer {index} ({what}): burn has {}x{} k {} stride {}, the network {shape:?}",
                        f.cin, f.cout, f.k, f.stride
                    ));
                }
                self.layers.push(FLayer::Conv(f));
            }
            None => self.missing.push(format!("layer {index} ({what}): no such module in the burn model")),
        }
    }
}

impl Visitor for Collect<'_> {
    type T = ();
    fn input(&mut self, index: usize, shape: ConvShape, _: ()) {
        self.conv(index, Some(&self.model.input), shape, "input conv");
    }
    fn block(&mut self, b: Block, _: ()) {
        let Some(r) = self.blocks.next() else {
            self.missing.push(format!(
                "layers {}..{}: the burn model has no residual block {}",
                b.first,
                b.first + Block::LAYERS,
                b.film
            ));
            return;
        };
        let [cout, cin, _] = r.conv1.weight.val().dims();
        if (cin, cout) != (b.cin, b.cout) {
            self.missing.push(format!(
                "layers {}..{}: burn's block is {cin} -> {cout}, the network's {} -> {}",
                b.first,
                b.first + Block::LAYERS,
                b.cin,
                b.cout
            ));
        }
        self.layers.push(FLayer::Norm(fnorm(&r.norm1)));
        self.layers.push(FLayer::Conv(fconv(&r.conv1, false)));
        self.layers.push(FLayer::Norm(fnorm(&r.norm2)));
        self.layers.push(FLayer::Conv(fconv(&r.conv2, false)));
        self.layers.push(r.skip.as_ref().map(|s| FLayer::Conv(fconv(s, false))).unwrap_or(FLayer::Identity));
        self.film.push(FLinear::of(&r.film));
    }
    fn keep_skip(&mut self, _: usize, _: ()) {}
    fn down(&mut self, index: usize, shape: ConvShape, level: usize, _: ()) {
        self.conv(index, self.model.downs.get(level), shape, "down conv");
    }
    fn up(&mut self, index: usize, shape: ConvShape, _: usize, _: ()) {
        let c = self.ups.next();
        self.conv(index, c, shape, "up conv");
    }
    fn head(&mut self, _: usize, _: usize, index: usize, shape: ConvShape, _: ()) {
        self.layers.push(FLayer::Norm(fnorm(&self.model.out_norm)));
        self.conv(index, Some(&self.model.output), shape, "output conv");
    }
}

impl FloatNet {
    /// The burn model's weights as the core's layers, walked by `tedi_core::graph::walk`.
    ///
    /// # Errors
    /// When the burn model's modules do not make the network `dims` describes (a module
    /// missing, left over, or of another shape).
    pub fn from_model(m: &Tedi, dims: Dims, level_features: usize) -> Result<FloatNet> {
        let mut c = Collect {
            model: m,
            blocks: m.down_blocks.iter().chain(&m.mid).chain(&m.up_blocks),
            ups: m.ups.iter(),
            layers: Vec::new(),
            film: Vec::new(),
            missing: Vec::new(),
        };
        let (_, count) = walk(&dims, &mut c, ());
        if c.blocks.next().is_some() || c.ups.next().is_some() {
            c.missing.push("the burn model has modules the network does not walk".into());
        }
        if c.layers.len() != count {
            c.missing.push(format!("{} float layers for {count} blob layers", c.layers.len()));
        }
        if !c.missing.is_empty() {
            bail!("the burn model does not match the core's network: {}", c.missing.join("; "));
        }
        let (layers, film) = (c.layers, c.film);
        Ok(FloatNet {
            dims,
            layers,
            film,
            embed1: FLinear::of(&m.embed1),
            embed2: FLinear::of(&m.embed2),
            level_features,
        })
    }

    /// The combined GroupNorm affine x FiLM of every residual block for a schedule's levels:
    /// `A = gamma (1 + scale)`, `B = beta (1 + scale) + shift`, per (position, channel).
    pub fn film_tables(&self, levels: &[usize]) -> Vec<(Vec<f64>, Vec<f64>)> {
        let mut emb: Vec<Vec<f64>> = levels
            .iter()
            .map(|&l| {
                let f: Vec<f64> = level_features(l, self.level_features).into_iter().map(f64::from).collect();
                self.embed2.apply(&self.embed1.apply(&f).into_iter().map(silu).collect::<Vec<_>>())
            })
            .collect();
        let mut per_level = vec![emb.clone()];
        for _ in 1..self.dims.levels {
            emb = emb.chunks(2).map(|p| (0..p[0].len()).map(|i| (p[0][i] + p[1][i]) / 2.0).collect()).collect();
            per_level.push(emb.clone());
        }
        let plan = Plan::of(&self.dims);
        let mut out = Vec::new();
        let mut film = self.film.iter();
        for (i, (e, level)) in plan.layers.iter().enumerate() {
            if let Expected::Norm { film: true, channels } = e {
                let (Some(lin), FLayer::Norm(norm)) = (film.next(), &self.layers[i]) else { continue };
                let emb = &per_level[*level];
                let (mut a, mut b) = (Vec::new(), Vec::new());
                for e in emb {
                    let fs = lin.apply(e);
                    for c in 0..*channels {
                        let (sc, sh) = (fs[c], fs[channels + c]);
                        a.push(norm.gamma[c] * (1.0 + sc));
                        b.push(norm.beta[c] * (1.0 + sc) + sh);
                    }
                }
                out.push((a, b));
            }
        }
        out
    }

    /// One pass over a buffer (`window x channels`, frame-major, normalised): x0, same layout.
    pub fn forward(&self, x: &[f64], film: &[(Vec<f64>, Vec<f64>)], buffer_scale: f64, walk: &mut Walk) -> Vec<f64> {
        let d = self.dims;
        let nl = self.layers.len();
        if walk.max.len() != nl {
            walk.max = vec![0.0; nl];
            walk.in_scales = vec![Vec::new(); nl];
            walk.in_sum = vec![Vec::new(); nl];
            walk.in_count = vec![0.0; nl];
        }
        let mut cx = Cx { net: self, walk, film, skips: Vec::new() };
        let input = T { len: d.window, ch: d.channels, v: x.to_vec(), s: vec![buffer_scale; d.channels] };
        let (out, _) = tedi_core::graph::walk(&d, &mut cx, input);
        out.v
    }
}

fn concat(a: &T, b: &T) -> T {
    let ch = a.ch + b.ch;
    let mut v = Vec::with_capacity(a.len * ch);
    for t in 0..a.len {
        v.extend_from_slice(&a.v[t * a.ch..(t + 1) * a.ch]);
        v.extend_from_slice(&b.v[t * b.ch..(t + 1) * b.ch]);
    }
    T { len: a.len, ch, v, s: a.s.iter().chain(&b.s).copied().collect() }
}

/// The f64 pass as a visitor of the core's walk (layer indices are the blob's).
struct Cx<'a> {
    net: &'a FloatNet,
    walk: &'a mut Walk,
    film: &'a [(Vec<f64>, Vec<f64>)],
    /// The encoder outputs kept for the decoder, innermost last.
    skips: Vec<T>,
}

impl Cx<'_> {
    fn record(&mut self, i: usize, v: &[f64]) {
        let m = v.iter().fold(0f64, |m, x| m.max(x.abs()));
        self.walk.max[i] = self.walk.max[i].max(m);
    }
    fn out_scale(&self, i: usize) -> f64 {
        self.walk.scales.as_ref().map(|s| s[i]).unwrap_or(1.0)
    }

    fn conv_raw(&mut self, x: &T, c: &FConv) -> T {
        let len = if c.upsample { 2 * x.len } else { x.len / c.stride };
        let pad = c.k / 2;
        let mut v = vec![0f64; len * c.cout];
        for t in 0..len {
            for o in 0..c.cout {
                let mut acc = c.b[o];
                for j in 0..c.k {
                    let u = if c.upsample {
                        (t + j).checked_sub(pad).filter(|&u| u < 2 * x.len).map(|u| u / 2)
                    } else {
                        (t * c.stride + j).checked_sub(pad).filter(|&u| u < x.len)
                    };
                    let Some(u) = u else { continue };
                    let row = &x.v[u * x.ch..(u + 1) * x.ch];
                    for (ci, xv) in row.iter().enumerate() {
                        acc += c.w[(o * c.cin + ci) * c.k + j] * xv;
                    }
                }
                v[t * c.cout + o] = acc;
            }
        }
        T { len, ch: c.cout, v, s: Vec::new() }
    }

    fn conv(&mut self, i: usize, x: &T) -> T {
        let FLayer::Conv(c) = &self.net.layers[i] else { panic!("layer {i} is not a conv") };
        self.walk.in_scales[i] = x.s.clone();
        self.walk.add_input(i, x);
        let mut y = self.conv_raw(x, c);
        self.record(i, &y.v);
        y.s = vec![self.out_scale(i); y.ch];
        y
    }

    /// GroupNorm (affine per channel, or the schedule's FiLM table `film`) + SiLU; output Q10.
    fn norm(&mut self, i: usize, film: Option<usize>, x: &T) -> T {
        let FLayer::Norm(n) = &self.net.layers[i] else { panic!("layer {i} is not a norm") };
        self.walk.in_scales[i] = x.s.clone();
        let film = film.map(|f| &self.film[f]);
        let cg = n.channels / n.groups;
        let mut pre = vec![0f64; x.v.len()];
        for g in 0..n.groups {
            let vals: Vec<f64> = (0..x.len)
                .flat_map(|t| (g * cg..(g + 1) * cg).map(move |c| (t, c)))
                .map(|(t, c)| x.v[t * x.ch + c])
                .collect();
            let mean = vals.iter().sum::<f64>() / vals.len() as f64;
            let var = vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / vals.len() as f64;
            let inv = 1.0 / (var + n.eps).sqrt();
            for t in 0..x.len {
                for c in g * cg..(g + 1) * cg {
                    let z = (x.v[t * x.ch + c] - mean) * inv;
                    pre[t * x.ch + c] = match film {
                        Some((a, b)) => z * a[t * x.ch + c] + b[t * x.ch + c],
                        None => z * n.gamma[c] + n.beta[c],
                    };
                }
            }
        }
        self.record(i, &pre);
        T { len: x.len, ch: x.ch, v: pre.into_iter().map(silu).collect(), s: vec![Q10; x.ch] }
    }
}

impl Visitor for Cx<'_> {
    type T = T;
    fn input(&mut self, index: usize, _: ConvShape, x: T) -> T {
        self.conv(index, &x)
    }

    fn block(&mut self, b: Block, x: T) -> T {
        let i = b.first;
        let a = self.norm(i, None, &x);
        let h = self.conv(i + 1, &a);
        let a2 = self.norm(i + 2, Some(b.film), &h);
        let i2 = i + 3;
        let mut y = self.conv(i2, &a2);
        let is = i + 4;
        self.walk.in_scales[is] = x.s.clone();
        match &self.net.layers[is] {
            FLayer::Identity => {
                for (yv, xv) in y.v.iter_mut().zip(&x.v) {
                    *yv += xv;
                }
            }
            FLayer::Conv(c) => {
                self.walk.add_input(is, &x);
                let s = self.conv_raw(&x, c);
                for (yv, sv) in y.v.iter_mut().zip(&s.v) {
                    *yv += sv;
                }
            }
            FLayer::Norm(_) => panic!("layer {is} is not a skip"),
        }
        // The block output is the sum: its range is recorded at the second conv.
        let m = y.v.iter().fold(0f64, |m, v| m.max(v.abs()));
        self.walk.max[i2] = self.walk.max[i2].max(m);
        y.s = vec![self.out_scale(i2); y.ch];
        y
    }

    fn keep_skip(&mut self, _: usize, x: T) -> T {
        self.skips.push(x.clone());
        x
    }

    fn down(&mut self, index: usize, _: ConvShape, _: usize, x: T) -> T {
        self.conv(index, &x)
    }

    fn up(&mut self, index: usize, _: ConvShape, _: usize, x: T) -> T {
        let up = self.conv(index, &x);
        let skip = self.skips.pop().expect("the walk keeps a skip for every up conv");
        concat(&up, &skip)
    }

    fn head(&mut self, norm: usize, _: usize, conv: usize, _: ConvShape, x: T) -> T {
        let a = self.norm(norm, None, &x);
        // The output is in the buffer format (the writer gives the last conv its scale).
        self.conv(conv, &a)
    }
}

/// Settings of `tedi-weights quantize`.
#[derive(Clone, Debug)]
pub struct QuantizeOptions {
    /// Indices into the config's inference schedules to include.
    pub schedules: Vec<usize>,
    /// Bundled primer names to include (all when empty).
    pub primers: Vec<String>,
    /// Float streaming steps per (primer, schedule) for calibration.
    pub calibration_steps: usize,
    /// Headroom on each calibrated range.
    pub margin: f64,
    pub seed: u64,
}

impl Default for QuantizeOptions {
    fn default() -> Self {
        QuantizeOptions { schedules: Vec::new(), primers: Vec::new(), calibration_steps: 96, margin: 1.5, seed: 1 }
    }
}

/// A quantised model: the blob and what the calibration saw.
pub struct Quantized {
    pub blob: Vec<u8>,
    pub buffer_frac_bits: u32,
    pub calibration_passes: usize,
    pub walk: Walk,
    pub schedules: Vec<InferenceSchedule>,
}

pub fn dims_of(b: &Bundle, schedules: usize, primers: usize, max_block: usize) -> Dims {
    let m = &b.config.model;
    let mut widths = [0; blob::MAX_LEVELS];
    for (w, &v) in widths.iter_mut().zip(&m.widths) {
        *w = v;
    }
    let mut d = Dims {
        channels: b.meta.channels,
        joints: b.meta.skeleton.num_joints(),
        contacts: b.meta.skeleton.contacts.len(),
        window: m.window,
        levels: m.widths.len(),
        blocks: m.blocks,
        mid_blocks: m.mid_blocks,
        groups: m.groups,
        in_kernel: m.in_kernel,
        out_kernel: m.out_kernel,
        schedules,
        primers,
        diffusion_levels: b.config.diffusion.levels,
        fps: b.meta.fps.round() as usize,
        buffer_frac_bits: 0,
        widths,
        layers: 0,
        arena_len: 0,
    };
    d.layers = Plan::of(&d).count;
    d.arena_len = blob::arena_len(&d, max_block);
    d
}

/// Primer frames noised by a schedule's ramp (the float sampler's rule, own noise).
fn calibration_buffers(
    b: &Bundle,
    layout: InferenceSchedule,
    primer: &[f32],
    steps: usize,
    seed: u64,
) -> Result<Vec<Vec<f64>>> {
    let mut s = Sampler::new(&b.model, &b.config, layout, b.meta.channels, primer, seed)?;
    let mut out = vec![s.buffer.iter().map(|&v| v as f64).collect()];
    for step in 0..steps {
        s.step();
        // Every 4th buffer: positions move by one block per step, so this still visits each
        // frame at every level of the ramp.
        if step % 4 == 3 {
            out.push(s.buffer.iter().map(|&v| v as f64).collect());
        }
    }
    Ok(out)
}

fn q16(v: f64) -> i32 {
    (v * 65536.0).round().clamp(i32::MIN as f64, i32::MAX as f64) as i32
}

fn sat_i16(v: f64) -> i16 {
    tedi_core::fixed::real_to_i16(v, 0)
}

fn requant(r: f64) -> Result<Requant> {
    Requant::from_real(r).with_context(|| format!("scale {r} has no fixed-point representation"))
}

/// A schedule coefficient in Q30, as the blob stores it.
pub fn q30(v: f64) -> i32 {
    (v * 2f64.powi(30)).round() as i32
}

/// Whether a blob schedule holds the posterior of `layout` (same layout and `ct` at every
/// noisy position, so the same eta): schedules that differ only in eta share a layout.
pub fn blob_schedule_is(view: &tedi_core::blob::ScheduleView<'_>, layout: &InferenceSchedule, sch: &Schedule) -> bool {
    let same = view.history == layout.history && view.slots == layout.slots && view.block == layout.block;
    same && sch
        .buffer_posteriors(layout)
        .iter()
        .enumerate()
        .skip(layout.history)
        .all(|(p, &(_, ct, _))| p < view.post_ct.len() && view.post_ct.get(p) == q30(ct))
}

pub fn quantize(b: &Bundle, opts: &QuantizeOptions) -> Result<Quantized> {
    if !(opts.margin.is_finite() && opts.margin >= 1.0) {
        bail!("calibration margin {} must be a finite number of at least 1", opts.margin);
    }
    let all: Vec<usize> = (0..b.config.inference.len()).collect();
    let sched_idx = if opts.schedules.is_empty() { all } else { opts.schedules.clone() };
    let mut schedules = Vec::new();
    for &i in &sched_idx {
        schedules.push(
            *b.config
                .inference
                .get(i)
                .with_context(|| format!("schedule {i} does not exist; the model has {}", b.config.inference.len()))?,
        );
    }
    let primer_names = if opts.primers.is_empty() { b.primer_names() } else { opts.primers.clone() };
    if primer_names.is_empty() {
        bail!("the model has no primers to calibrate on");
    }
    if primer_names.len() > blob::MAX_PRIMERS {
        bail!("{} primers given, a blob holds at most {}", primer_names.len(), blob::MAX_PRIMERS);
    }
    let primers: Vec<Vec<f32>> = primer_names.iter().map(|n| b.primer(n)).collect::<Result<_>>()?;
    let max_block = schedules.iter().map(|s| s.block).max().unwrap_or(1);
    let mut dims = dims_of(b, schedules.len(), primers.len(), max_block);
    let net = FloatNet::from_model(&b.model, dims, b.config.model.level_features)?;
    let t = b.config.diffusion.levels;
    let films: Vec<_> = schedules.iter().map(|s| net.film_tables(&s.levels(t))).collect();

    // Calibration: float passes over real streaming buffers of every schedule and primer.
    let mut walk = Walk::default();
    let mut buffer_max = 0f64;
    let mut passes = 0;
    for (si, s) in schedules.iter().enumerate() {
        for (pi, p) in primers.iter().enumerate() {
            let seed = opts.seed.wrapping_add((si * 100 + pi) as u64);
            for buf in calibration_buffers(b, *s, p, opts.calibration_steps, seed)? {
                let x0 = net.forward(&buf, &films[si], 1.0, &mut walk);
                buffer_max = buf.iter().chain(&x0).fold(buffer_max, |m, v| m.max(v.abs()));
                passes += 1;
            }
        }
    }
    let frac = ((32767.0 / (buffer_max * opts.margin)).log2().floor() as i32).clamp(6, 12) as u32;
    dims.buffer_frac_bits = frac;
    let s_buf = 2f64.powi(-(frac as i32));
    let scales: Vec<f64> = walk.max.iter().map(|&m| (m * opts.margin).max(1e-6) / 32767.0).collect();
    // One more walk with the scales assigned, to learn each layer's input scales.
    let mut qwalk = Walk { scales: Some(scales.clone()), ..Default::default() };
    let probe = primers[0].iter().map(|&v| v as f64).collect::<Vec<_>>();
    net.forward(&probe, &films[0], s_buf, &mut qwalk);

    // Skeleton.
    let skel = &b.meta.skeleton;
    let joints = skel
        .joints
        .iter()
        .map(|joint| JointSpec {
            parent: joint.parent.map_or(-1, |p| p as i16),
            name: name_field(&joint.name),
            offset: [0, 1, 2].map(|k| q16(joint.offset[k])),
        })
        .collect();
    let norm = &b.meta.normalization;
    let layout = features::layout(skel);
    let mut coupling = Vec::new();
    for j in 0..layout.joints {
        let vx = layout.velocities() + 3 * j;
        for (root, v) in [(1, vx), (2, vx + 2)] {
            coupling.push(requant(norm.std[root] as f64 / norm.std[v] as f64)?);
        }
    }
    // Layers, in the walk's order.
    let plan = Plan::of(&dims);
    let mut layers = Vec::with_capacity(plan.count);
    for (i, (e, _)) in plan.layers.iter().enumerate() {
        let ins = &qwalk.in_scales[i];
        layers.push(match (&net.layers[i], e) {
            (FLayer::Conv(c), Expected::Conv(_)) => {
                // Output scale: the layer's own (for a block's second conv that is the block
                // sum's, recorded at its index), or the buffer format for the last layer.
                let s_out = if i + 1 == plan.count { s_buf } else { scales[i] };
                conv_spec(i, c, ins, &walk.input_mean(i), s_out)?
            }
            (FLayer::Conv(c), Expected::Skip { .. }) => conv_spec(i, c, ins, &walk.input_mean(i), scales[i - 1])?,
            (FLayer::Identity, Expected::Skip { .. }) => LayerSpec::Rescale(requant(ins[0] / scales[i - 1])?),
            (FLayer::Norm(n), Expected::Norm { film, .. }) => {
                let cg = n.channels / n.groups;
                let eps_q8 = (0..n.groups)
                    .map(|g| {
                        let s = ins[g * cg];
                        (n.eps / (s * s) * 256.0).round().min(i32::MAX as f64) as i32
                    })
                    .collect();
                let affine = if *film { None } else { Some(affine_spec(&n.gamma, &n.beta)?) };
                LayerSpec::Norm { channels: n.channels, groups: n.groups, eps_q8, affine }
            }
            (l, e) => bail!("layer {i}: float layer {l:?} does not match the plan's {e:?}"),
        });
    }
    // Schedules.
    let sch = Schedule::cosine(t, b.config.diffusion.cosine_s);
    let noise_fold = 2f64.powi(frac as i32 - tedi_core::noise::NOISE_FRAC_BITS as i32);
    let mut blob_schedules = Vec::new();
    for (si, s) in schedules.iter().enumerate() {
        let level = s.levels(t);
        let k = level.len();
        let (mut c0, mut ct, mut sg, mut na, mut ns) = (vec![0; k], vec![0; k], vec![0; k], vec![0; k], vec![0; k]);
        let posteriors = sch.buffer_posteriors(s);
        for p in 0..k {
            let ab = sch.alpha_bar[level[p]];
            na[p] = q30(ab.sqrt());
            ns[p] = q30((1.0 - ab).sqrt() * noise_fold);
            if p >= s.history {
                let (a, c, sigma) = posteriors[p];
                c0[p] = q30(a);
                ct[p] = q30(c);
                // A positive sigma must stay positive: it decides whether noise is drawn.
                sg[p] = if sigma > 0.0 { q30(sigma * noise_fold).max(1) } else { 0 };
            }
        }
        blob_schedules.push(ScheduleSpec {
            history: s.history,
            slots: s.slots,
            block: s.block,
            level: level.iter().map(|&l| l as u16).collect(),
            post_c0: c0,
            post_ct: ct,
            post_sigma: sg,
            noise_a: na,
            noise_s: ns,
            film: films[si].iter().map(|(a, bb)| affine_spec(a, bb)).collect::<Result<_>>()?,
        });
    }
    let primer_specs = primer_names
        .iter()
        .zip(&primers)
        .map(|(name, p)| PrimerSpec { name: name_field(name), frames: buffer_frames(p, frac) })
        .collect();
    let spec = Spec {
        dims,
        joints,
        contact_joints: skel.contacts.iter().map(|c| c.joint as u16).collect(),
        mean: norm.mean.iter().map(|&m| q16(m as f64)).collect(),
        std: norm.std.iter().map(|&s| q16(s as f64)).collect(),
        coupling,
        layers,
        schedules: blob_schedules,
        primers: primer_specs,
    };
    let blob = spec.write();
    tedi_core::blob::Model::parse(&blob).map_err(|e| anyhow::anyhow!("the written blob does not parse: {e}"))?;
    Ok(Quantized { blob, buffer_frac_bits: frac, calibration_passes: passes, walk, schedules })
}

/// Frames (normalised f32, frame-major) in the buffer format of `frac_bits` fraction bits,
/// saturated to i16: how primers go into a blob and guides and clips into a stream.
pub fn buffer_frames(frames: &[f32], frac_bits: u32) -> Vec<i16> {
    frames.iter().map(|&v| tedi_core::fixed::real_to_i16(v as f64, frac_bits)).collect()
}

/// An affine table: i16 scales with one requant (scale = largest magnitude / 32767), i16 Q10
/// shifts.
fn affine_spec(a: &[f64], b: &[f64]) -> Result<AffineSpec> {
    let amax = a.iter().fold(0f64, |m, v| m.max(v.abs())).max(1e-9);
    let sa = amax / 32767.0;
    Ok(AffineSpec {
        scale: a.iter().map(|&v| sat_i16(v / sa)).collect(),
        shift: b.iter().map(|&v| sat_i16(v / Q10)).collect(),
        scale_requant: requant(sa)?,
    })
}

/// A conv layer: int8 weights per output channel (input scales folded in), i32 biases,
/// requantisation to `s_out`. Bias correction: rounding the weights changes each output's
/// mean by `sum (w_q - w) E[x]`, which no later layer undoes and which the streaming buffer
/// accumulates over its passes (seen as a calmer integer stream); the bias takes it back,
/// from the calibration walks' input means `in_mean` (empty: no correction).
fn conv_spec(i: usize, c: &FConv, in_scales: &[f64], in_mean: &[f64], s_out: f64) -> Result<LayerSpec> {
    if in_scales.len() != c.cin {
        bail!("layer {i}: {} input scales for {} input channels", in_scales.len(), c.cin);
    }
    let mut sw = vec![0f64; c.cout];
    let mut bias_shift = Vec::with_capacity(c.cout);
    let mut q = Vec::with_capacity(c.cout * c.k * c.cin);
    for o in 0..c.cout {
        let folded = |j: usize, ci: usize| c.w[(o * c.cin + ci) * c.k + j] * in_scales[ci];
        let m = (0..c.k)
            .flat_map(|j| (0..c.cin).map(move |ci| (j, ci)))
            .fold(0f64, |m, (j, ci)| m.max(folded(j, ci).abs()));
        sw[o] = if m > 0.0 { m / 127.0 } else { 1.0 };
        let mut shift = 0f64;
        for j in 0..c.k {
            for ci in 0..c.cin {
                let qv = (folded(j, ci) / sw[o]).round().clamp(-127.0, 127.0);
                q.push(qv as i8);
                if let Some(mean) = in_mean.get(ci) {
                    // In accumulator units of this output: (q - w / sw) x_int, x_int = x / s_in.
                    shift += (qv - folded(j, ci) / sw[o]) * mean / in_scales[ci];
                }
            }
        }
        bias_shift.push(shift);
    }
    let room = (i32::MAX as i64 - 127 * 32768 * (c.cin * c.k) as i64) as f64;
    let bias = (0..c.cout).map(|o| (c.b[o] / sw[o] - bias_shift[o]).round().clamp(-room, room) as i32).collect();
    let requant = sw.iter().map(|&s| requant(s / s_out)).collect::<Result<_>>()?;
    Ok(LayerSpec::Conv {
        cin: c.cin,
        cout: c.cout,
        kernel: c.k,
        stride: c.stride,
        upsample: c.upsample,
        weights: q,
        bias,
        requant,
    })
}

/// Runs the core's integer forward pass on one float buffer (quantised to the buffer format);
/// returns x0 in normalised float units.
pub fn core_predict(model: &tedi_core::blob::Model, schedule: usize, buffer: &[f64]) -> Result<Vec<f64>> {
    Ok(core_predict_stats(model, schedule, buffer)?.0)
}

/// Sizes and costs of a blob, as `tedi-weights inspect --blob` prints them.
pub fn describe_blob(bytes: &[u8]) -> Result<String> {
    use std::fmt::Write;
    let m = tedi_core::blob::Model::parse(bytes).map_err(|e| anyhow::anyhow!("{e}"))?;
    let d = m.dims;
    let plan = Plan::of(&d);
    let (mut weights, mut biases, mut macs) = (0usize, 0usize, 0usize);
    let mut gn_values = 0usize;
    let mut per_layer = Vec::new();
    for (i, (layer, (_, level))) in m.layers.iter().zip(plan.layers.iter()).enumerate() {
        let len = d.window >> level;
        match layer {
            tedi_core::blob::Layer::Conv(c) => {
                weights += c.weights.len();
                biases += c.cout;
                let n = c.cout * c.cin * c.kernel * len;
                macs += n;
                per_layer.push((n, i, c.cin, c.cout, c.kernel, len));
            }
            tedi_core::blob::Layer::Norm(n) => gn_values += n.channels * len,
            tedi_core::blob::Layer::Rescale(_) => {}
        }
    }
    let film_values: usize = m.schedules.first().map(|s| s.film.iter().map(|f| f.scale.len()).sum()).unwrap_or(0);
    let mut o = String::new();
    writeln!(o, "blob: {} bytes (flash), format version {}", m.bytes, tedi_core::blob::VERSION)?;
    writeln!(
        o,
        "model: window {}, channels {}, joints {}, widths {:?}, blocks {}, mid {}, groups {}, {} layers",
        d.window,
        d.channels,
        d.joints,
        &d.widths[..d.levels],
        d.blocks,
        d.mid_blocks,
        d.groups,
        d.layers
    )?;
    writeln!(
        o,
        "buffer format: i16 with {} fraction bits (range +-{})",
        d.buffer_frac_bits,
        1 << (15 - d.buffer_frac_bits)
    )?;
    writeln!(
        o,
        "parameters: {weights} int8 conv weights + {biases} i32 biases (embedding MLP and FiLM folded into tables)"
    )?;
    writeln!(o, "per-schedule FiLM tables: {film_values} (scale, shift) pairs = {} bytes each", 4 * film_values)?;
    writeln!(
        o,
        "multiply-accumulates per pass: {macs} ({:.2} M) in convolutions, plus {gn_values} group-norm/SiLU values",
        macs as f64 / 1e6
    )?;
    for (i, s) in m.schedules.iter().enumerate() {
        writeln!(
            o,
            "schedule {i}: history {}, {} slots x {} frames: {:.2} M MACs per emitted frame",
            s.history,
            s.slots,
            s.block,
            macs as f64 / s.block as f64 / 1e6
        )?;
    }
    per_layer.sort_by_key(|p| std::cmp::Reverse(p.0));
    writeln!(o, "costliest layers (MACs per pass):")?;
    for (n, i, cin, cout, k, len) in per_layer.iter().take(6) {
        writeln!(
            o,
            "  layer {i:2}: conv {cin} -> {cout}, kernel {k}, {len} positions: {:.2} M ({:.0}%)",
            *n as f64 / 1e6,
            100.0 * *n as f64 / macs as f64
        )?;
    }
    let names: Vec<&str> = m.primers.iter().map(|p| p.name()).collect();
    writeln!(o, "primers: {names:?} ({} bytes each)", 2 * d.window * d.channels)?;
    writeln!(o, "arena: {} i16 elements = {} bytes (RAM)", d.arena_len, 2 * d.arena_len)?;
    Ok(o)
}

/// Error of the integer pass against the float (burn) pass on one buffer.
#[derive(Clone, Copy, Debug, Default)]
pub struct PassError {
    /// RMS(core - float) / RMS(float) over all x0 values.
    pub relative_rms: f64,
    /// Largest |core - float| (normalised units).
    pub max_abs: f64,
    /// Largest |f64 graph - burn|: checks that the mirrored graph is the model.
    pub graph_max_abs: f64,
    pub saturations: u64,
    /// Least-squares slope of core on float x0 (through the origin): below 1 the integer
    /// network predicts calmer frames than the float one, which compounds over a stream.
    pub gain: f64,
}

/// Compares the blob's integer pass with the float model on streaming buffers met by the
/// float sampler (seeds not used for calibration), per schedule of the blob.
pub fn pass_errors(b: &Bundle, q: &Quantized, primer: &str, buffers: usize, seed: u64) -> Result<Vec<PassError>> {
    let model = tedi_core::blob::Model::parse(&q.blob).map_err(|e| anyhow::anyhow!("{e}"))?;
    let net = FloatNet::from_model(&b.model, model.dims, b.config.model.level_features)?;
    let p = b.primer(primer)?;
    let mut out = Vec::new();
    for (si, s) in q.schedules.iter().enumerate() {
        let film = net.film_tables(&s.levels(b.config.diffusion.levels));
        let mut sampler = Sampler::new(&b.model, &b.config, *s, b.meta.channels, &p, seed)?;
        let mut e = PassError::default();
        let (mut num, mut den, mut cross) = (0f64, 0f64, 0f64);
        for _ in 0..buffers {
            for _ in 0..7 {
                sampler.step();
            }
            let buf: Vec<f64> = sampler.buffer.iter().map(|&v| v as f64).collect();
            let float: Vec<f64> = sampler.predict().into_iter().map(f64::from).collect();
            let graph = net.forward(&buf, &film, 1.0, &mut Walk::default());
            let (core, sat) = core_predict_stats(&model, si, &buf)?;
            e.saturations += sat;
            for ((c, f), g) in core.iter().zip(&float).zip(&graph) {
                num += (c - f).powi(2);
                den += f * f;
                cross += c * f;
                e.max_abs = e.max_abs.max((c - f).abs());
                e.graph_max_abs = e.graph_max_abs.max((g - f).abs());
            }
        }
        e.relative_rms = (num / den.max(1e-30)).sqrt();
        e.gain = cross / den.max(1e-30);
        out.push(e);
    }
    Ok(out)
}

fn core_predict_stats(model: &tedi_core::blob::Model, schedule: usize, buffer: &[f64]) -> Result<(Vec<f64>, u64)> {
    let d = model.dims;
    let s_buf = 2f64.powi(d.buffer_frac_bits as i32);
    let regions = tedi_core::arena::Regions::of(&d, model.schedules.iter().map(|s| s.block).max().unwrap_or(1));
    let mut arena = vec![0i16; regions.total];
    for (dst, &v) in arena[regions.ring..].iter_mut().zip(buffer) {
        *dst = sat_i16(v * s_buf);
    }
    let sched = model.schedule(schedule).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut out = vec![0f64; d.window * d.channels];
    let mut stats = tedi_core::net::Stats::default();
    tedi_core::net::forward(model, sched, &regions, &mut arena, 0, &mut stats, |t, row, _| {
        for (c, &v) in row.iter().enumerate() {
            out[t * d.channels + c] = v as f64 / s_buf;
        }
    });
    Ok((out, stats.total_saturations()))
}

/// The accuracy lines `quantize` prints.
pub fn accuracy_report(b: &Bundle, q: &Quantized) -> Result<String> {
    use std::fmt::Write;
    let mut o = String::new();
    let primer = b.primer_names().first().cloned().context("no primer")?;
    let errs = pass_errors(b, q, &primer, 4, 9999)?;
    for (s, e) in q.schedules.iter().zip(&errs) {
        writeln!(
            o,
            "schedule H={} {}x{}{}: integer vs float x0 on 4 streaming buffers: relative RMS {:.4}, gain {:.4}, max |err| {:.4}, {} saturations; f64 graph vs burn max |diff| {:.1e}",
            s.history, s.slots, s.block, s.eta_label(), e.relative_rms, e.gain, e.max_abs, e.saturations, e.graph_max_abs
        )?;
    }
    Ok(o)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn dims_of_config(c: &Config, channels: usize, joints: usize, contacts: usize) -> Dims {
        let m = &c.model;
        let mut widths = [0; blob::MAX_LEVELS];
        widths[..m.widths.len()].copy_from_slice(&m.widths);
        Dims {
            channels,
            joints,
            contacts,
            window: m.window,
            levels: m.widths.len(),
            blocks: m.blocks,
            mid_blocks: m.mid_blocks,
            groups: m.groups,
            in_kernel: m.in_kernel,
            out_kernel: m.out_kernel,
            schedules: 1,
            primers: 0,
            diffusion_levels: c.diffusion.levels,
            fps: 30,
            buffer_frac_bits: 10,
            widths,
            layers: 0,
            arena_len: 0,
        }
    }

    /// The burn model and the core's walk are one network: for the default config and the
    /// research configs that change its shape, every module lands on the walk's layer of the
    /// same shape, and the conv MACs the walk counts equal those `inspect` counts from the
    /// burn modules in the order of `Tedi::forward`.
    #[test]
    fn the_burn_model_is_the_network_the_core_walks() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let device = Device::flex();
        for path in [
            "models/default/config.json",
            "research/configs/default-ink3-w56-scratch.json",
            "research/configs/default-minsnr5-k1-scratch.json",
        ] {
            let c = Config::load(&root.join(path)).unwrap();
            let (joints, contacts) = (21, 4);
            let channels = 4 + 12 * joints + contacts;
            let model = Tedi::new(&c.model, channels, &device);
            let d = dims_of_config(&c, channels, joints, contacts);
            let net =
                FloatNet::from_model(&model, d, c.model.level_features).unwrap_or_else(|e| panic!("{path}: {e:#}"));
            let plan = Plan::of(&d);
            assert_eq!(net.layers.len(), plan.count, "{path}");
            assert_eq!(
                net.film.len(),
                plan.layers.iter().filter(|(e, _)| matches!(e, Expected::Norm { film: true, .. })).count()
            );
            for (i, (l, (e, _))) in net.layers.iter().zip(plan.layers.iter()).enumerate() {
                let ok = match (l, e) {
                    (FLayer::Conv(f), Expected::Conv(s)) => {
                        (f.cin, f.cout, f.k, f.stride, f.upsample) == (s.cin, s.cout, s.kernel, s.stride, s.upsample)
                    }
                    (FLayer::Conv(f), Expected::Skip { cin, cout }) => {
                        (f.cin, f.cout, f.k) == (*cin, *cout, 1) && cin != cout
                    }
                    (FLayer::Identity, Expected::Skip { cin, cout }) => cin == cout,
                    (FLayer::Norm(n), Expected::Norm { channels, .. }) => {
                        n.channels == *channels && n.groups == d.groups
                    }
                    _ => false,
                };
                assert!(ok, "{path}: layer {i}: burn {l:?} against the walk's {e:?}");
            }
            assert_eq!(plan.conv_macs(d.window), crate::inspect::macs(&model, d.window).conv, "{path}");
        }
    }

    #[test]
    fn a_burn_model_of_another_shape_is_refused_with_the_layer_named() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let c = Config::load(&root.join("models/default/config.json")).unwrap();
        let channels = 4 + 12 * 21 + 4;
        let mut narrow = c.model.clone();
        narrow.widths = vec![56, 80, 112];
        let model = Tedi::new(&narrow, channels, &Device::flex());
        let e = FloatNet::from_model(&model, dims_of_config(&c, channels, 21, 4), c.model.level_features).unwrap_err();
        assert!(format!("{e:#}").contains("layer 0 (input conv)"), "{e:#}");
    }
}
