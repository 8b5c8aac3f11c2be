//! One training step's loss and gradients. The batch can be split into equal parts whose
//! forward and backward passes run on threads of their own (each on its own copy of the
//! network, so each has its own autodiff graph); every loss term is a mean over samples, so
//! the mean of the parts' losses and gradients is the whole batch's, up to float rounding.

use crate::config::{Config, ContactLevels};
use crate::diffusion::Schedule;
use crate::losses::{losses_with, LossContext, LossOptions, Losses};
use crate::model::Tedi;
use crate::train::{style_mix, tensors, Batch};
use anyhow::{anyhow, bail, Result};
use burn::module::{ModuleVisitor, Param};
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::prelude::*;

/// One step's weighted total loss and its terms, for the prediction `pred` of `batch`
/// (`y` its clean frames); `snr_weights` per level when `loss.min_snr` is on.
pub fn step_loss(
    config: &Config,
    ctx: &LossContext,
    schedule: &Schedule,
    snr_weights: Option<&[f64]>,
    batch: &Batch,
    pred: &Tensor<3>,
    y: &Tensor<3>,
) -> (Tensor<1>, Losses) {
    let device = pred.device();
    let frame_weights = match config.loss.contact_levels {
        ContactLevels::Uniform => None,
        ContactLevels::AlphaBar => Some(batch.per_frame(&schedule.alpha_bar, config.model.window, &device)),
    };
    let level_weights = snr_weights.map(|w| batch.per_frame(w, config.model.window, &device));
    let w = &config.loss;
    let options = LossOptions {
        labels: w.contact_labels,
        frame_weights: frame_weights.as_ref(),
        slide_frames: w.slide_frames,
        norm: w.norm,
        vel_norm: w.vel_norm,
        root_weight: w.root_weight,
        label_weight: w.label_weight,
        level_weights: level_weights.as_ref(),
    };
    if fused_enabled() && crate::fused_loss::supports(ctx) {
        return fused_step_loss(config, ctx, schedule, snr_weights, batch, pred);
    }
    let l = losses_with(ctx, pred, y, &options);
    let total = l.diff.clone().mul_scalar(w.diff)
        + l.pos.clone().mul_scalar(w.pos)
        + l.contact.clone().mul_scalar(w.contact)
        + l.vel.clone().mul_scalar(w.vel)
        + l.slide.clone().mul_scalar(w.slide);
    (total, l)
}

/// Whether [`step_loss`] computes the loss in [`crate::fused_loss`]'s loops (the default)
/// or as burn tensors (`TEDI_REFERENCE_LOSS=1`: the reference, slower on the CPU).
pub fn fused_enabled() -> bool {
    std::env::var("TEDI_REFERENCE_LOSS").map_or(true, |v| v != "1")
}

/// [`step_loss`] through [`crate::fused_loss`]: the terms as constants, and a total whose value
/// is the loss and whose gradient is the loops' (`sum(pred * g) - detached + loss`).
fn fused_step_loss(
    config: &Config,
    ctx: &LossContext,
    schedule: &Schedule,
    snr_weights: Option<&[f64]>,
    batch: &Batch,
    pred: &Tensor<3>,
) -> (Tensor<1>, Losses) {
    use crate::fused_loss::{fused_losses, FusedInput, FusedOptions, TermWeights};
    let device = pred.device();
    let [b, c, k] = pred.dims();
    let values: Vec<f32> = pred.clone().into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default();
    let w = &config.loss;
    let level: Option<Vec<f64>> = snr_weights.map(|sw| batch.levels.iter().map(|&l| sw[l]).collect());
    let frame: Option<Vec<f64>> = match w.contact_levels {
        ContactLevels::Uniform => None,
        ContactLevels::AlphaBar => Some(batch.levels.iter().map(|&l| schedule.alpha_bar[l]).collect()),
    };
    let opts = FusedOptions {
        labels: w.contact_labels,
        slide_frames: w.slide_frames,
        norm: w.norm,
        vel_norm: w.vel_norm,
        root_weight: w.root_weight,
        label_weight: w.label_weight,
    };
    let weights = TermWeights { diff: w.diff, pos: w.pos, contact: w.contact, vel: w.vel, slide: w.slide };
    let input = FusedInput {
        pred: &values,
        target: &batch.clean,
        batch: b,
        window: k,
        level_weights: level.as_deref(),
        frame_weights: frame.as_deref(),
    };
    let f = fused_losses(ctx, &opts, &weights, &input);
    let scalar = |v: f64| Tensor::<1>::from_data(TensorData::new(vec![v as f32], [1]), &device);
    let g = Tensor::<3>::from_data(TensorData::new(f.grad, [b, c, k]), &device);
    let surrogate = (pred.clone() * g).sum();
    let total = surrogate.clone() - surrogate.detach() + scalar(f.total);
    let [diff, pos, contact, vel, slide] = f.terms.map(scalar);
    (total, Losses { diff, pos, contact, vel, slide })
}

/// The optimizer training uses (AdamW, weight decay and gradient-norm clipping of the config).
pub fn optimizer(config: &Config) -> burn::optim::ModuleOptimizer {
    AdamWConfig::new()
        .with_weight_decay(config.train.weight_decay as f32)
        .with_grad_clipping(Some(GradientClippingConfig::Norm(config.train.grad_clip as f32)))
        .init()
}

/// What every part of a step shares.
pub struct StepContext<'a> {
    pub config: &'a Config,
    pub ctx: &'a LossContext,
    pub schedule: &'a Schedule,
    pub snr_weights: Option<&'a [f64]>,
    pub channels: usize,
}

