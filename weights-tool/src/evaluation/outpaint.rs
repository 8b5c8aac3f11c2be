//! The baseline a user would otherwise build: an ordinary fixed-window diffusion model (one
//! noise level for the whole window, `levels_per: window`) made long by outpainting, as the
//! paper did with MDM (§4). Each window starts from N(0, I), runs the reverse chain over its
//! denoising steps, and after every step its first `overlap` frames are replaced by the
//! previous window's last frames noised to the step's level (in-painting by replacement).
//! The other `window - overlap` frames are emitted; the next window takes its context from
//! their end. Emission comes in bursts of `window - overlap` frames after `steps` passes.

use crate::config::Config;
use crate::diffusion::{level_features, Schedule};
use crate::model::Tedi;
use crate::sampler::predict_x0;
use anyhow::{bail, Result};
use burn::prelude::*;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

pub struct Outpainter<'a> {
    model: &'a Tedi,
    schedule: Schedule,
    device: Device,
    pub window: usize,
    pub overlap: usize,
    pub channels: usize,
    /// Levels visited from noise to clean, e.g. `[64, 63, ..., 1]`; the chain ends at level 0.
    pub steps: Vec<usize>,
    /// Level features of each step's level, `[1, K, F]` with every frame at that level.
    feats: Vec<Tensor<3>>,
    /// The last `overlap` emitted frames (normalised, frame-major): the next window's context.
    context: Vec<f32>,
    rng: StdRng,
    /// Network passes run so far.
    pub passes: usize,
    /// The whole last window (context frames included), normalised, frame-major.
    pub last_window: Vec<f32>,
}

impl<'a> Outpainter<'a> {
    /// `primer` (normalised, frame-major, at least `overlap` frames): its first `overlap`
    /// frames are the first window's context. `steps` denoising steps respace the trained
    /// levels evenly (`steps = levels` is the full chain).
    pub fn new(
        model: &'a Tedi,
        config: &Config,
        channels: usize,
        primer: &[f32],
        overlap: usize,
        steps: usize,
        seed: u64,
    ) -> Result<Outpainter<'a>> {
        let (k, t) = (config.model.window, config.diffusion.levels);
        if overlap == 0 || overlap >= k {
            bail!("outpainting overlap must be in 1..{k} frames, got {overlap}");
        }
        if steps == 0 || steps > t {
            bail!("outpainting steps must be in 1..={t} (the trained levels), got {steps}");
        }
        if primer.len() < overlap * channels {
            bail!("primer has {} frames, the overlap needs {overlap}", primer.len() / channels.max(1));
        }
        let device = model.input.weight.val().device();
        // Level of step j (1-based from clean): round(j * T / steps), strictly decreasing.
        let levels: Vec<usize> = (1..=steps).rev().map(|j| (j * t + steps / 2) / steps).collect();
        let f = config.model.level_features;
        let feats = levels
            .iter()
            .map(|&l| {
                let one = level_features(l, f);
                let all: Vec<f32> = (0..k).flat_map(|_| one.iter().copied()).collect();
                Tensor::<3>::from_data(TensorData::new(all, [1, k, f]), &device)
            })
            .collect();
        Ok(Outpainter {
            model,
            schedule: Schedule::cosine(t, config.diffusion.cosine_s),
            device,
            window: k,
            overlap,
            channels,
            steps: levels,
            feats,
            context: primer[..overlap * channels].to_vec(),
            rng: StdRng::seed_from_u64(seed),
            passes: 0,
            last_window: Vec::new(),
        })
    }

    /// Frames emitted per window.
    pub fn new_frames(&self) -> usize {
        self.window - self.overlap
    }

    fn noise(&mut self) -> f32 {
        self.rng.sample(StandardNormal)
    }

    /// Generates one window; returns its `window - overlap` new frames.
    pub fn next_window(&mut self) -> Vec<f32> {
        let (k, c, o) = (self.window, self.channels, self.overlap);
        let mut x: Vec<f32> = (0..k * c).map(|_| self.noise()).collect();
        for (i, &level) in self.steps.clone().iter().enumerate() {
            let next = self.steps.get(i + 1).copied().unwrap_or(0);
            let x0 = predict_x0(self.model, &self.device, &x, c, &self.feats[i]);
            self.passes += 1;
            let (c0, ct, sigma) = self.schedule.posterior(level, next);
            for (v, p) in x.iter_mut().zip(&x0) {
                let e = if sigma > 0.0 { self.rng.sample::<f32, _>(StandardNormal) as f64 } else { 0.0 };
                *v = (c0 * *p as f64 + ct * *v as f64 + sigma * e) as f32;
            }
            // In-painting by replacement: the known frames at the level just reached.
            let ab = self.schedule.alpha_bar[next];
            let (sa, sn) = (ab.sqrt() as f32, (1.0 - ab).sqrt() as f32);
            for i in 0..o * c {
                let e = if next > 0 { self.noise() } else { 0.0 };
                x[i] = sa * self.context[i] + sn * e;
            }
        }
        let out = x[o * c..].to_vec();
        self.context = x[(k - o) * c..].to_vec();
        self.last_window = x;
        out
    }

    /// Streams `frames` frames (whole windows, truncated).
    pub fn run(&mut self, frames: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(frames * self.channels);
        while out.len() < frames * self.channels {
            out.extend(self.next_window());
        }
        out.truncate(frames * self.channels);
        out
    }
}

