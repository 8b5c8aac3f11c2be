//! Cosine variance schedule, per-frame level vectors, forward noising and the DDPM posterior
//! between any two levels (respacing).

use crate::config::{Config, InferenceSchedule, LevelsPer};
use rand::Rng;

/// `alpha_bar[t]` for t = 0..=levels, with `alpha_bar[0] = 1` (clean).
#[derive(Clone, Debug)]
pub struct Schedule {
    pub alpha_bar: Vec<f64>,
}

impl Schedule {
    /// Nichol & Dhariwal's cosine schedule: `f(t) = cos(((t/T + s) / (1 + s)) * pi/2)^2`,
    /// `alpha_bar(t) = f(t) / f(0)`, with each step's beta clipped to 0.999.
    pub fn cosine(levels: usize, s: f64) -> Schedule {
        let f = |t: f64| (((t / levels as f64 + s) / (1.0 + s)) * std::f64::consts::FRAC_PI_2).cos().powi(2);
        let mut alpha_bar = vec![1.0];
        for t in 1..=levels {
            let beta = (1.0 - f(t as f64) / f((t - 1) as f64)).min(0.999);
            let prev = alpha_bar[t - 1];
            alpha_bar.push(prev * (1.0 - beta));
        }
        Schedule { alpha_bar }
    }

    pub fn levels(&self) -> usize {
        self.alpha_bar.len() - 1
    }

    /// Min-SNR-gamma weight of each level 0..=T for x0 prediction, `min(SNR_t, gamma)` with
    /// `SNR_t = ab_t / (1 - ab_t)` (infinite at level 0), divided by its mean over the levels.
    pub fn min_snr_weights(&self, gamma: f64) -> Vec<f64> {
        let raw: Vec<f64> =
            self.alpha_bar.iter().map(|&ab| if ab >= 1.0 { gamma } else { (ab / (1.0 - ab)).min(gamma) }).collect();
        let mean = raw.iter().sum::<f64>() / raw.len() as f64;
        raw.iter().map(|w| w / mean).collect()
    }

    /// Coefficients of `q(x_s | x_t, x0)` for s < t: mean `c0 * x0 + ct * x_t`, std `sigma`.
    /// With s = t - 1 this is the usual DDPM posterior; larger gaps are the respaced one.
    pub fn posterior(&self, t: usize, s: usize) -> (f64, f64, f64) {
        let (at, as_) = (self.alpha_bar[t], self.alpha_bar[s]);
        let a_ts = at / as_;
        let beta_ts = 1.0 - a_ts;
        let c0 = as_.sqrt() * beta_ts / (1.0 - at);
        let ct = a_ts.sqrt() * (1.0 - as_) / (1.0 - at);
        let var = if s == 0 { 0.0 } else { beta_ts * (1.0 - as_) / (1.0 - at) };
        (c0, ct, var.sqrt())
    }

    /// [`Schedule::posterior`] with DDIM's eta (Song et al. 2021, eq. 12): the noise is
    /// `eta` times the DDPM posterior's and the mean leans on `x_t` by as much as keeps the
    /// marginal of level s, `sqrt(ab_s) x0 + sqrt(1 - ab_s) e`: `sigma = eta * sigma_ddpm`,
    /// `ct = sqrt(1 - ab_s - sigma^2) / sqrt(1 - ab_t)`, `c0 = sqrt(ab_s) - ct sqrt(ab_t)`.
    /// Above 1, sigma is capped at `sqrt(1 - ab_s)`, where `ct` is 0: the step is the clean
    /// prediction noised afresh to level s. Eta 1 returns the DDPM coefficients themselves
    /// (bit for bit).
    pub fn posterior_eta(&self, t: usize, s: usize, eta: f64) -> (f64, f64, f64) {
        let ddpm = self.posterior(t, s);
        if eta == 1.0 {
            return ddpm;
        }
        let (at, as_) = (self.alpha_bar[t], self.alpha_bar[s]);
        let (sigma, cap) = (eta * ddpm.2, (1.0 - as_).sqrt());
        if sigma >= cap {
            return (as_.sqrt(), 0.0, cap);
        }
        let ct = (1.0 - as_ - sigma * sigma).max(0.0).sqrt() / (1.0 - at).sqrt();
        (as_.sqrt() - ct * at.sqrt(), ct, sigma)
    }

