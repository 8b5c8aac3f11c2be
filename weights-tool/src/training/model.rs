//! The float TEDi network (burn): a 1D U-Net over time (paper §3.3) with a per-frame
//! noise-level embedding feeding FiLM scale/shift into every residual block.
//!
//! Only operations the integer core can reproduce: conv1d (k = 1 or 3, stride 1 or 2, zero
//! padding), GroupNorm, SiLU, linear layers, nearest-neighbour upsampling, pair averaging of the
//! embedding sequence, additions, products and channel concatenation.

use crate::config::ModelConfig;
use burn::module::Param;
use burn::nn::conv::{Conv1d, Conv1dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig1d};
use burn::prelude::*;
use burn::tensor::activation::silu;
use burn::tensor::Distribution;
#[derive(Module, Debug)]
pub struct ResBlock {
    pub norm1: GroupNorm,
    pub conv1: Conv1d,
    pub norm2: GroupNorm,
    pub film: Linear,
    pub conv2: Conv1d,
    pub skip: Option<Conv1d>,
}

fn conv(cin: usize, cout: usize, kernel: usize, stride: usize, device: &Device) -> Conv1d {
    Conv1dConfig::new(cin, cout, kernel)
        .with_stride(stride)
        .with_padding(PaddingConfig1d::Explicit(kernel / 2, kernel / 2))
        .init(device)
}

impl ResBlock {
    pub fn new(cin: usize, cout: usize, groups: usize, embed: usize, device: &Device) -> ResBlock {
        ResBlock {
            norm1: GroupNormConfig::new(groups, cin).init(device),
            conv1: conv(cin, cout, 3, 1, device),
            norm2: GroupNormConfig::new(groups, cout).init(device),
            film: LinearConfig::new(embed, 2 * cout).init(device),
            conv2: conv(cout, cout, 3, 1, device),
            skip: (cin != cout).then(|| conv(cin, cout, 1, 1, device)),
        }
    }

    /// `x`: [B, C, L]; `emb`: [B, L, E] (the level embedding at this resolution); `dropout`:
    /// probability of zeroing an activation before the second conv (0 at inference).
    pub fn forward(&self, x: Tensor<3>, emb: Tensor<3>, dropout: f64) -> Tensor<3> {
        let h = self.conv1.forward(silu(self.norm1.forward(x.clone())));
        let [_, c, _] = h.dims();
        let film = self.film.forward(emb).swap_dims(1, 2); // [B, 2C, L]
        let scale = film.clone().narrow(1, 0, c);
        let shift = film.narrow(1, c, c);
        let h = film_apply(self.norm2.forward(h), scale, shift);
        let h = self.conv2.forward(drop(silu(h), dropout));
        let skip = match &self.skip {
            Some(s) => s.forward(x),
            None => x,
        };
        h + skip
    }
}

/// Inverted dropout: zero each value with probability `p`, scale the rest by 1 / (1 - p).
/// The mask comes from the device's generator, which training reseeds every step.
fn drop(h: Tensor<3>, p: f64) -> Tensor<3> {
    if p <= 0.0 {
        return h;
    }
    let keep = h.random_like(Distribution::Bernoulli(1.0 - p));
    (h * keep).mul_scalar(1.0 / (1.0 - p))
}

/// FiLM: `h * (1 + scale) + shift`, per channel and position.
pub fn film_apply(h: Tensor<3>, scale: Tensor<3>, shift: Tensor<3>) -> Tensor<3> {
    h.clone() * scale + h + shift
}

#[derive(Module, Debug)]
pub struct Tedi {
    pub embed1: Linear,
    pub embed2: Linear,
    pub input: Conv1d,
    pub down_blocks: Vec<ResBlock>,
    pub downs: Vec<Conv1d>,
    pub mid: Vec<ResBlock>,
    pub ups: Vec<Conv1d>,
    pub up_blocks: Vec<ResBlock>,
    pub out_norm: GroupNorm,
    pub output: Conv1d,
    /// The style table [styles, E] ("any" first), added to the level embedding after its
    /// MLP; `None` without a style input (`model.styles` 0).
    pub style: Option<Param<Tensor<2>>>,
    pub levels: usize,
    pub blocks: usize,
}

