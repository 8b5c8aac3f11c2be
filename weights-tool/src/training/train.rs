//! TEDi training (paper §3.3): windows of K frames, a per-sample level vector (i.i.d. random
//! with probability p, else an inference ramp), x0 prediction, L_diff + L_pos + L_contact,
//! AdamW with warm-up and cosine decay, gradient-norm clipping, EMA weights, fixed seeds, and
//! checkpoints that resume exactly (the batch of step n depends only on the seed and n).

use crate::config::Config;
use crate::diffusion::{level_features, training_levels, Schedule};
use crate::losses::LossContext;
use crate::model::Tedi;
use anyhow::{bail, Context, Result};
use burn::module::{ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use tedi_motion::dataset::{Dataset, Split};

pub use crate::windows::WindowSampler;

/// A training batch as flat data: x_t and x0 as [B, C, K], level features as [B, K, F].
#[derive(Clone)]
pub struct Batch {
    pub noisy: Vec<f32>,
    pub clean: Vec<f32>,
    pub level_features: Vec<f32>,
    pub levels: Vec<usize>,
    /// Each sample's row of the style table (empty without a style input).
    pub styles: Vec<usize>,
}

impl Batch {
    /// `per_level[level]` of every frame of the batch, as [B, window].
    pub fn per_frame(&self, per_level: &[f64], window: usize, device: &Device) -> Tensor<2> {
        let w: Vec<f32> = self.levels.iter().map(|&l| per_level[l] as f32).collect();
        Tensor::<2>::from_data(TensorData::new(w, [self.levels.len() / window, window]), device)
    }
}

pub fn make_batch(config: &Config, sampler: &WindowSampler, schedule: &Schedule, rng: &mut StdRng) -> Batch {
    let (b, k) = (config.train.batch, config.model.window);
    let c = sampler.dataset.header.channels;
    let f = config.model.level_features;
    let gamma = config.diffusion.input_perturbation as f32;
    let mut noisy = vec![0f32; b * c * k];
    let mut clean = vec![0f32; b * c * k];
    let mut level_feats = Vec::with_capacity(b * k * f);
    let mut levels = Vec::with_capacity(b * k);
    let mut styles = Vec::new();
    for i in 0..b {
        let mirror = config.train.mirror && rng.random::<bool>();
        let (w, style) = sampler.window_styled(rng, mirror);
        // Drawn only with a style input, so networks without one keep the batches of earlier runs.
        if config.model.styles > 0 {
            styles.push(if rng.random::<f64>() < config.train.style_any { 0 } else { style });
        }
        let lv = training_levels(config, rng);
        for (t, &l) in lv.iter().enumerate() {
            let ab = schedule.alpha_bar[l];
            let (sa, sn) = (ab.sqrt() as f32, (1.0 - ab).sqrt() as f32);
            for ch in 0..c {
                let x0 = w[t * c + ch];
                let mut e: f32 = rng.sample(StandardNormal);
                // Drawn only when used, so gamma = 0 keeps the batches of earlier runs.
                if gamma > 0.0 {
                    e += gamma * rng.sample::<f32, _>(StandardNormal);
                }
                clean[(i * c + ch) * k + t] = x0;
                noisy[(i * c + ch) * k + t] = sa * x0 + sn * e;
            }
            level_feats.extend(level_features(l, f));
        }
        levels.extend(lv);
    }
    Batch { noisy, clean, level_features: level_feats, levels, styles }
}

/// DREAM's diffusion rectification of `batch` (see `DiffusionConfig::dream_power`): every
/// input value moves by `lambda sqrt(ab) (x0_hat - x0)`, `lambda = (1 - ab)^(power / 2)` at
/// its frame's level, where `x0_hat` ([B, C, K] like the batch) is the network's prediction
/// from the unrectified input. The targets stay the clean frames.
pub fn rectify(
    batch: &mut Batch,
    x0_hat: &[f32],
    schedule: &Schedule,
    power: f64,
    channels: usize,
    window: usize,
) -> Result<()> {
    // With whole windows of levels, every index below stays in bounds.
    if x0_hat.len() != batch.noisy.len()
        || batch.levels.len() * channels != batch.noisy.len()
        || window == 0
        || batch.levels.len() % window != 0
    {
        bail!(
            "rectify: {} predicted values and {} levels for a batch of {} values at {channels} channels, window {window}",
            x0_hat.len(),
            batch.levels.len(),
            batch.noisy.len()
        );
    }
    let shift: Vec<f32> = batch
        .levels
        .iter()
        .map(|&l| {
            let ab = schedule.alpha_bar[l];
            ((1.0 - ab).powf(power / 2.0) * ab.sqrt()) as f32
        })
        .collect();
    for (at, (x, (&hat, &x0))) in batch.noisy.iter_mut().zip(x0_hat.iter().zip(&batch.clean)).enumerate() {
        let (i, t) = (at / (channels * window), at % window);
        *x += shift[i * window + t] * (hat - x0);
    }
    Ok(())
}

pub fn tensors(config: &Config, channels: usize, batch: &Batch, device: &Device) -> (Tensor<3>, Tensor<3>, Tensor<3>) {
    let (b, k, f) =
        (batch.noisy.len() / (channels * config.model.window), config.model.window, config.model.level_features);
    let x = Tensor::<3>::from_data(TensorData::new(batch.noisy.clone(), [b, channels, k]), device);
    let y = Tensor::<3>::from_data(TensorData::new(batch.clean.clone(), [b, channels, k]), device);
    let l = Tensor::<3>::from_data(TensorData::new(batch.level_features.clone(), [b, k, f]), device);
    (x, y, l)
}

/// The batch's style rows as one-hot mixes [B, styles], or `None` without a style input.
pub fn style_mix(config: &Config, batch: &Batch, device: &Device) -> Option<Tensor<2>> {
    let s = config.model.styles;
    if s == 0 || batch.styles.is_empty() {
        return None;
    }
    let mut mix = vec![0f32; batch.styles.len() * s];
    for (i, &row) in batch.styles.iter().enumerate() {
        mix[i * s + row.min(s - 1)] = 1.0;
    }
    Some(Tensor::<2>::from_data(TensorData::new(mix, [batch.styles.len(), s]), device))
}

/// A config's style input must have a row for "any" and each of the dataset's styles.
pub fn check_styles(config: &Config, dataset: &Dataset) -> Result<()> {
    let (want, styles) = (config.model.styles, &dataset.header.styles);
    if want > 0 && want != styles.len() + 1 {
        bail!(
            "model.styles is {want} but the dataset has {} style(s) ({}): set model.styles to {} (\"any\" and each style)",
            styles.len(),
            if styles.is_empty() { "none: build it with tedi-data dataset --styles".to_string() } else { styles.join(", ") },
            styles.len() + 1
        );
    }
    Ok(())
}

/// The network's x0 prediction for the batch's noisy inputs, [B, C, K] flat, without
/// gradients (`model` is the inner, non-autodiff module).
pub fn predict_x0(config: &Config, channels: usize, batch: &Batch, model: &Tedi) -> Result<Vec<f32>> {
    let device = model.input.weight.val().device();
    let (x, _, lf) = tensors(config, channels, batch, &device);
    let style = style_mix(config, batch, &device);
    let out = model
        .forward_with_dropout(x, lf, style, 0.0)
        .into_data()
        .try_to_vec::<f32>()
        .map_err(|e| anyhow::anyhow!("x0 prediction: {e:?}"))?;
    if out.len() != batch.clean.len() {
        bail!("x0 prediction has {} values for a batch of {}", out.len(), batch.clean.len());
    }
    Ok(out)
}

/// Learning rate at `step`: linear warm-up, then cosine decay to 5% of the peak.
pub fn learning_rate(config: &Config, step: usize) -> f64 {
    let t = &config.train;
    if step < t.warmup {
        return t.lr * (step + 1) as f64 / t.warmup as f64;
    }
    let p = (step - t.warmup) as f64 / (t.steps - t.warmup).max(1) as f64;
    t.lr * (0.05 + 0.95 * 0.5 * (1.0 + (std::f64::consts::PI * p.min(1.0)).cos()))
}

/// Sum of squares of every parameter's gradient: NaN or infinite when any entry is (or when
/// the sum overflows f32, which gradient clipping could not have handled either).
struct GradSquares<'a> {
    grads: &'a GradientsParams,
    sum: Option<Tensor<1>>,
}
impl ModuleVisitor for GradSquares<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            let s = g.clone().mul(g).sum();
            self.sum = Some(match self.sum.take() {
                Some(acc) => acc + s,
                None => s,
            });
        }
    }
}