    /// Posterior coefficients `(c0, ct, sigma)` of every buffer position of `layout` (zeros
    /// for the history, which is not stepped): the noisy block at level l_j moves to l_{j-1},
    /// the front block to 0, each with the schedule's eta and noise scale at its level.
    pub fn buffer_posteriors(&self, layout: &InferenceSchedule) -> Vec<(f64, f64, f64)> {
        let level = layout.levels(self.alpha_bar.len() - 1);
        let (h, b) = (layout.history, layout.block);
        (0..level.len())
            .map(|p| {
                if p < h {
                    return (0.0, 0.0, 0.0);
                }
                let prev = if p < h + b { 0 } else { level[p - b] };
                let (c0, ct, sigma) = self.posterior_eta(level[p], prev, layout.eta_at(level[p]));
                (c0, ct, sigma * layout.noise_scale_at(level[p]))
            })
            .collect()
    }
}

/// The level vector of one training window: i.i.d. uniform levels in 0..=T with probability
/// `p_random`, else the ramp of a uniformly chosen inference schedule (of those whose block
/// `ramp_blocks` names, when given). With
/// `levels_per: window`, one level in 1..=T for every frame (ordinary DDPM training).
pub fn training_levels<R: Rng>(config: &Config, rng: &mut R) -> Vec<usize> {
    let t = config.diffusion.levels;
    let k = config.model.window;
    if config.diffusion.levels_per == LevelsPer::Window {
        let level = rng.random_range(1..=t);
        return vec![level; k];
    }
    if rng.random::<f64>() < config.diffusion.p_random {
        (0..k).map(|_| rng.random_range(0..=t)).collect()
    } else {
        // Schedules with the same levels have one ramp (those that differ only in their
        // sampler, and a staggered schedule beside the B = 1 one of its window): count it
        // once, so adding such a schedule to a config does not change what training draws.
        let mut ramps: Vec<Vec<usize>> = Vec::new();
        let drawn = |s: &InferenceSchedule| config.diffusion.ramp_blocks.as_ref().is_none_or(|b| b.contains(&s.block));
        for s in config.inference.iter().filter(|s| drawn(s)) {
            let levels = s.levels(t);
            if !ramps.contains(&levels) {
                ramps.push(levels);
            }
        }
        ramps.swap_remove(rng.random_range(0..ramps.len()))
    }
}

