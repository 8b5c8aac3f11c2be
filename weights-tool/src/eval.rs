//! Quality metrics of streamed motion against data (issue: collapse, skating, smoothness,
//! diversity, Fréchet distance). All figures are computed on decoded motion, the same way for
//! generated and for validation clips.

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use serde::Serialize;
use tedi_motion::features::{self, RootStart};
use tedi_motion::math::Vec3;
use tedi_motion::Skeleton;

/// Frames of the running-variance window (paper Fig. 6 uses the variance over time).
pub const VARIANCE_WINDOW: usize = 50;
/// Frames per window of the Fréchet features.
pub const FD_WINDOW: usize = 32;

#[derive(Clone, Debug, Default, Serialize)]
pub struct MotionStats {
    pub frames: usize,
    /// Mean over root-space joint coordinates of their variance within a 50-frame window,
    /// per window start (stride 10), m^2.
    pub running_variance: Vec<f64>,
    pub mean_running_variance: f64,
    /// Mean horizontal speed of contact points while labelled in contact, m/s.
    pub skating_mps: f64,
    pub contact_fraction: f64,
    pub accel_mean: f64,
    pub accel_max: f64,
    pub jerk_mean: f64,
    pub jerk_max: f64,
}

/// World joint and contact positions per frame of a decoded motion.
fn world_positions(skel: &Skeleton, m: &tedi_motion::Motion) -> (Vec<Vec<Vec3>>, Vec<Vec<Vec3>>) {
    let mut joints = Vec::with_capacity(m.num_frames());
    let mut contacts = Vec::with_capacity(m.num_frames());
    for f in 0..m.num_frames() {
        let pose = skel.forward_kinematics(m, f);
        contacts.push(skel.contact_positions(&pose));
        joints.push(pose.positions);
    }
    (joints, contacts)
}

/// Raw features decoded to a motion (start at the origin, heading 0) and that motion
/// re-encoded, so root-space positions come from the rotations. Shared by every metric.
pub struct Decoded {
    pub motion: tedi_motion::Motion,
    pub reencoded: Vec<f32>,
}

impl Decoded {
    pub fn new(skel: &Skeleton, raw: &[f32], fps: f64) -> Decoded {
        let motion = features::decode(skel, raw, fps, RootStart::default());
        let (reencoded, _) = features::encode(skel, &motion);
        Decoded { motion, reencoded }
    }
}

/// Metrics of raw features `raw` (contact labels are read from them) and their decoding.
pub fn motion_stats(skel: &Skeleton, raw: &[f32], decoded: &Decoded, fps: f64) -> MotionStats {
    let l = features::layout(skel);
    let c = l.channels();
    let n = raw.len() / c;
    let (world, contact_pts) = world_positions(skel, &decoded.motion);
    let re = &decoded.reencoded;
    let pcount = 3 * l.joints;
    let mut running = Vec::new();
    let mut start = 0;
    while start + VARIANCE_WINDOW <= n {
        let mut v = 0.0;
        for ch in 0..pcount {
            let vals = (start..start + VARIANCE_WINDOW).map(|t| re[t * c + l.positions() + ch] as f64);
            let mean = vals.clone().sum::<f64>() / VARIANCE_WINDOW as f64;
            v += vals.map(|x| (x - mean).powi(2)).sum::<f64>() / VARIANCE_WINDOW as f64;
        }
        running.push(v / pcount as f64);
        start += 10;
    }
    let (mut skate, mut in_contact, mut samples) = (0.0, 0usize, 0usize);
    for t in 1..n {
        for k in 0..l.contacts {
            samples += 1;
            if raw[t * c + l.contact_labels() + k] > 0.5 {
                let d = contact_pts[t][k] - contact_pts[t - 1][k];
                skate += (d.x * d.x + d.z * d.z).sqrt() * fps;
                in_contact += 1;
            }
        }
    }
    let (mut am, mut ax, mut jm, mut jx, mut na, mut nj) = (0.0, 0.0f64, 0.0, 0.0f64, 0usize, 0usize);
    for t in 1..n.saturating_sub(1) {
        for j in 0..l.joints {
            let a = (world[t + 1][j] - world[t][j].scale(2.0) + world[t - 1][j]).length() * fps * fps;
            am += a;
            ax = ax.max(a);
            na += 1;
            if t + 2 < n {
                let jk = (world[t + 2][j] - world[t + 1][j].scale(3.0) + world[t][j].scale(3.0) - world[t - 1][j])
                    .length()
                    * fps
                    * fps
                    * fps;
                jm += jk;
                jx = jx.max(jk);
                nj += 1;
            }
        }
    }
    let mean_rv = running.iter().sum::<f64>() / running.len().max(1) as f64;
    MotionStats {
        frames: n,
        mean_running_variance: mean_rv,
        running_variance: running,
        skating_mps: skate / in_contact.max(1) as f64,
        contact_fraction: in_contact as f64 / samples.max(1) as f64,
        accel_mean: am / na.max(1) as f64,
        accel_max: ax,
        jerk_mean: jm / nj.max(1) as f64,
        jerk_max: jx,
    }
}