/// Whether every gradient entry of `model`'s parameters in `grads` is finite.
pub fn gradients_are_finite<M: Module>(model: &M, grads: &GradientsParams) -> bool {
    let mut v = GradSquares { grads, sum: None };
    model.visit(&mut v);
    v.sum.is_none_or(|t| t.into_data().try_to_vec::<f32>().is_ok_and(|x| x.iter().all(|e| e.is_finite())))
}

/// Parameters by id, flattened (used for the EMA update).
struct Collect(HashMap<ParamId, Tensor<1>>);
impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        let n = t.shape().num_elements();
        self.0.insert(param.id, t.reshape([n]));
    }
}

struct EmaUpdate<'a> {
    current: &'a HashMap<ParamId, Tensor<1>>,
    decay: f64,
}
impl ModuleMapper for EmaUpdate<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let id = param.id;
        match self.current.get(&id) {
            Some(cur) => {
                let cur = cur.clone();
                param.map(|e| {
                    let shape = e.shape();
                    e.mul_scalar(self.decay) + cur.reshape(shape).mul_scalar(1.0 - self.decay)
                })
            }
            None => param,
        }
    }
}

/// EMA of `model` into `ema` (both without autodiff).
pub fn ema_update(ema: Tedi, model: &Tedi, decay: f64) -> Tedi {
    let mut c = Collect(HashMap::new());
    model.visit(&mut c);
    ema.map(&mut EmaUpdate { current: &c.0, decay })
}

