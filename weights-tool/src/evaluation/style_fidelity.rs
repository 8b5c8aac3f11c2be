//! Style fidelity: the share of a stream's windows that a nearest-centroid classifier, fitted
//! on the dataset's training windows of each style, assigns to the style that was asked for.
//! A window's features: those of the Fréchet distance (per joint: mean height, positional
//! spread, mean speed over 32 frames) and what tells styles apart beyond them: the root's
//! travel and turning speed and each joint's mean place in the root's frame (x, z). Distances
//! are taken after whitening by the pooled within-style covariance (with a small ridge), which
//! makes the nearest-centroid rule linear discriminant analysis's.

use crate::eval::{window_features, Decoded, FD_WINDOW};
use tedi_motion::dataset::{Dataset, Split};
use tedi_motion::{features, Skeleton};

/// The classifier's features of every 32-frame window (stride 8) of decoded motion.
pub fn style_features(skel: &Skeleton, decoded: &Decoded, fps: f64) -> Vec<Vec<f64>> {
    let l = features::layout(skel);
    let c = l.channels();
    let re = &decoded.reencoded;
    window_features(skel, decoded, fps)
        .into_iter()
        .enumerate()
        .map(|(i, mut f)| {
            let frames = i * 8..i * 8 + FD_WINDOW;
            let mean = |g: &dyn Fn(usize) -> f64| frames.clone().map(g).sum::<f64>() / FD_WINDOW as f64;
            let at = |t: usize, ch: usize| re[t * c + ch] as f64;
            f.push(mean(&|t| (at(t, 1).powi(2) + at(t, 2).powi(2)).sqrt() * fps));
            f.push(mean(&|t| at(t, 0).abs() * fps));
            for j in 0..l.joints {
                let p = l.positions() + 3 * j;
                f.push(mean(&|t| at(t, p)));
                f.push(mean(&|t| at(t, p + 2)));
            }
            f
        })
        .collect()
}

pub struct StyleClassifier {
    pub styles: Vec<String>,
    /// Each style's centroid, in the whitened space.
    centroids: Vec<nalgebra::DVector<f64>>,
    /// Whitening by the pooled within-style covariance (so the nearest centroid is linear
    /// discriminant analysis's rule): `w -> whiten (w - mean)`.
    mean: nalgebra::DVector<f64>,
    whiten: nalgebra::DMatrix<f64>,
}

fn windows_of(ds: &Dataset, skel: &Skeleton, fps: f64, split: Split, style: &str) -> Vec<Vec<f64>> {
    ds.header
        .clips
        .iter()
        .filter(|c| c.split == split && c.style.as_deref() == Some(style))
        .flat_map(|c| style_features(skel, &Decoded::new(skel, ds.clip_features(c), fps), fps))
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
        use nalgebra::{DMatrix, DVector};
        let all: Vec<&Vec<f64>> = per_style.iter().flatten().collect();
        let dims = all[0].len();
        let n = all.len() as f64;
        let mean = DVector::from_fn(dims, |d, _| all.iter().map(|w| w[d]).sum::<f64>() / n);
        let centroid =
            |ws: &Vec<Vec<f64>>| DVector::from_fn(dims, |d, _| ws.iter().map(|w| w[d]).sum::<f64>() / ws.len() as f64);
        let raw_centroids: Vec<DVector<f64>> = per_style.iter().map(centroid).collect();
        let mut cov = DMatrix::<f64>::zeros(dims, dims);
        for (ws, c) in per_style.iter().zip(&raw_centroids) {
            for w in ws {
                let x = DVector::from_column_slice(w) - c;
                cov += &x * x.transpose();
            }
        }
        cov /= n;
        // A ridge of 1% of the mean variance keeps features that barely vary from dominating.
        let ridge = 0.01 * cov.trace() / dims as f64 + 1e-12;
        for d in 0..dims {
            cov[(d, d)] += ridge;
        }
        let chol = nalgebra::linalg::Cholesky::new(cov)?;
        let whiten = chol.l().try_inverse()?;
        let centroids = raw_centroids.iter().map(|c| &whiten * (c - &mean)).collect();
        Some(StyleClassifier { styles, centroids, mean, whiten })
    }

    /// The index of the style whose centroid is nearest.
    pub fn classify(&self, w: &[f64]) -> usize {
        let x = &self.whiten * (nalgebra::DVector::from_column_slice(w) - &self.mean);
        let dist = |c: &nalgebra::DVector<f64>| (&x - c).norm_squared();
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
