//! Training windows: K-frame slices of one split of a dataset, drawn uniformly or in
//! proportion to their motion, each with its clip's row of the style table.

use anyhow::{bail, Result};
use rand::Rng;
use tedi_motion::dataset::{Dataset, Split};

/// Windows of normalised features drawn from one split of a dataset.
pub struct WindowSampler<'a> {
    pub dataset: &'a Dataset,
    split: Split,
    /// (clip start frame, usable start positions) for clips at least one window long.
    clips: Vec<(usize, usize)>,
    /// Each of those clips' row of the style table (0, "any", for a clip without a style).
    clip_styles: Vec<usize>,
    total: usize,
    pub window: usize,
    /// Running sum of start weights over all usable starts (clip order), when windows are
    /// weighted by their motion; `None` draws every start equally often.
    cumulative: Option<Vec<f64>>,
}

impl<'a> WindowSampler<'a> {
    pub fn new(dataset: &'a Dataset, split: Split, window: usize) -> Result<WindowSampler<'a>> {
        let clips = tedi_motion::dataset::window_starts(dataset, split, window);
        let total = clips.iter().map(|c| c.1).sum();
        if total == 0 {
            bail!("no {split:?} clip is at least {window} frames long");
        }
        let h = &dataset.header;
        let row = |style: &Option<String>| {
            style.as_ref().and_then(|s| h.styles.iter().position(|n| n == s)).map_or(0, |i| i + 1)
        };
        // The clips window_starts keeps, in its order.
        let clip_styles =
            h.clips.iter().filter(|c| c.split == split && c.frames >= window).map(|c| row(&c.style)).collect();
        Ok(WindowSampler { dataset, split, clips, clip_styles, total, window, cumulative: None })
    }

    /// Mean activity of the window at every usable start, in draw order
    /// (`tedi_motion::dataset::window_activity`).
    pub fn window_activity(&self) -> Vec<f64> {
        tedi_motion::dataset::window_activity(self.dataset, self.split, self.window)
    }

    /// Draw weight of a window of mean activity `a` (`tedi_motion::dataset::motion_weight`).
    pub fn motion_weight(a: f64, power: f64) -> f64 {
        tedi_motion::dataset::motion_weight(a, power)
    }

    /// Draws each window start with probability proportional to `activity ^ power` (see
    /// [`WindowSampler::window_activity`]), so idle stances are drawn less often than actions.
    /// `power = 0` keeps uniform draws.
    pub fn weighted_by_motion(mut self, power: f64) -> WindowSampler<'a> {
        if power == 0.0 {
            self.cumulative = None;
            return self;
        }
        let mut running = 0.0;
        let cumulative = self
            .window_activity()
            .into_iter()
            .map(|a| {
                running += Self::motion_weight(a, power);
                running
            })
            .collect();
        self.cumulative = Some(cumulative);
        self
    }

    /// Share of draws, with windows weighted by `power`, whose activity is below `mps`
    /// (`tedi_motion::dataset::idle_share`).
    pub fn idle_share(activity: &[f64], power: f64, mps: f64) -> f64 {
        tedi_motion::dataset::idle_share(activity, power, mps)
    }

    /// One window, frame-major [K * C], normalised, mirrored when asked.
    pub fn window<R: Rng>(&self, rng: &mut R, mirror: bool) -> Vec<f32> {
        let mut w = self.raw_window(rng, mirror);
        self.dataset.header.normalization.normalize(&mut w);
        w
    }

    /// [`WindowSampler::window`] before normalisation (raw features).
    pub fn raw_window<R: Rng>(&self, rng: &mut R, mirror: bool) -> Vec<f32> {
        self.raw_window_styled(rng, mirror).0
    }

    /// [`WindowSampler::window`] and its clip's row of the style table.
    pub fn window_styled<R: Rng>(&self, rng: &mut R, mirror: bool) -> (Vec<f32>, usize) {
        let (mut w, style) = self.raw_window_styled(rng, mirror);
        self.dataset.header.normalization.normalize(&mut w);
        (w, style)
    }

    fn raw_window_styled<R: Rng>(&self, rng: &mut R, mirror: bool) -> (Vec<f32>, usize) {
        let mut pick = match &self.cumulative {
            None => rng.random_range(0..self.total),
            Some(cum) => {
                let u = rng.random::<f64>() * cum.last().copied().unwrap_or(0.0);
                cum.partition_point(|&v| v <= u).min(self.total - 1)
            }
        };
        let (mut start, mut style) = (0, 0);
        for (&(s, n), &row) in self.clips.iter().zip(&self.clip_styles) {
            if pick < n {
                (start, style) = (s + pick, row);
                break;
            }
            pick -= n;
        }
        let c = self.dataset.header.channels;
        let raw = &self.dataset.data[start * c..(start + self.window) * c];
        let w = if mirror { self.dataset.header.mirror.apply(raw) } else { raw.to_vec() };
        (w, style)
    }
}
