//! The f64 mirror of the network: the burn weights copied into plain arrays in the order of the
//! core's walk (`tedi_core::graph::walk`), and that walk run in f64, layer for layer,
//! position-major. It is the float side of the float-vs-fixed comparison, the calibration's
//! instrument (each layer's largest magnitude, its input scales and means), and checked
//! against burn in the tests.

use crate::diffusion::level_features;
use crate::model::{ResBlock, Tedi};
use anyhow::{bail, Result};
use burn::nn::conv::Conv1d;
use burn::nn::{GroupNorm, Linear};
use burn::prelude::*;
use tedi_core::blob::Dims;
use tedi_core::graph::{walk, Block, ConvShape, Expected, Plan, Visitor};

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
    /// The style table's rows (`[styles][embed]`, "any" first); empty without a style input.
    pub style: Vec<Vec<f64>>,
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
            style: match &m.style {
                Some(t) => {
                    let [rows, e] = t.val().dims();
                    let v = values(t.val());
                    (0..rows).map(|r| v[r * e..(r + 1) * e].to_vec()).collect()
                }
                None => Vec::new(),
            },
        })
    }

    /// The embedding offset of a style mix (one weight per style row; the "any" row alone
    /// for an empty mix; zeros without a style input).
    pub fn style_row(&self, mix: &[f64]) -> Vec<f64> {
        let e = self.embed2.dout;
        if self.style.is_empty() {
            return vec![0.0; e];
        }
        if mix.is_empty() {
            return self.style[0].clone();
        }
        (0..e).map(|i| self.style.iter().zip(mix).map(|(r, w)| w * r[i]).sum()).collect()
    }

    /// What a style mix changes in every FiLM layer from "any" (the tables fold the "any"
    /// row): per layer `(da, db)` per channel, `da = gamma dscale`, `db = beta dscale + dshift`
    /// with `(dscale, dshift) = W (row - any)` (the FiLM linear without its bias: the change
    /// is linear in the row and the same at every position).
    pub fn style_changes(&self, mix: &[f64]) -> Vec<(Vec<f64>, Vec<f64>)> {
        let any = self.style_row(&[]);
        let delta: Vec<f64> = self.style_row(mix).iter().zip(&any).map(|(r, a)| r - a).collect();
        let plan = Plan::of(&self.dims);
        let mut film = self.film.iter();
        let mut out = Vec::new();
        for (i, (e, _)) in plan.layers.iter().enumerate() {
            if let Expected::Norm { film: true, channels } = e {
                let (Some(lin), FLayer::Norm(norm)) = (film.next(), &self.layers[i]) else { continue };
                let w = |o: usize| (0..lin.din).map(|k| delta[k] * lin.w[k * lin.dout + o]).sum::<f64>();
                let (mut a, mut b) = (Vec::new(), Vec::new());
                for c in 0..*channels {
                    let (dsc, dsh) = (w(c), w(channels + c));
                    a.push(norm.gamma[c] * dsc);
                    b.push(norm.beta[c] * dsc + dsh);
                }
                out.push((a, b));
            }
        }
        out
    }

    /// The combined GroupNorm affine x FiLM of every residual block for a schedule's levels:
    /// `A = gamma (1 + scale)`, `B = beta (1 + scale) + shift`, per (position, channel), with
    /// the "any" style folded in (the blob's tables).
    pub fn film_tables(&self, levels: &[usize]) -> Vec<(Vec<f64>, Vec<f64>)> {
        self.film_tables_styled(levels, &[])
    }

    /// [`FloatNet::film_tables`] for a style mix (one weight per style row; empty: "any").
    pub fn film_tables_styled(&self, levels: &[usize], mix: &[f64]) -> Vec<(Vec<f64>, Vec<f64>)> {
        let offset = self.style_row(mix);
        let mut emb: Vec<Vec<f64>> = levels
            .iter()
            .map(|&l| {
                let f: Vec<f64> = level_features(l, self.level_features).into_iter().map(f64::from).collect();
                let e = self.embed2.apply(&self.embed1.apply(&f).into_iter().map(silu).collect::<Vec<_>>());
                e.iter().zip(&offset).map(|(a, b)| a + b).collect()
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn dims_of_config(c: &Config, channels: usize, joints: usize, contacts: usize) -> Dims {
        crate::quantize::network_dims(c, channels, joints, contacts, 30, 1, 0, 1)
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