pub fn save_safetensors(model: &Tedi, path: &Path, metadata: &[(&str, String)]) -> Result<()> {
    let mut store = SafetensorsStore::from_file(path).overwrite(true);
    for (k, v) in metadata {
        store = store.metadata(*k, v.clone());
    }
    model.save_into(&mut store).map_err(|e| anyhow::anyhow!("saving {}: {e:?}", path.display()))
}

pub fn load_safetensors(model: &mut Tedi, path: &Path) -> Result<()> {
    let mut store = SafetensorsStore::from_file(path);
    let r = model.load_from(&mut store).map_err(|e| anyhow::anyhow!("loading {}: {e:?}", path.display()))?;
    if !r.errors.is_empty() || !r.missing.is_empty() {
        bail!("loading {}: {} errors, missing {:?}", path.display(), r.errors.len(), r.missing);
    }
    Ok(())
}

/// The element-wise mean of several weight files of one network (a "model soup": fine-tunes
/// of one starting point tend to stay in one basin, where their mean can beat each of them).
/// Every file must load into `config`'s network with `channels` feature channels; the mean is
/// written to `out` with the inputs' paths in its metadata.
pub fn average_weights(
    config: &crate::config::ModelConfig,
    channels: usize,
    inputs: &[PathBuf],
    out: &Path,
) -> Result<()> {
    if inputs.len() < 2 {
        bail!("averaging needs at least two weight files, got {}", inputs.len());
    }
    if inputs.iter().any(|p| p.canonicalize().ok().is_some_and(|c| out.canonicalize().ok() == Some(c))) {
        bail!("{} is also an input; give a new output file", out.display());
    }
    let device = Device::flex();
    let mut mean = Tedi::new(config, channels, &device);
    load_safetensors(&mut mean, &inputs[0])?;
    for (k, path) in inputs.iter().enumerate().skip(1) {
        // A clone shares the parameter ids the EMA mapper matches on; loading replaces values only.
        let mut next = mean.clone();
        load_safetensors(&mut next, path)?;
        // Running mean: after k+1 files, mean = mean * k/(k+1) + next / (k+1).
        mean = ema_update(mean, &next, k as f64 / (k + 1) as f64);
    }
    let names: Vec<String> = inputs.iter().map(|p| p.display().to_string()).collect();
    save_safetensors(&mean, out, &[("averaged_from", names.join(","))])
}

