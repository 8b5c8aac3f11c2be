//! The float streaming sampler (paper §3.4), the reference the fixed-point core is held to.
//!
//! The buffer holds `history` clean frames, then `slots` blocks of `block` frames, block j at
//! level l_j (see `InferenceSchedule::levels`). One step is one network pass:
//! 1. x0_hat = model(buffer);
//! 2. block j moves from l_j to l_{j-1} by the DDPM posterior q(x_{l_{j-1}} | x_{l_j}, x0_hat)
//!    (respaced when levels are skipped); block 1 reaches level 0 and is emitted;
//! 3. the buffer shifts by one block: emitted frames become the newest history frames, a block
//!    of fresh N(0, I) noise enters at the back;
//! 4. guides and trajectory targets are written into the frames they cover, noised to each
//!    frame's level; guides skip the `protect` blocks nearest emission (paper Algorithm 1), so
//!    the network smooths the join; the trajectory (root channels only) is the specification
//!    of the root, so it is written everywhere and emitted frames take it exactly.
//!
//! With [`Sampler::limits`] (rig-aware sampling), step 1's clean frames are projected into the
//! rig's twist ranges first, as the core does ([`tedi_core::limits`]).

use crate::config::{Config, InferenceSchedule};
use crate::diffusion::{level_features, Schedule};
use crate::model::Tedi;
use anyhow::{bail, Result};
use burn::prelude::*;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

/// A clip (normalised frames, frame-major) to appear from output frame `at` on.
#[derive(Clone, Debug)]
pub struct Guide {
    pub at: usize,
    pub frames: Vec<f32>,
}

/// Root-channel targets (normalised channels 0..3: angular velocity, x and z displacement)
/// for output frames `at..`.
#[derive(Clone, Debug)]
pub struct Trajectory {
    pub at: usize,
    /// Three values per frame.
    pub root: Vec<f32>,
}

/// Where the sampler's N(0, 1) draws come from: its own `StdRng`, or the fixed-point core's
/// generator (Q12 values), so a float and an integer stream can share their noise exactly.
#[derive(Clone, Debug)]
pub enum Noise {
    Std(Box<StdRng>),
    Core(tedi_core::noise::Gaussian),
}

impl Noise {
    pub fn sample(&mut self) -> f32 {
        match self {
            Noise::Std(r) => r.sample(StandardNormal),
            Noise::Core(g) => g.next_q12() as f32 / (1 << tedi_core::noise::NOISE_FRAC_BITS) as f32,
        }
    }
}

/// One pass of `model` over a frame-major `[K * C]` buffer with per-frame level features
/// `[1, K, F]`; returns the x0 prediction, frame-major.
pub fn predict_x0(model: &Tedi, device: &Device, buffer: &[f32], channels: usize, level_feats: &Tensor<3>) -> Vec<f32> {
    predict_x0_styled(model, device, buffer, channels, level_feats, None)
}

/// [`predict_x0`] for a style mix (one weight per row of the style table; `None`: "any").
pub fn predict_x0_styled(
    model: &Tedi,
    device: &Device,
    buffer: &[f32],
    channels: usize,
    level_feats: &Tensor<3>,
    style: Option<&[f32]>,
) -> Vec<f32> {
    let c = channels;
    let k = buffer.len() / c;
    let mut cm = vec![0f32; k * c];
    for t in 0..k {
        for ch in 0..c {
            cm[ch * k + t] = buffer[t * c + ch];
        }
    }
    let x = Tensor::<3>::from_data(TensorData::new(cm, [1, c, k]), device);
    let y = match style {
        Some(mix) => {
            let mix = Tensor::<2>::from_data(TensorData::new(mix.to_vec(), [1, mix.len()]), device);
            model.forward_styled(x, level_feats.clone(), mix)
        }
        None => model.forward(x, level_feats.clone()),
    };
    let y: Vec<f32> = y.into_data().try_to_vec::<f32>().unwrap_or_default();
    let mut out = vec![0f32; k * c];
    for t in 0..k {
        for ch in 0..c {
            out[t * c + ch] = y.get(ch * k + t).copied().unwrap_or(0.0);
        }
    }
    out
}