/// The loss terms of a step (total, diff, pos, contact, vel, slide) and its gradients, `None`
/// when the loss or the gradients are not finite.
pub struct StepGradients {
    pub values: Vec<f32>,
    pub grads: Option<GradientsParams>,
}

/// How many parts a batch is split into: `TEDI_TRAIN_THREADS` if set, else the machine's
/// hardware threads; at most the batch, a divisor of it, and 1 with dropout (its masks come
/// from the device's one generator, which threads would draw from in no fixed order).
pub fn parts_for(config: &Config) -> usize {
    let want = std::env::var("TEDI_TRAIN_THREADS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let b = config.train.batch;
    if config.model.dropout > 0.0 || b == 0 {
        return 1;
    }
    (1..=want.clamp(1, b)).rev().find(|p| b % p == 0).unwrap_or(1)
}

/// Samples `part * n .. (part + 1) * n` of the batch, `n = B / parts`.
pub fn batch_part(batch: &Batch, channels: usize, window: usize, part: usize, parts: usize) -> Batch {
    let b = batch.levels.len() / window.max(1);
    let n = b / parts.max(1);
    let (s, e) = (part * n, (part + 1) * n);
    let per_feat = batch.level_features.len() / b.max(1);
    Batch {
        noisy: batch.noisy[s * channels * window..e * channels * window].to_vec(),
        clean: batch.clean[s * channels * window..e * channels * window].to_vec(),
        level_features: batch.level_features[s * per_feat..e * per_feat].to_vec(),
        levels: batch.levels[s * window..e * window].to_vec(),
        styles: if batch.styles.is_empty() { Vec::new() } else { batch.styles[s..e].to_vec() },
    }
}

/// The loss values of one part and, where they are finite, its gradients.
fn part_gradients(
    model: &Tedi,
    part: &Batch,
    step: &StepContext,
    device: &Device,
    nan_gradients: bool,
) -> Result<(Vec<f32>, Option<GradientsParams>)> {
    let config = step.config;
    let (x, y, lf) = tensors(config, step.channels, part, device);
    let style = style_mix(config, part, device);
    let pred = model.forward_with_dropout(x, lf, style, config.model.dropout);
    let (total, l) = step_loss(config, step.ctx, step.schedule, step.snr_weights, part, &pred, &y);
    let values: Vec<f32> = Tensor::cat(vec![total.clone(), l.diff, l.pos, l.contact, l.vel, l.slide], 0)
        .into_data()
        .try_to_vec::<f32>()
        .map_err(|e| anyhow!("reading the loss: {e:?}"))?;
    if values.len() != 6 || !values.iter().all(|v| v.is_finite()) {
        return Ok((values, None));
    }
    let total = if nan_gradients { total.mul_scalar(f32::NAN) } else { total };
    Ok((values, Some(GradientsParams::from_grads(total.backward(), model))))
}

/// The mean of the parts' gradients, parameter by parameter.
struct MeanOf {
    parts: Vec<GradientsParams>,
    out: GradientsParams,
}

impl ModuleVisitor for MeanOf {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let n = self.parts.len() as f64;
        let mut sum: Option<Tensor<D>> = None;
        for g in &mut self.parts {
            if let Some(t) = g.remove::<D>(param.id) {
                sum = Some(match sum {
                    None => t,
                    Some(s) => s + t,
                });
            }
        }
        if let Some(s) = sum {
            self.out.register(param.id, if n > 1.0 { s.div_scalar(n) } else { s });
        }
    }
}

/// The step's loss and gradients on `parts` equal parts of `batch` (1: the whole batch on
/// this thread, as training always did). `nan_gradients` scales the loss by NaN before the
/// backward pass (the trainer's fault injection).
///
/// # Errors
/// A part's thread failing, or a loss that cannot be read.
pub fn gradients(
    model: &Tedi,
    batch: &Batch,
    step: &StepContext,
    parts: usize,
    nan_gradients: bool,
) -> Result<StepGradients> {
    let device = model.input.weight.val().device();
    let window = step.config.model.window;
    let results: Vec<Result<(Vec<f32>, Option<GradientsParams>)>> = if parts <= 1 {
        vec![part_gradients(model, batch, step, &device, nan_gradients)]
    } else {
        let pieces: Vec<Batch> = (0..parts).map(|p| batch_part(batch, step.channels, window, p, parts)).collect();
        std::thread::scope(|s| {
            let handles: Vec<_> = pieces
                .iter()
                .map(|piece| {
                    let device = device.clone();
                    s.spawn(move || {
                        // A fork has the same parameter ids and its own autodiff graph.
                        let copy = model.clone().fork(&device);
                        part_gradients(&copy, piece, step, &device, nan_gradients)
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|_| Err(anyhow!("a training thread panicked"))))
                .collect()
        })
    };
    let mut values = vec![0f32; 6];
    let mut all = Vec::with_capacity(parts);
    let mut finite = true;
    for r in results {
        let (v, g) = r?;
        if v.len() != 6 {
            bail!("a part's loss has {} values, expected 6", v.len());
        }
        for (a, x) in values.iter_mut().zip(&v) {
            *a += x / parts.max(1) as f32;
        }
        match g {
            Some(g) => all.push(g),
            None => finite = false,
        }
    }
    if !finite {
        return Ok(StepGradients { values, grads: None });
    }
    let grads = if all.len() == 1 {
        all.pop()
    } else {
        let mut mean = MeanOf { parts: all, out: GradientsParams::new() };
        model.visit(&mut mean);
        Some(mean.out)
    };
    let grads = grads.filter(|g| crate::train::gradients_are_finite(model, g));
    Ok(StepGradients { values, grads })
}