#[derive(serde::Serialize, serde::Deserialize)]
struct TrainState {
    step: usize,
}

#[derive(Clone, Debug, Default)]
pub struct TrainOptions {
    pub out: PathBuf,
    /// Where the network trains.
    pub device: TrainDevice,
    pub resume: bool,
    /// Stop after this many steps in this run (the schedule still follows `train.steps`).
    pub max_steps_this_run: Option<usize>,
    /// Start from these weights instead of a random init (a fine-tune): model and EMA both
    /// begin as them, the optimizer and the learning-rate schedule start fresh. Ignored when a
    /// checkpoint is resumed (the checkpoint already holds the fine-tuned state).
    pub init: Option<PathBuf>,
    /// The frozen teacher's weights for `diffusion.distill` (required with it, refused without).
    pub teacher: Option<PathBuf>,
    /// Fault injection for tests: at these steps the loss is scaled by NaN before the backward
    /// pass, so its gradients are non-finite while the logged loss stays finite.
    pub nan_gradients_at: Vec<usize>,
}

/// Where `train` runs: burn's CPU backend (flex: the default and the reference), or a GPU
/// backend where the binary was built with its feature (`--features cuda`, `--features wgpu`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TrainDevice {
    #[default]
    Cpu,
    /// A CUDA device by index.
    Cuda(usize),
    /// wgpu's default adapter (Vulkan, Metal or DX12, whichever the machine has).
    Wgpu,
}

impl std::str::FromStr for TrainDevice {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "cpu" => Ok(TrainDevice::Cpu),
            "cuda" => Ok(TrainDevice::Cuda(0)),
            "wgpu" => Ok(TrainDevice::Wgpu),
            _ => match s.strip_prefix("cuda:").map(str::parse::<usize>) {
                Some(Ok(i)) => Ok(TrainDevice::Cuda(i)),
                _ => Err(format!("device '{s}': expected cpu, cuda, cuda:N or wgpu")),
            },
        }
    }
}

impl TrainDevice {
    /// The burn device, or why this build cannot give it.
    pub fn device(self) -> Result<Device> {
        match self {
            TrainDevice::Cpu => Ok(Device::flex()),
            #[cfg(feature = "cuda")]
            TrainDevice::Cuda(i) => Ok(Device::cuda(i)),
            #[cfg(feature = "wgpu")]
            TrainDevice::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
            #[allow(unreachable_patterns)]
            other => bail!(
                "--device {}: this tedi-weights was built without its backend (cargo build --release -p tedi-weights --features {})",
                match other {
                    TrainDevice::Cuda(i) => format!("cuda:{i}"),
                    _ => "wgpu".into(),
                },
                if matches!(other, TrainDevice::Cuda(_)) { "cuda" } else { "wgpu" }
            ),
        }
    }
}

/// The backend a device runs on, as `train` and `bench-train` print it.
pub fn backend_name(device: TrainDevice) -> String {
    match device {
        TrainDevice::Cpu => "cpu (burn flex)".to_string(),
        TrainDevice::Cuda(i) => format!("cuda:{i}"),
        TrainDevice::Wgpu => "wgpu".to_string(),
    }
}