pub struct Sampler<'a> {
    pub model: &'a Tedi,
    pub schedule: Schedule,
    pub layout: InferenceSchedule,
    pub channels: usize,
    level_of: Vec<usize>,
    /// Posterior `(c0, ct, sigma)` per buffer position (`Schedule::buffer_posteriors`).
    posteriors: Vec<(f64, f64, f64)>,
    level_feats: Tensor<3>,
    device: Device,
    /// [K * C], frame-major, normalised.
    pub buffer: Vec<f32>,
    rng: Noise,
    /// Output frame index of buffer position `history` (the first noisy frame).
    pub emitted: usize,
    pub guides: Vec<Guide>,
    pub trajectory: Option<Trajectory>,
    /// Blocks nearest emission that guides and trajectories leave alone.
    pub protect: usize,
    /// Normalisation and layout, for keeping joint velocities consistent with an imposed
    /// root trajectory (see [`Sampler::apply_controls`]); without it only the root channels
    /// are written.
    pub coupling: Option<(tedi_motion::features::Normalization, tedi_core::FeatureLayout)>,
    /// Joint limits every pass projects its clean frames into.
    pub limits: Option<FloatLimits>,
    /// The last x0 prediction, frame-major, in buffer positions of that pass.
    last_x0: Vec<f32>,
    /// The style mix every pass asks for (one weight per row of the model's style table);
    /// `None`: "any" (or a network without a style input).
    pub style: Option<Vec<f32>>,
}

/// The float side of [`tedi_core::limits::JointLimits`]: the same twist ranges, projected in
/// f64 (the reference the integer projection is held to).
#[derive(Clone, Debug)]
pub struct FloatLimits {
    pub norm: tedi_motion::features::Normalization,
    pub layout: tedi_core::FeatureLayout,
    /// (joint, axis, lo, hi), degrees.
    pub list: Vec<(usize, tedi_core::rig::Axis, f64, f64)>,
}

impl FloatLimits {
    pub fn new(
        limits: &tedi_core::limits::JointLimits,
        norm: tedi_motion::features::Normalization,
        layout: tedi_core::FeatureLayout,
    ) -> FloatLimits {
        let deg = |v: i64| v as f64 / tedi_core::rig::DEGREE as f64;
        let list = limits.iter().map(|l| (l.joint, l.axis, deg(l.lo), deg(l.hi))).collect();
        FloatLimits { norm, layout, list }
    }

    /// Moves one frame's limited joints into their ranges (normalised channels).
    pub fn project(&self, row: &mut [f32]) {
        use tedi_core::rig::Axis;
        use tedi_motion::math::Mat3;
        let slack = tedi_core::limits::SLACK as f64 / tedi_core::rig::DEGREE as f64;
        let twist = |m: &Mat3, a: Axis| {
            let m = &m.m;
            let (y, x) = match a {
                Axis::X => (m[2][1] - m[1][2], m[1][1] + m[2][2]),
                Axis::Y => (m[0][2] - m[2][0], m[0][0] + m[2][2]),
                Axis::Z => (m[1][0] - m[0][1], m[0][0] + m[1][1]),
            };
            y.atan2(x).to_degrees()
        };
        let wrap = |a: f64| (a + 180.0).rem_euclid(360.0) - 180.0;
        for (i, &(joint, ..)) in self.list.iter().enumerate() {
            if self.list[..i].iter().any(|l| l.0 == joint) {
                continue;
            }
            let base = self.layout.rotations() + 6 * joint;
            let raw =
                |k: usize| row[base + k] as f64 * self.norm.std[base + k] as f64 + self.norm.mean[base + k] as f64;
            let six: Vec<f64> = (0..6).map(raw).collect();
            let mut r = Mat3::from_6d(&six);
            let mut moved = false;
            for _ in 0..tedi_core::limits::ROUNDS {
                let mut this_round = false;
                for &(_, axis, lo, hi) in self.list[i..].iter().filter(|l| l.0 == joint) {
                    let t = twist(&r, axis);
                    if t >= lo - slack && t <= hi + slack {
                        continue;
                    }
                    let (up, down) = (wrap(t - hi).rem_euclid(360.0), wrap(lo - t).rem_euclid(360.0));
                    let d = if up <= down { -up } else { down }.to_radians();
                    let (sn, cs) = d.sin_cos();
                    let (p, q) = match axis {
                        Axis::X => (1, 2),
                        Axis::Y => (2, 0),
                        Axis::Z => (0, 1),
                    };
                    for row in r.m.iter_mut() {
                        let (vp, vq) = (row[p], row[q]);
                        row[p] = vp * cs + vq * sn;
                        row[q] = vq * cs - vp * sn;
                    }
                    this_round = true;
                }
                moved |= this_round;
                if !this_round {
                    break;
                }
            }
            if moved {
                for (k, v) in r.to_6d().iter().enumerate() {
                    let ch = base + k;
                    row[ch] = ((v - self.norm.mean[ch] as f64) / self.norm.std[ch] as f64) as f32;
                }
            }
        }
    }
}