/// Sinusoidal features of a level (transformer-style, base 10000), `n` values.
pub fn level_features(level: usize, n: usize) -> Vec<f32> {
    let half = n / 2;
    let mut out = Vec::with_capacity(n);
    for i in 0..half {
        let freq = (-(10000f64.ln()) * i as f64 / half as f64).exp();
        out.push((level as f64 * freq).sin() as f32);
    }
    for i in 0..half {
        let freq = (-(10000f64.ln()) * i as f64 / half as f64).exp();
        out.push((level as f64 * freq).cos() as f32);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_schedule_is_monotone_and_ends_noisy() {
        let s = Schedule::cosine(64, 0.008);
        assert_eq!(s.alpha_bar[0], 1.0);
        assert!(s.alpha_bar.windows(2).all(|w| w[1] < w[0]));
        assert!(s.alpha_bar[64] < 1e-3);
    }

    #[test]
    fn posterior_of_a_noise_free_chain_returns_x0() {
        // If x_t = sqrt(ab_t) x0 exactly, the posterior mean is sqrt(ab_s) x0.
        let s = Schedule::cosine(64, 0.008);
        for (t, u) in [(10, 9), (40, 20), (64, 0)] {
            let (c0, ct, _) = s.posterior(t, u);
            let x0 = 0.7;
            let xt = s.alpha_bar[t].sqrt() * x0;
            assert!((c0 * x0 + ct * xt - s.alpha_bar[u].sqrt() * x0).abs() < 1e-12);
        }
        assert_eq!(s.posterior(5, 0).2, 0.0);
    }

    #[test]
    fn ddim_eta_keeps_each_levels_marginal_and_scales_the_noise() {
        let s = Schedule::cosine(64, 0.008);
        for (t, u) in [(2, 1), (16, 15), (40, 38), (64, 62)] {
            let ddpm = s.posterior(t, u);
            assert_eq!(s.posterior_eta(t, u, 1.0), ddpm);
            for eta in [0.0, 0.3, 0.7] {
                let (c0, ct, sigma) = s.posterior_eta(t, u, eta);
                assert!((sigma - eta * ddpm.2).abs() < 1e-15);
                // x_t = sqrt(ab_t) x0 + sqrt(1 - ab_t) e gives x_s = (c0 + ct sqrt(ab_t)) x0 +
                // noise of variance ct^2 (1 - ab_t) + sigma^2: level s's marginal for every eta.
                let (at, as_) = (s.alpha_bar[t], s.alpha_bar[u]);
                assert!((c0 + ct * at.sqrt() - as_.sqrt()).abs() < 1e-12, "t {t} eta {eta}");
                assert!((ct * ct * (1.0 - at) + sigma * sigma - (1.0 - as_)).abs() < 1e-12, "t {t} eta {eta}");
                // Less fresh noise means more weight on the frame's own noisy value.
                assert!(ct > ddpm.1 || eta == 1.0);
            }
        }
        // The step to the clean level has no noise and is x0 whatever eta.
        assert_eq!(s.posterior_eta(1, 0, 0.3), (1.0, 0.0, 0.0));
        assert_eq!(s.posterior_eta(1, 0, 3.0), (1.0, 0.0, 0.0));
        // Above 1: more noise, less of x_t, the marginal kept; capped where x_t counts for
        // nothing (a gap of 4-5 levels, as at B = 4, reaches it below eta 1.3).
        for (t, u) in [(9, 5), (20, 16), (40, 36)] {
            let (at, as_) = (s.alpha_bar[t], s.alpha_bar[u]);
            let ddpm = s.posterior(t, u);
            let mild = s.posterior_eta(t, u, 1.1);
            assert!(mild.2 > ddpm.2 && mild.1 < ddpm.1 && mild.1 > 0.0, "t {t}");
            let (c0, ct, sigma) = s.posterior_eta(t, u, 2.0);
            assert_eq!(ct, 0.0, "t {t}");
            assert!((sigma - (1.0 - as_).sqrt()).abs() < 1e-15 && (c0 - as_.sqrt()).abs() < 1e-15);
            for (c0, ct, sigma) in [mild, (c0, ct, sigma)] {
                assert!((c0 + ct * at.sqrt() - as_.sqrt()).abs() < 1e-12);
                assert!((ct * ct * (1.0 - at) + sigma * sigma - (1.0 - as_)).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn the_noise_scale_multiplies_the_fresh_noise_above_its_level_only() {
        let s = Schedule::cosine(64, 0.008);
        let ddpm = InferenceSchedule::new(8, 14, 4);
        let hot = InferenceSchedule { noise_scale: 1.3, noise_scale_above: 32, ..ddpm };
        let level = ddpm.levels(64);
        let (a, b) = (s.buffer_posteriors(&ddpm), s.buffer_posteriors(&hot));
        for p in 0..64 {
            let want = if level[p] > 32 { (a[p].0, a[p].1, a[p].2 * 1.3) } else { a[p] };
            assert_eq!(b[p], want, "position {p} at level {}", level[p]);
        }
        assert!((8..64).any(|p| level[p] > 32) && (8..64).any(|p| level[p] <= 32 && a[p].2 > 0.0));
        // At B = 4, eta 2 is capped at every step: each re-noises its clean prediction.
        let renoise = s.buffer_posteriors(&InferenceSchedule { eta: 2.0, ..ddpm });
        for (p, &(c0, ct, sigma)) in renoise.iter().enumerate().skip(8) {
            let prev = if p < 12 { 0 } else { level[p - 4] };
            let ab = s.alpha_bar[prev];
            assert_eq!((c0, ct, sigma), (ab.sqrt(), 0.0, (1.0 - ab).sqrt()), "position {p}");
        }
    }

    #[test]
    fn buffer_posteriors_apply_eta_only_up_to_eta_levels() {
        let s = Schedule::cosine(64, 0.008);
        let ddpm = InferenceSchedule::new(8, 56, 1);
        let low = InferenceSchedule { eta: 0.5, eta_levels: 16, ..ddpm };
        let every = InferenceSchedule { eta: 0.5, eta_levels: 0, ..ddpm };
        let level = ddpm.levels(64);
        let (a, b, c) = (s.buffer_posteriors(&ddpm), s.buffer_posteriors(&low), s.buffer_posteriors(&every));
        assert_eq!(a.len(), 64);
        for p in 0..64 {
            if p < 8 {
                assert_eq!((a[p], b[p], c[p]), ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)));
                continue;
            }
            let prev = if p == 8 { 0 } else { level[p - 1] };
            assert_eq!(a[p], s.posterior(level[p], prev));
            assert_eq!(c[p], s.posterior_eta(level[p], prev, 0.5));
            let want = if level[p] <= 16 { c[p] } else { a[p] };
            assert_eq!(b[p], want, "position {p} at level {}", level[p]);
        }
        assert!((8..64).any(|p| level[p] > 1 && level[p] <= 16 && b[p] != a[p]));
    }

    #[test]
    fn a_schedule_with_the_levels_of_another_does_not_change_training_levels() {
        use rand::SeedableRng;
        let config: Config = serde_json::from_str(include_str!("../../../models/default/config.json")).expect("config");
        let mut with_eta = config.clone();
        with_eta.inference.push(InferenceSchedule { eta: 0.5, eta_levels: 16, ..config.inference[1] });
        // Staggered B = 4 has the levels of B = 1 at the same window.
        with_eta.inference.push(InferenceSchedule { stagger: true, ..InferenceSchedule::new(8, 14, 4) });
        with_eta.validate().expect("valid");
        let (mut r1, mut r2) = (rand::rngs::StdRng::seed_from_u64(7), rand::rngs::StdRng::seed_from_u64(7));
        for _ in 0..500 {
            assert_eq!(training_levels(&config, &mut r1), training_levels(&with_eta, &mut r2));
        }
    }

    #[test]
    fn min_snr_weights_cap_the_clean_levels_and_fade_the_noisy_ones() {
        let s = Schedule::cosine(64, 0.008);
        let w = s.min_snr_weights(5.0);
        assert_eq!(w.len(), 65);
        assert!((w.iter().sum::<f64>() / 65.0 - 1.0).abs() < 1e-12);
        // Levels 0..=16 have SNR above 5 (ab(16) = 0.847): all at the cap.
        assert!(w[..=16].iter().all(|&x| (x - w[0]).abs() < 1e-12));
        assert!(w[17] < w[0]);
        assert!(w[16..].windows(2).all(|p| p[1] < p[0]));
        let ab = s.alpha_bar[40];
        assert!((w[40] / w[0] - ab / (1.0 - ab) / 5.0).abs() < 1e-12);
        assert!(w[64] < 1e-5);
    }

    #[test]
    fn window_mode_gives_one_noisy_level_per_window() {
        use rand::SeedableRng;
        let mut config: Config =
            serde_json::from_str(include_str!("../../../models/default/config.json")).expect("config");
        config.diffusion.levels_per = LevelsPer::Window;
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..2000 {
            let v = training_levels(&config, &mut rng);
            assert_eq!(v.len(), config.model.window);
            assert!(v.iter().all(|&l| l == v[0] && (1..=config.diffusion.levels).contains(&l)));
            seen.insert(v[0]);
        }
        // Every level is drawn (2,000 draws over 64 levels miss one with probability ~1e-12).
        assert_eq!(seen.len(), config.diffusion.levels);
    }
}