/// A step whose loss or gradients are not finite is skipped (no optimizer or EMA update), so
/// one bad batch cannot turn every weight into NaN; this many skipped in a row stop the run.
pub const MAX_CONSECUTIVE_SKIPS: usize = 10;

const LOG_HEADER: &str = "step,lr,loss,diff,pos,contact,vel,slide,seconds";

/// Before a resume at `start`: drops the rows logged after that checkpoint (the resumed run
/// logs them again), keeps the later of rows an earlier resume logged twice, and brings rows
/// of logs written before the `vel` or `slide` columns existed to the current columns (the
/// missing ones left empty).
fn tidy_log(path: &Path, start: usize) -> Result<()> {
    let text = std::fs::read_to_string(path)?;
    let mut rows: Vec<(usize, String)> = Vec::new();
    for line in text.lines().skip(1) {
        let fields: Vec<&str> = line.split(',').collect();
        let step: usize = match fields.first().and_then(|f| f.parse().ok()) {
            Some(s) => s,
            None => bail!("{}: unreadable log row '{line}'", path.display()),
        };
        let row = match fields.len() {
            9 => line.to_string(),
            8 => format!("{},,{}", fields[..7].join(","), fields[7]),
            7 => format!("{},,,{}", fields[..6].join(","), fields[6]),
            n => bail!("{}: log row with {n} fields: '{line}'", path.display()),
        };
        // A step at or before an earlier row's starts a resumed stretch: it replaces those rows.
        while rows.last().is_some_and(|(s, _)| *s >= step) {
            rows.pop();
        }
        if step <= start {
            rows.push((step, row));
        }
    }
    let mut out = format!("{LOG_HEADER}\n");
    for (_, row) in rows {
        out.push_str(&row);
        out.push('\n');
    }
    std::fs::write(path, out)?;
    Ok(())
}

/// Runs (or resumes) training; writes `checkpoint/`, `log.csv`, `ema.safetensors` under `out`.
/// Returns the trained model (without autodiff) and its EMA.
/// Refuses a distillation config without its teacher's weights, and a teacher without one.
pub fn check_teacher(config: &Config, teacher: Option<&Path>) -> Result<()> {
    match (&config.diffusion.distill, teacher) {
        (Some(_), None) => bail!("diffusion.distill needs the teacher's weights (--teacher FILE)"),
        (None, Some(_)) => bail!("--teacher given but the config has no diffusion.distill"),
        _ => Ok(()),
    }
}