impl<'a> Sampler<'a> {
    /// Primes the buffer with a real clip of `window` normalised frames noised by the ramp.
    pub fn new(
        model: &'a Tedi,
        config: &Config,
        layout: InferenceSchedule,
        channels: usize,
        primer: &[f32],
        seed: u64,
    ) -> Result<Sampler<'a>> {
        Self::with_noise(model, config, layout, channels, primer, Noise::Std(Box::new(StdRng::seed_from_u64(seed))))
    }

    /// [`Sampler::new`] with a given noise source.
    pub fn with_noise(
        model: &'a Tedi,
        config: &Config,
        layout: InferenceSchedule,
        channels: usize,
        primer: &[f32],
        noise: Noise,
    ) -> Result<Sampler<'a>> {
        let k = layout.frames();
        if k != config.model.window {
            bail!("schedule {layout:?} has {k} frames, the model's window is {}", config.model.window);
        }
        if !config.inference.iter().any(|s| s.same_layout(&layout)) {
            bail!("schedule {layout:?} is not one the model was trained for ({:?})", config.inference);
        }
        layout.check_sampler(config.diffusion.levels)?;
        if primer.len() != k * channels {
            bail!("primer has {} values, expected {k} frames x {channels} channels", primer.len());
        }
        let schedule = Schedule::cosine(config.diffusion.levels, config.diffusion.cosine_s);
        let level_of = layout.levels(config.diffusion.levels);
        let device = model.input.weight.val().device();
        let f = config.model.level_features;
        let feats: Vec<f32> = level_of.iter().flat_map(|&l| level_features(l, f)).collect();
        let level_feats = Tensor::<3>::from_data(TensorData::new(feats, [1, k, f]), &device);
        let mut rng = noise;
        let mut buffer = primer.to_vec();
        for (p, &l) in level_of.iter().enumerate() {
            let ab = schedule.alpha_bar[l];
            for v in &mut buffer[p * channels..(p + 1) * channels] {
                let e: f32 = rng.sample();
                *v = ab.sqrt() as f32 * *v + (1.0 - ab).sqrt() as f32 * e;
            }
        }
        let posteriors = schedule.buffer_posteriors(&layout);
        Ok(Sampler {
            model,
            schedule,
            layout,
            channels,
            level_of,
            posteriors,
            level_feats,
            device,
            buffer,
            rng,
            emitted: 0,
            guides: Vec::new(),
            trajectory: None,
            protect: 4,
            coupling: None,
            limits: None,
            last_x0: Vec::new(),
            style: None,
        })
    }

    /// x0 prediction of the whole buffer, [K * C] frame-major.
    pub fn predict(&self) -> Vec<f32> {
        predict_x0_styled(
            self.model,
            &self.device,
            &self.buffer,
            self.channels,
            &self.level_feats,
            self.style.as_deref(),
        )
    }

    /// One network pass; returns the `block` emitted frames (normalised, frame-major).
    pub fn step(&mut self) -> Vec<f32> {
        let (c, h, b) = (self.channels, self.layout.history, self.layout.block);
        let k = self.layout.frames();
        let mut x0 = self.predict();
        if let Some(l) = &self.limits {
            for row in x0[h * c..].chunks_exact_mut(c) {
                l.project(row);
            }
        }
        self.last_x0 = x0.clone();
        let mut next = self.buffer.clone();
        for p in h..k {
            let (c0, ct, sigma) = self.posteriors[p];
            for ch in 0..c {
                let i = p * c + ch;
                let e: f32 = if sigma > 0.0 { self.rng.sample() } else { 0.0 };
                next[i] = (c0 * x0[i] as f64 + ct * self.buffer[i] as f64 + sigma * e as f64) as f32;
            }
        }
        // A trajectory is the specification of the root: emitted frames take it exactly.
        if let Some(t) = &self.trajectory {
            for f in 0..b {
                let frame = self.emitted + f;
                let n = t.root.len() / 3;
                if frame >= t.at && frame < t.at + n {
                    let i = (h + f) * c;
                    next[i..i + 3].copy_from_slice(&t.root[(frame - t.at) * 3..(frame - t.at + 1) * 3]);
                }
            }
        }
        let out = next[h * c..(h + b) * c].to_vec();
        // Shift by one block: history takes the emitted frames, noise enters at the back.
        let mut shifted = Vec::with_capacity(k * c);
        if h > 0 {
            let hist: Vec<f32> = self.buffer[..h * c].iter().chain(out.iter()).copied().collect();
            shifted.extend_from_slice(&hist[hist.len() - h * c..]);
        }
        shifted.extend_from_slice(&next[(h + b) * c..]);
        for _ in 0..b * c {
            shifted.push(self.rng.sample());
        }
        self.buffer = shifted;
        self.emitted += b;
        self.apply_controls();
        out
    }

    /// Writes guide frames (outside the protected blocks) and trajectory targets (in every
    /// noisy frame), noised to each frame's level.
    pub fn apply_controls(&mut self) {
        let (c, h, b) = (self.channels, self.layout.history, self.layout.block);
        let k = self.layout.frames();
        let first = h + self.protect * b;
        // Guides skip the protected blocks (the network smooths the join); the trajectory is
        // written into every noisy frame, and exactly into emitted ones (see `step`).
        for p in h..k {
            let frame = self.emitted + (p - h);
            let ab = self.schedule.alpha_bar[self.level_of[p]];
            let (sa, sn) = (ab.sqrt() as f32, (1.0 - ab).sqrt() as f32);
            for g in self.guides.iter().filter(|_| p >= first) {
                let n = g.frames.len() / c;
                if frame >= g.at && frame < g.at + n {
                    let src = &g.frames[(frame - g.at) * c..(frame - g.at + 1) * c];
                    for ch in 0..c {
                        let e: f32 = self.rng.sample();
                        self.buffer[p * c + ch] = sa * src[ch] + sn * e;
                    }
                }
            }
            if let Some(t) = &self.trajectory {
                let n = t.root.len() / 3;
                if frame >= t.at && frame < t.at + n {
                    let target = &t.root[(frame - t.at) * 3..(frame - t.at + 1) * 3];
                    // Joint velocities in root space contain the root's own displacement: shift
                    // them by the change imposed on it (against the last x0 estimate of this
                    // frame, one block further back in that pass), so the frame stays
                    // self-consistent and the network does not undo the trajectory.
                    if let (Some((norm, layout)), Some(prev)) =
                        (&self.coupling, self.last_x0.get((p + b) * c..(p + b + 1) * c))
                    {
                        let raw = |ch: usize, v: f32| v * norm.std[ch] + norm.mean[ch];
                        let dx = raw(1, target[1]) - raw(1, prev[1]);
                        let dz = raw(2, target[2]) - raw(2, prev[2]);
                        for j in 0..layout.joints {
                            let vx = layout.velocities() + 3 * j;
                            self.buffer[p * c + vx] += sa * dx / norm.std[vx];
                            self.buffer[p * c + vx + 2] += sa * dz / norm.std[vx + 2];
                        }
                    }
                    for ch in 0..3 {
                        let e: f32 = self.rng.sample();
                        self.buffer[p * c + ch] = sa * target[ch] + sn * e;
                    }
                }
            }
        }
    }

    /// Streams `frames` output frames (rounded up to whole blocks).
    pub fn run(&mut self, frames: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(frames * self.channels);
        while out.len() < frames * self.channels {
            out.extend(self.step());
        }
        out.truncate(frames * self.channels);
        out
    }
}
