//! Style fidelity: the share of a stream's windows that a nearest-centroid classifier, fitted
//! on the dataset's training windows of each style, assigns to the style that was asked for.
//! The windows are those of the Fréchet distance (per joint: mean height, positional spread,
//! mean speed over 32 frames), each feature divided by its spread over the training windows.

use crate::eval::{window_features, Decoded};
use tedi_motion::dataset::{Dataset, Split};
use tedi_motion::Skeleton;

pub struct StyleClassifier {
    pub styles: Vec<String>,
    centroids: Vec<Vec<f64>>,
    scale: Vec<f64>,
}

fn windows_of(ds: &Dataset, skel: &Skeleton, fps: f64, split: Split, style: &str) -> Vec<Vec<f64>> {
    ds.header
        .clips
        .iter()
        .filter(|c| c.split == split && c.style.as_deref() == Some(style))
        .flat_map(|c| window_features(skel, &Decoded::new(skel, ds.clip_features(c), fps), fps))
        .collect()
}

impl StyleClassifier {
    /// Fits the centroids on the training windows; `None` for a dataset without styles or a
    /// style without a training window.
    pub fn fit(ds: &Dataset, skel: &Skeleton, fps: f64) -> Option<StyleClassifier> {
        let styles = ds.header.styles.clone();
        if styles.is_empty() {
            return None;
        }
        let per_style: Vec<Vec<Vec<f64>>> = styles.iter().map(|s| windows_of(ds, skel, fps, Split::Train, s)).collect();
        if per_style.iter().any(Vec::is_empty) {
            return None;
        }
        let all: Vec<&Vec<f64>> = per_style.iter().flatten().collect();
        let dims = all[0].len();
        let mean: Vec<f64> = (0..dims).map(|d| all.iter().map(|w| w[d]).sum::<f64>() / all.len() as f64).collect();
        let scale: Vec<f64> = (0..dims)
            .map(|d| {
                let var = all.iter().map(|w| (w[d] - mean[d]).powi(2)).sum::<f64>() / all.len() as f64;
                var.sqrt().max(1e-9)
            })
            .collect();
        let centroids = per_style
            .iter()
            .map(|ws| (0..dims).map(|d| ws.iter().map(|w| w[d]).sum::<f64>() / ws.len() as f64).collect())
            .collect();
        Some(StyleClassifier { styles, centroids, scale })
    }

    /// The index of the style whose centroid is nearest.
    pub fn classify(&self, w: &[f64]) -> usize {
        let dist =
            |c: &Vec<f64>| w.iter().zip(c).zip(&self.scale).map(|((a, b), s)| ((a - b) / s).powi(2)).sum::<f64>();
        (0..self.centroids.len())
            .min_by(|&a, &b| dist(&self.centroids[a]).total_cmp(&dist(&self.centroids[b])))
            .unwrap_or(0)
    }

    /// Share of `windows` assigned to `style` (`None` when the style is not the classifier's).
    pub fn share(&self, windows: &[Vec<f64>], style: &str) -> Option<f64> {
        let want = self.styles.iter().position(|s| s == style)?;
        if windows.is_empty() {
            return Some(0.0);
        }
        Some(windows.iter().filter(|w| self.classify(w) == want).count() as f64 / windows.len() as f64)
    }

    /// The classifier's own accuracy on the dataset's validation windows of `style`: what a
    /// stream of that style can be expected to score (`None`: no validation window).
    pub fn validation_share(&self, ds: &Dataset, skel: &Skeleton, fps: f64, style: &str) -> Option<f64> {
        let w = windows_of(ds, skel, fps, Split::Val, style);
        if w.is_empty() {
            return None;
        }
        self.share(&w, style)
    }
}