pub fn train(config: &Config, dataset: &Dataset, opts: &TrainOptions) -> Result<(Tedi, Tedi)> {
    check_teacher(config, opts.teacher.as_deref())?;
    check_styles(config, dataset)?;
    std::fs::create_dir_all(opts.out.join("checkpoint")).context("creating the output folder")?;
    let device = opts.device.device()?.autodiff();
    device.seed(config.train.seed);
    let channels = dataset.header.channels;
    let sampler =
        WindowSampler::new(dataset, Split::Train, config.model.window)?.weighted_by_motion(config.train.motion_power);
    let schedule = Schedule::cosine(config.diffusion.levels, config.diffusion.cosine_s);
    let snr_weights = (config.loss.min_snr > 0.0).then(|| schedule.min_snr_weights(config.loss.min_snr));
    let ctx = LossContext::new(
        &dataset.header.skeleton,
        &dataset.header.normalization.mean,
        &dataset.header.normalization.std,
        dataset.header.fps,
    );
    let mut model = Tedi::new(&config.model, channels, &device);
    let teacher = match &opts.teacher {
        Some(path) => {
            let mut t = Tedi::new(&config.model, channels, &opts.device.device()?);
            load_safetensors(&mut t, path).with_context(|| format!("loading the teacher {}", path.display()))?;
            Some(t)
        }
        None => None,
    };
    let mut optim = crate::step::optimizer(config);
    let parts = crate::step::parts_for(config);
    let step_ctx = crate::step::StepContext {
        config,
        ctx: &ctx,
        schedule: &schedule,
        snr_weights: snr_weights.as_deref(),
        channels,
    };
    println!("training on {} ({parts} thread(s); TEDI_TRAIN_THREADS sets it)", backend_name(opts.device));
    let ck = opts.out.join("checkpoint");
    let mut start = 0;
    let mut ema;
    if opts.resume && ck.join("state.json").exists() {
        let state: TrainState = serde_json::from_str(&std::fs::read_to_string(ck.join("state.json"))?)?;
        let record = burn::store::ModuleRecord::load(ck.join("model.bpk")).map_err(|e| anyhow::anyhow!("{e}"))?;
        model = model.load_record(record);
        optim = optim.load(ck.join("optim.bpk")).map_err(|e| anyhow::anyhow!("{e}"))?;
        ema = model.valid();
        load_safetensors(&mut ema, &ck.join("ema.safetensors"))?;
        start = state.step;
        println!("resumed at step {start}");
    } else {
        if let Some(init) = &opts.init {
            load_safetensors(&mut model, init)?;
            println!("initialised from {}", init.display());
        }
        ema = model.valid();
    }
    let log_path = opts.out.join("log.csv");
    if start > 0 && log_path.exists() {
        tidy_log(&log_path, start)?;
    }
    let mut log = std::fs::OpenOptions::new().create(true).append(true).open(&log_path)?;
    if start == 0 {
        writeln!(log, "{LOG_HEADER}")?;
    }
    let end = opts.max_steps_this_run.map_or(config.train.steps, |m| (start + m).min(config.train.steps));
    let t0 = std::time::Instant::now();
    let mut acc = [0f64; 6];
    let mut acc_n = 0usize;
    let (mut skipped, mut skipped_in_a_row) = (0usize, 0usize);
    for step in start..end {
        let mut rng = StdRng::seed_from_u64(config.train.seed.wrapping_mul(0x9E3779B97F4A7C15) ^ step as u64);
        let mut batch = make_batch(config, &sampler, &schedule, &mut rng);
        if let (Some(d), Some(t)) = (&config.diffusion.distill, &teacher) {
            crate::distill::distill_batch(config, d, &mut batch, t, &schedule, channels, &mut rng)?;
        }
        if let Some(power) = config.diffusion.dream_power {
            let x0_hat = predict_x0(config, channels, &batch, &model.valid())?;
            rectify(&mut batch, &x0_hat, &schedule, power, channels, config.model.window)?;
        }
        // Reseeded per step so dropout masks, like batches, depend only on the seed and step.
        if config.model.dropout > 0.0 {
            device.seed(config.train.seed.wrapping_mul(0xD1B54A32D192ED03) ^ step as u64);
        }
        let sg = crate::step::gradients(&model, &batch, &step_ctx, parts, opts.nan_gradients_at.contains(&step))?;
        let vals = sg.values;
        let loss_is_finite = vals.iter().all(|v| v.is_finite());
        let lr = learning_rate(config, step);
        let grads = sg.grads;
        match grads {
            Some(grads) => {
                skipped_in_a_row = 0;
                for (a, v) in acc.iter_mut().zip(&vals) {
                    *a += *v as f64;
                }
                acc_n += 1;
                model = optim.step(lr, model, grads);
                ema = ema_update(ema, &model.valid(), config.train.ema);
            }
            None => {
                skipped += 1;
                skipped_in_a_row += 1;
                let what = if loss_is_finite {
                    "non-finite gradients".to_string()
                } else {
                    format!("non-finite loss (total, diff, pos, contact, vel, slide: {vals:?})")
                };
                println!("step {step}: {what}; step skipped (weights, optimizer state and EMA unchanged)");
                if skipped_in_a_row >= MAX_CONSECUTIVE_SKIPS {
                    // Checkpoints are written every `checkpoint_every` steps and at the step resumed from.
                    let last = (step - step % config.train.checkpoint_every).max(start);
                    let resume = if last > 0 {
                        format!(
                            "the last checkpoint (step {last}) is in {}; `train --resume` continues from it",
                            ck.display()
                        )
                    } else {
                        "no checkpoint was written yet".to_string()
                    };
                    bail!("{what} at step {step}, the {skipped_in_a_row}th step in a row skipped for it; {resume}");
                }
            }
        }
        let done = step + 1;
        if (done % config.train.log_every == 0 || done == end) && acc_n > 0 {
            let n = acc_n as f64;
            let secs = t0.elapsed().as_secs_f64();
            writeln!(
                log,
                "{done},{lr:.3e},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{secs:.1}",
                acc[0] / n,
                acc[1] / n,
                acc[2] / n,
                acc[3] / n,
                acc[4] / n,
                acc[5] / n
            )?;
            log.flush()?;
            println!(
                "step {done:6} lr {lr:.2e} loss {:.4} (diff {:.4} pos {:.4} contact {:.4} vel {:.4} slide {:.4}) {:.2} s/step",
                acc[0] / n,
                acc[1] / n,
                acc[2] / n,
                acc[3] / n,
                acc[4] / n,
                acc[5] / n,
                secs / (done - start) as f64
            );
            acc = [0.0; 6];
            acc_n = 0;
        }
        if done % config.train.checkpoint_every == 0 || done == end {
            model.clone().into_record().save(ck.join("model.bpk")).map_err(|e| anyhow::anyhow!("{e}"))?;
            optim.save(ck.join("optim.bpk")).map_err(|e| anyhow::anyhow!("{e}"))?;
            save_safetensors(&ema, &ck.join("ema.safetensors"), &[])?;
            std::fs::write(ck.join("state.json"), serde_json::to_string(&TrainState { step: done })?)?;
        }
    }
    if skipped > 0 {
        println!("{skipped} of {} steps skipped for non-finite losses or gradients", end - start);
    }
    save_safetensors(&ema, &opts.out.join("ema.safetensors"), &[("steps", end.to_string())])?;
    Ok((model.valid(), ema))
}