impl Tedi {
    pub fn new(cfg: &ModelConfig, channels: usize, device: &Device) -> Tedi {
        let e = cfg.embed_width;
        let g = cfg.groups;
        let w = &cfg.widths;
        let n = w.len();
        let mut down_blocks = Vec::new();
        let mut downs = Vec::new();
        for l in 0..n {
            for _ in 0..cfg.blocks {
                down_blocks.push(ResBlock::new(w[l], w[l], g, e, device));
            }
            if l + 1 < n {
                downs.push(conv(w[l], w[l + 1], 3, 2, device));
            }
        }
        let mid = (0..cfg.mid_blocks).map(|_| ResBlock::new(w[n - 1], w[n - 1], g, e, device)).collect();
        let mut ups = Vec::new();
        let mut up_blocks = Vec::new();
        for l in (0..n - 1).rev() {
            ups.push(conv(w[l + 1], w[l], 3, 1, device));
            for k in 0..cfg.blocks.max(1) {
                let cin = if k == 0 { 2 * w[l] } else { w[l] };
                up_blocks.push(ResBlock::new(cin, w[l], g, e, device));
            }
        }
        Tedi {
            embed1: LinearConfig::new(cfg.level_features, e).init(device),
            embed2: LinearConfig::new(e, e).init(device),
            input: conv(channels, w[0], cfg.in_kernel, 1, device),
            down_blocks,
            downs,
            mid,
            ups,
            up_blocks,
            out_norm: GroupNormConfig::new(g, w[0]).init(device),
            output: conv(w[0], channels, cfg.out_kernel, 1, device),
            // Zero rows: every style starts as the unconditioned network and learns its offset.
            style: (cfg.styles > 0).then(|| Param::from_tensor(Tensor::zeros([cfg.styles, e], device))),
            levels: n,
            blocks: cfg.blocks,
        }
    }

    /// Level embedding sequence [B, K, E] from sinusoidal features [B, K, F].
    pub fn embed(&self, features: Tensor<3>) -> Tensor<3> {
        self.embed2.forward(silu(self.embed1.forward(features)))
    }

    /// `x`: noisy normalised frames [B, C, K]; `level_features`: [B, K, F]. Returns x0 [B, C, K].
    /// A network with a style input samples unconditioned ("any").
    pub fn forward(&self, x: Tensor<3>, level_features: Tensor<3>) -> Tensor<3> {
        self.forward_with_dropout(x, level_features, None, 0.0)
    }

    /// [`Tedi::forward`] for a style mix: `style` [B, styles] weighs the style table's rows
    /// per sample (one-hot for one style; rows summing to 1 blend them linearly).
    pub fn forward_styled(&self, x: Tensor<3>, level_features: Tensor<3>, style: Tensor<2>) -> Tensor<3> {
        self.forward_with_dropout(x, level_features, Some(style), 0.0)
    }

    /// Level embedding [B, K, E] plus the style mix's offset (the "any" row without a mix).
    fn embed_styled(&self, level_features: Tensor<3>, style: Option<Tensor<2>>) -> Tensor<3> {
        let emb = self.embed(level_features);
        let Some(table) = &self.style else {
            return emb;
        };
        let table = table.val();
        let [b, k, e] = emb.dims();
        let offset = match style {
            Some(mix) => mix.matmul(table),
            None => table.narrow(0, 0, 1).repeat_dim(0, b),
        };
        emb + offset.reshape([b, 1, e]).repeat_dim(1, k)
    }

    /// [`Tedi::forward_styled`] with dropout `p` in every residual block (training only);
    /// `style` `None` is the "any" row (or no style input).
    pub fn forward_with_dropout(
        &self,
        x: Tensor<3>,
        level_features: Tensor<3>,
        style: Option<Tensor<2>>,
        p: f64,
    ) -> Tensor<3> {
        let mut emb = vec![self.embed_styled(level_features, style)];
        for l in 1..self.levels {
            let coarser = pair_average(emb[l - 1].clone());
            emb.push(coarser);
        }
        let mut h = self.input.forward(x);
        let mut skips = Vec::new();
        let mut blocks = self.down_blocks.iter();
        for l in 0..self.levels {
            for _ in 0..self.blocks {
                if let Some(b) = blocks.next() {
                    h = b.forward(h, emb[l].clone(), p);
                }
            }
            if l + 1 < self.levels {
                skips.push(h.clone());
                h = self.downs[l].forward(h);
            }
        }
        for b in &self.mid {
            h = b.forward(h, emb[self.levels - 1].clone(), p);
        }
        let mut blocks = self.up_blocks.iter();
        for (i, up) in self.ups.iter().enumerate() {
            let l = self.levels - 2 - i;
            h = up.forward(upsample2(h));
            // One skip was pushed per level on the way down.
            if let Some(skip) = skips.pop() {
                h = Tensor::cat(vec![h, skip], 1);
            }
            for _ in 0..self.blocks.max(1) {
                if let Some(b) = blocks.next() {
                    h = b.forward(h, emb[l].clone(), p);
                }
            }
        }
        self.output.forward(silu(self.out_norm.forward(h)))
    }
}

/// Nearest-neighbour upsampling by 2 along time: [B, C, L] -> [B, C, 2L].
pub fn upsample2(x: Tensor<3>) -> Tensor<3> {
    let [b, c, l] = x.dims();
    x.unsqueeze_dim::<4>(3).repeat_dim(3, 2).reshape([b, c, 2 * l])
}

/// Mean of consecutive pairs along dim 1: [B, L, E] -> [B, L/2, E].
pub fn pair_average(x: Tensor<3>) -> Tensor<3> {
    let [b, l, e] = x.dims();
    x.reshape([b, l / 2, 2, e]).mean_dim(2).reshape([b, l / 2, e])
}
