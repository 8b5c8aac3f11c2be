//! `bench-train`: training steps per second of the trainer as built (its backend and threads)
//! on a config and dataset, and where a step's time goes. The steps are the steps `train`
//! takes (the same batches, loss and optimizer); nothing is written.

use crate::config::Config;
use crate::diffusion::Schedule;
use crate::losses::{contact_velocities, root_space_positions, LossContext};
use crate::model::Tedi;
use crate::step::{optimizer, step_loss};
use crate::train::{make_batch, style_mix, tensors, TrainDevice, WindowSampler};
use anyhow::Result;
use burn::optim::GradientsParams;
use burn::prelude::*;
use rand::rngs::StdRng;
use rand::SeedableRng;
use std::fmt::Write;
use std::time::Instant;
use tedi_motion::dataset::{Dataset, Split};

/// Seconds spent in each phase over the timed steps.
#[derive(Clone, Copy, Debug, Default)]
pub struct TimeSplit {
    pub batch: f64,
    pub forward: f64,
    pub losses: f64,
    pub backward: f64,
    pub optimizer: f64,
    /// Inside the losses, measured again on their own (forward only, both prediction and
    /// target): forward kinematics, and the contact points' velocities.
    pub fk: f64,
    pub contacts: f64,
    pub total: f64,
}

pub struct BenchTrain {
    pub steps: usize,
    pub batch: usize,
    /// One thread, phase by phase.
    pub split: TimeSplit,
    /// The trainer's own step (`step::gradients` on `parts` threads, then the optimizer):
    /// seconds over the timed steps.
    pub trainer: f64,
    pub parts: usize,
    pub threads: usize,
}

impl BenchTrain {
    /// Steps per second of the trainer as `train` runs it.
    pub fn steps_per_second(&self) -> f64 {
        self.steps as f64 / self.trainer
    }
}

/// Reads a scalar so that every queued operation has run before the clock is read (the CPU
/// backend runs eagerly; a GPU backend would otherwise be timed at submission).
fn sync(t: Tensor<1>) {
    let _ = t.into_data();
}