/// Per window of `FD_WINDOW` frames (stride 8): mean root-space height of each joint, spread
/// of each joint's root-space position, mean speed of each joint.
pub fn window_features(skel: &Skeleton, decoded: &Decoded, fps: f64) -> Vec<Vec<f64>> {
    let l = features::layout(skel);
    let c = l.channels();
    let re = &decoded.reencoded;
    let n = re.len() / c;
    let mut out = Vec::new();
    let mut s = 0;
    while s + FD_WINDOW <= n {
        let mut f = Vec::with_capacity(3 * l.joints);
        for j in 0..l.joints {
            let p = |t: usize, a: usize| re[t * c + l.positions() + 3 * j + a] as f64;
            let mean_y = (s..s + FD_WINDOW).map(|t| p(t, 1)).sum::<f64>() / FD_WINDOW as f64;
            let mut spread = 0.0;
            for a in 0..3 {
                let m = (s..s + FD_WINDOW).map(|t| p(t, a)).sum::<f64>() / FD_WINDOW as f64;
                spread += (s..s + FD_WINDOW).map(|t| (p(t, a) - m).powi(2)).sum::<f64>() / FD_WINDOW as f64;
            }
            let speed = (s..s + FD_WINDOW)
                .map(|t| {
                    let v = |a: usize| re[t * c + l.velocities() + 3 * j + a] as f64;
                    (v(0).powi(2) + v(1).powi(2) + v(2).powi(2)).sqrt() * fps
                })
                .sum::<f64>()
                / FD_WINDOW as f64;
            f.extend([mean_y, spread.sqrt(), speed]);
        }
        out.push(f);
        s += 8;
    }
    out
}

fn gaussian(rows: &[Vec<f64>]) -> (DVector<f64>, DMatrix<f64>) {
    let d = rows.first().map_or(0, |r| r.len());
    let n = rows.len().max(1) as f64;
    let mut mu = DVector::zeros(d);
    for r in rows {
        mu += DVector::from_column_slice(r);
    }
    mu /= n;
    let mut cov = DMatrix::zeros(d, d);
    for r in rows {
        let x = DVector::from_column_slice(r) - &mu;
        cov += &x * x.transpose();
    }
    cov /= (n - 1.0).max(1.0);
    (mu, cov)
}

fn sqrt_psd(m: &DMatrix<f64>) -> DMatrix<f64> {
    let sym = (m + m.transpose()) * 0.5;
    let e = SymmetricEigen::new(sym);
    let vals = e.eigenvalues.map(|v| v.max(0.0).sqrt());
    &e.eigenvectors * DMatrix::from_diagonal(&vals) * e.eigenvectors.transpose()
}

/// Fréchet distance between Gaussian fits of two sets of feature rows.
pub fn frechet(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    let (m1, s1) = gaussian(a);
    let (m2, s2) = gaussian(b);
    let r1 = sqrt_psd(&s1);
    let inner = sqrt_psd(&(&r1 * &s2 * &r1));
    (&m1 - &m2).norm_squared() + (s1.trace() + s2.trace() - 2.0 * inner.trace())
}

/// Mean pairwise distance (m, mean over joints) between rollouts' root-space poses over
/// frames `from..to`.
pub fn diversity(skel: &Skeleton, rollouts: &[Vec<f32>], from: usize, to: usize) -> f64 {
    let l = features::layout(skel);
    let c = l.channels();
    let reenc: Vec<Vec<f32>> = rollouts
        .iter()
        .map(|r| features::encode(skel, &features::decode(skel, r, 30.0, RootStart::default())).0)
        .collect();
    let (mut sum, mut n) = (0.0, 0usize);
    for i in 0..reenc.len() {
        for k in i + 1..reenc.len() {
            for t in from..to.min(reenc[i].len() / c).min(reenc[k].len() / c) {
                for j in 0..l.joints {
                    let d = (0..3)
                        .map(|a| {
                            let ch = t * c + l.positions() + 3 * j + a;
                            (reenc[i][ch] - reenc[k][ch]) as f64
                        })
                        .map(|x| x * x)
                        .sum::<f64>()
                        .sqrt();
                    sum += d;
                    n += 1;
                }
            }
        }
    }
    sum / n.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frechet_of_identical_sets_is_zero_and_grows_with_shift() {
        let a: Vec<Vec<f64>> =
            (0..200).map(|i| vec![(i as f64 * 0.37).sin(), (i as f64 * 0.11).cos(), i as f64 % 7.0]).collect();
        assert!(frechet(&a, &a).abs() < 1e-9);
        let b: Vec<Vec<f64>> = a.iter().map(|r| r.iter().map(|v| v + 1.0).collect()).collect();
        assert!((frechet(&a, &b) - 3.0).abs() < 1e-6);
    }
}