/// Mean x0 loss of `model` on a fixed batch (for the tiny-training test and validation).
pub fn fixed_batch_loss(config: &Config, dataset: &Dataset, model: &Tedi, seed: u64) -> Result<f64> {
    let device = model.input.weight.val().device();
    let sampler = WindowSampler::new(dataset, Split::Train, config.model.window)?;
    let schedule = Schedule::cosine(config.diffusion.levels, config.diffusion.cosine_s);
    let mut rng = StdRng::seed_from_u64(seed);
    let batch = make_batch(config, &sampler, &schedule, &mut rng);
    let (x, y, lf) = tensors(config, dataset.header.channels, &batch, &device);
    let pred = model.forward(x, lf);
    let v: Vec<f32> = (pred - y).powi_scalar(2).mean().into_data().try_to_vec::<f32>().unwrap_or_default();
    Ok(v.first().copied().unwrap_or(f32::NAN) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn averaging_gives_the_element_wise_mean_and_refuses_bad_input() {
        let dir = std::env::temp_dir().join(format!("tedi-avg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let model = crate::config::ModelConfig::tiny();
        let device = Device::flex();
        let channels = 12;
        let (a, b) = (Tedi::new(&model, channels, &device), Tedi::new(&model, channels, &device));
        let (pa, pb, pc, pm) = (dir.join("a.st"), dir.join("b.st"), dir.join("c.st"), dir.join("m.st"));
        save_safetensors(&a, &pa, &[]).unwrap();
        save_safetensors(&b, &pb, &[]).unwrap();
        let flat = |m: &Tedi| {
            let mut c = Collect(HashMap::new());
            m.visit(&mut c);
            let mut v: Vec<(String, Vec<f32>)> =
                c.0.into_iter().map(|(id, t)| (format!("{id}"), t.into_data().try_to_vec::<f32>().unwrap())).collect();
            v.sort_by(|x, y| x.0.cmp(&y.0));
            v.into_iter().flat_map(|(_, x)| x).collect::<Vec<f32>>()
        };
        // Flattened in one model's parameter order: load every file into clones of one model.
        let base = Tedi::new(&model, channels, &device);
        let in_base = |p: &Path| {
            let mut m = base.clone();
            load_safetensors(&mut m, p).unwrap();
            flat(&m)
        };
        let (va, vb) = (in_base(&pa), in_base(&pb));
        assert!(va.iter().zip(&vb).any(|(x, y)| x != y), "two random inits should differ");
        average_weights(&model, channels, &[pa.clone(), pb.clone()], &pm).unwrap();
        let vm = in_base(&pm);
        for ((x, y), m) in va.iter().zip(&vb).zip(&vm) {
            assert!(
                (m - (x + y) / 2.0).abs() <= 1e-6 * (1.0 + x.abs() + y.abs()),
                "{m} is not the mean of {x} and {y}"
            );
        }
        // Three files: a, a, b gives (2a + b) / 3, so the running mean weights every file equally.
        average_weights(&model, channels, &[pa.clone(), pa.clone(), pb.clone()], &pc).unwrap();
        for ((x, y), m) in va.iter().zip(&vb).zip(&in_base(&pc)) {
            assert!((m - (2.0 * x + y) / 3.0).abs() <= 1e-6 * (1.0 + x.abs() + y.abs()));
        }
        // One file, the output among the inputs, a missing file, another network: errors, and the
        // existing files are left as they were.
        let (before, mean_before) = (std::fs::read(&pa).unwrap(), std::fs::read(&pm).unwrap());
        assert!(average_weights(&model, channels, std::slice::from_ref(&pa), &pm).is_err());
        let e = average_weights(&model, channels, &[pa.clone(), pb.clone()], &pa).unwrap_err();
        assert!(format!("{e:#}").contains("also an input"), "{e:#}");
        assert!(average_weights(&model, channels, &[pa.clone(), dir.join("missing.st")], &pm).is_err());
        assert!(average_weights(&model, channels + 1, &[pa.clone(), pb.clone()], &pm).is_err());
        assert_eq!(std::fs::read(&pa).unwrap(), before);
        assert_eq!(std::fs::read(&pm).unwrap(), mean_before, "a refused average must not touch its output");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn resuming_tidies_the_log() {
        let path = std::env::temp_dir().join(format!("tedi-log-{}.csv", std::process::id()));
        // A log from before the vel column, stopped after step 50 with its last checkpoint at
        // 25, resumed there with the vel column, stopped after step 75 with its checkpoint at
        // 50, resumed there with the slide column, then stopped after step 100 although the
        // last checkpoint is step 75.
        let old = "step,lr,loss,diff,pos,contact,seconds\n\
                   25,1e-4,0.5,0.3,0.1,0.1,7.0\n\
                   50,1e-4,0.4,0.2,0.1,0.1,14.0\n\
                   50,1e-4,0.4,0.2,0.1,0.1,0.09,6.5\n\
                   75,1e-4,0.3,0.2,0.05,0.05,0.02,13.0\n\
                   75,1e-4,0.3,0.2,0.05,0.05,0.02,0.01,6.4\n\
                   100,1e-4,0.2,0.1,0.05,0.05,0.02,0.01,12.9\n";
        std::fs::write(&path, old).unwrap();
        tidy_log(&path, 75).unwrap();
        let got = std::fs::read_to_string(&path).unwrap();
        assert_eq!(
            got,
            format!(
                "{LOG_HEADER}\n25,1e-4,0.5,0.3,0.1,0.1,,,7.0\n50,1e-4,0.4,0.2,0.1,0.1,0.09,,6.5\n\
                 75,1e-4,0.3,0.2,0.05,0.05,0.02,0.01,6.4\n"
            )
        );
        std::fs::write(&path, "step,lr\nnot-a-step,1\n").unwrap();
        assert!(tidy_log(&path, 50).is_err());
        let _ = std::fs::remove_file(&path);
    }
}