/// Runs `warmup` untimed steps, then `steps` timed ones, from the config's seed.
///
/// # Errors
/// A dataset the config cannot train on (no window long enough, styles that do not match).
pub fn run(config: &Config, dataset: &Dataset, steps: usize, warmup: usize, device: TrainDevice) -> Result<BenchTrain> {
    crate::train::check_styles(config, dataset)?;
    let device = device.device()?.autodiff();
    device.seed(config.train.seed);
    let channels = dataset.header.channels;
    let sampler =
        WindowSampler::new(dataset, Split::Train, config.model.window)?.weighted_by_motion(config.train.motion_power);
    let schedule = Schedule::cosine(config.diffusion.levels, config.diffusion.cosine_s);
    let snr = (config.loss.min_snr > 0.0).then(|| schedule.min_snr_weights(config.loss.min_snr));
    let h = &dataset.header;
    let ctx = LossContext::new(&h.skeleton, &h.normalization.mean, &h.normalization.std, h.fps);
    let mut model = Tedi::new(&config.model, channels, &device);
    let mut optim = optimizer(config);
    let mut split = TimeSplit::default();
    for step in 0..warmup + steps {
        let timed = step >= warmup;
        let add = |slot: &mut f64, since: Instant| {
            if timed {
                *slot += since.elapsed().as_secs_f64();
            }
        };
        let t0 = Instant::now();
        let mut rng = StdRng::seed_from_u64(config.train.seed.wrapping_mul(0x9E3779B97F4A7C15) ^ step as u64);
        let batch = make_batch(config, &sampler, &schedule, &mut rng);
        let (x, y, lf) = tensors(config, channels, &batch, &device);
        let style = style_mix(config, &batch, &device);
        add(&mut split.batch, t0);
        let t = Instant::now();
        let pred = model.forward_with_dropout(x, lf, style, config.model.dropout);
        sync(pred.clone().narrow(1, 0, 1).sum());
        add(&mut split.forward, t);
        let t = Instant::now();
        let (total, _) = step_loss(config, &ctx, &schedule, snr.as_deref(), &batch, &pred, &y);
        sync(total.clone());
        add(&mut split.losses, t);
        let t = Instant::now();
        let grads = GradientsParams::from_grads(total.backward(), &model);
        add(&mut split.backward, t);
        let t = Instant::now();
        model = optim.step(crate::train::learning_rate(config, step), model, grads);
        sync(model.input.weight.val().sum().inner());
        add(&mut split.optimizer, t);
        add(&mut split.total, t0);
        if timed {
            // The losses' two big parts again, alone, on values without gradients.
            let (p, target) = (pred.detach(), y);
            let t = Instant::now();
            let (pp, tp) = (root_space_positions(&ctx, &p), root_space_positions(&ctx, &target));
            sync(pp[pp.len() - 1].clone().sum() + tp[tp.len() - 1].clone().sum());
            split.fk += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let (vp, vt) = (contact_velocities(&ctx, &p, &pp), contact_velocities(&ctx, &target, &tp));
            sync(vp[vp.len() - 1].clone().sum() + vt[vt.len() - 1].clone().sum());
            split.contacts += t.elapsed().as_secs_f64();
        }
    }
    // The trainer's step, as `train` takes it, from a fresh network.
    let parts = crate::step::parts_for(config);
    let step_ctx =
        crate::step::StepContext { config, ctx: &ctx, schedule: &schedule, snr_weights: snr.as_deref(), channels };
    let mut model = Tedi::new(&config.model, channels, &device);
    let mut optim = optimizer(config);
    let mut trainer = 0.0;
    for step in 0..warmup + steps {
        let t0 = Instant::now();
        let mut rng = StdRng::seed_from_u64(config.train.seed.wrapping_mul(0x9E3779B97F4A7C15) ^ step as u64);
        let batch = make_batch(config, &sampler, &schedule, &mut rng);
        let g = crate::step::gradients(&model, &batch, &step_ctx, parts, false)?;
        if let Some(grads) = g.grads {
            model = optim.step(crate::train::learning_rate(config, step), model, grads);
        }
        sync(model.input.weight.val().sum().inner());
        if step >= warmup {
            trainer += t0.elapsed().as_secs_f64();
        }
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    Ok(BenchTrain { steps, batch: config.train.batch, split, trainer, parts, threads })
}

/// The report `bench-train` prints.
pub fn report(b: &BenchTrain, backend: &str) -> String {
    let s = &b.split;
    let per = |v: f64| 1000.0 * v / b.steps.max(1) as f64;
    let share = |v: f64| 100.0 * v / s.total.max(f64::MIN_POSITIVE);
    let mut out = String::new();
    let _ = writeln!(out, "backend {backend}; {} hardware threads", b.threads);
    let _ = writeln!(
        out,
        "trainer, {} thread(s): {} steps of batch {}: {:.3} s/step, {:.2} steps/s, {:.1} samples/s",
        b.parts,
        b.steps,
        b.batch,
        b.trainer / b.steps.max(1) as f64,
        b.steps_per_second(),
        b.steps_per_second() * b.batch as f64
    );
    let _ = writeln!(out, "one thread, phase by phase: {:.3} s/step", s.total / b.steps.max(1) as f64);
    for (name, v) in [
        ("data loading and batching", s.batch),
        ("forward", s.forward),
        ("losses", s.losses),
        ("backward", s.backward),
        ("optimizer", s.optimizer),
    ] {
        let _ = writeln!(out, "  {name:28} {:8.1} ms/step {:5.1}%", per(v), share(v));
    }
    let _ = writeln!(
        out,
        "  inside the losses, alone (prediction and target, no gradients): forward kinematics {:.1} ms/step, contact velocities {:.1} ms/step",
        per(s.fk),
        per(s.contacts)
    );
    out
}