/// Jerk at window seams against jerk elsewhere. `jerk[t]` is the per-frame jerk magnitude
/// (mean over joints) from the stencil over frames t-1..t+2; seams lie before every frame
/// index that is a multiple of `period`, and a stencil touches the seam before frame b when
/// t is b-2, b-1 or b.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct SeamJerk {
    pub period: usize,
    pub seam_mean: f64,
    pub seam_peak: f64,
    pub elsewhere_mean: f64,
    pub elsewhere_peak: f64,
    /// Mean jerk by phase `t mod period` (phase 0 is the first frame of a window).
    pub by_phase: Vec<f64>,
}

impl SeamJerk {
    pub fn of(jerk: &[f64], period: usize) -> SeamJerk {
        let period = period.max(1);
        let (mut s, mut sn, mut sp, mut e, mut en, mut ep) = (0.0, 0usize, 0.0f64, 0.0, 0usize, 0.0f64);
        let mut phase = vec![(0.0, 0usize); period];
        for (t, &j) in jerk.iter().enumerate() {
            // Skip the first window: its start is the primer's context, not a seam.
            if t < period {
                continue;
            }
            let r = t % period;
            phase[r].0 += j;
            phase[r].1 += 1;
            if r == 0 || r >= period.saturating_sub(2) {
                s += j;
                sn += 1;
                sp = sp.max(j);
            } else {
                e += j;
                en += 1;
                ep = ep.max(j);
            }
        }
        SeamJerk {
            period,
            seam_mean: s / sn.max(1) as f64,
            seam_peak: sp,
            elsewhere_mean: e / en.max(1) as f64,
            elsewhere_peak: ep,
            by_phase: phase.iter().map(|(v, n)| v / (*n).max(1) as f64).collect(),
        }
    }

    pub fn mean_ratio(&self) -> f64 {
        self.seam_mean / self.elsewhere_mean.max(1e-12)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seam_jerk_finds_a_periodic_jump_and_not_a_smooth_signal() {
        let period = 32;
        let n = 640;
        let smooth: Vec<f64> = (0..n).map(|t| 100.0 + 10.0 * (t as f64 * 0.05).sin()).collect();
        let s = SeamJerk::of(&smooth, period);
        assert!((s.mean_ratio() - 1.0).abs() < 0.1, "smooth ratio {}", s.mean_ratio());
        // A jump between windows: the three stencils that straddle it see it.
        let jumpy: Vec<f64> = smooth
            .iter()
            .enumerate()
            .map(|(t, v)| if [0, 30, 31].contains(&(t % period)) { v * 5.0 } else { *v })
            .collect();
        let j = SeamJerk::of(&jumpy, period);
        assert!(j.mean_ratio() > 4.0, "jump ratio {}", j.mean_ratio());
        assert!(j.seam_peak > 4.0 * j.elsewhere_peak / 1.2);
        assert_eq!(j.by_phase.len(), period);
        assert!(j.by_phase[0] > 4.0 * j.by_phase[10]);
    }
}
