//! Quality metrics of streamed motion against data (issue: collapse, skating, smoothness,
//! diversity, Fréchet distance). All figures are computed on decoded motion, the same way for
//! generated and for validation clips.

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use serde::Serialize;
use tedi_motion::dataset::{Dataset, Split};
use tedi_motion::features::{self, RootStart};
use tedi_motion::footlock;
use tedi_motion::math::Vec3;
use tedi_motion::Skeleton;

/// Frames of the running-variance window (paper Fig. 6 uses the variance over time).
pub const VARIANCE_WINDOW: usize = 50;
/// Frames of the sustained-slide span (`MotionStats::slide_mps`).
pub const SLIDE_SPAN: usize = 5;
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
    /// The same after root locking (`tedi_motion::footlock`, what `sample` and `tedi-sim
    /// stream` write by default), m/s.
    pub skating_locked_mps: f64,
    /// Sustained slide: horizontal displacement over `SLIDE_SPAN` frames / their duration, of
    /// contact points labelled in contact throughout, m/s. Unlike `skating_mps` it ignores
    /// frame-to-frame jitter and measures drift.
    pub slide_mps: f64,
    /// Support-point skating: horizontal speed of the lowest contact point (world height),
    /// frame to frame while the same point stays the lowest, m/s. It reads no contact label,
    /// so a stream that labels few or many frames in contact is scored as the data is.
    pub support_skating_mps: f64,
    /// Root travel: the root joint's horizontal displacement over `SLIDE_SPAN` frames / their
    /// duration, mean over spans, m/s. A stream that travels more moves its feet more, planted
    /// or not, so the skating figures are read beside it.
    pub root_speed_mps: f64,
    pub contact_fraction: f64,
    pub accel_mean: f64,
    pub accel_max: f64,
    pub jerk_mean: f64,
    pub jerk_max: f64,
    /// Lowest world height of the root joint (the hip) over all frames, m.
    pub root_height_min: f64,
    /// The root joint's world height per frame, m (not serialised: one entry per frame).
    #[serde(skip)]
    pub root_heights: Vec<f64>,
}

/// Length of `d`'s horizontal (x, z) part.
pub fn horizontal(d: Vec3) -> f64 {
    (d.x * d.x + d.z * d.z).sqrt()
}

/// World joint and contact positions per frame of a decoded motion.
pub fn world_positions(skel: &Skeleton, m: &tedi_motion::Motion) -> (Vec<Vec<Vec3>>, Vec<Vec<Vec3>>) {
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

/// Mean over root-space joint coordinates of their variance within a 50-frame window, per
/// window start (stride 10), m^2: the paper's collapse test (Fig. 6).
pub fn running_variance(skel: &Skeleton, decoded: &Decoded) -> Vec<f64> {
    let l = features::layout(skel);
    let c = l.channels();
    let re = &decoded.reencoded;
    let n = re.len() / c;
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
    running
}

/// The lowest 500-frame block of running variance after frame 500 over the data's mean
/// (`Score::min_500_block_ratio_to_data` alone, for many rollouts).
pub fn lowest_block_ratio(skel: &Skeleton, raw: &[f32], reference: &Reference, fps: f64) -> f64 {
    let running = running_variance(skel, &Decoded::new(skel, raw, fps));
    lowest_block(&running, 1) / reference.data.mean_running_variance.max(1e-12)
}

/// Metrics of raw features `raw` (contact labels are read from them) and their decoding.
pub fn motion_stats(skel: &Skeleton, raw: &[f32], decoded: &Decoded, fps: f64) -> MotionStats {
    let l = features::layout(skel);
    let c = l.channels();
    let n = raw.len() / c;
    let (world, contact_pts) = world_positions(skel, &decoded.motion);
    let running = running_variance(skel, decoded);
    let planted = features::contact_flags(l, raw);
    let skating = |pts: &[Vec<Vec3>]| {
        let (mut skate, mut in_contact, mut samples) = (0.0, 0usize, 0usize);
        for t in 1..n {
            for k in 0..l.contacts {
                samples += 1;
                if planted[t][k] {
                    let d = pts[t][k] - pts[t - 1][k];
                    skate += horizontal(d) * fps;
                    in_contact += 1;
                }
            }
        }
        (skate / in_contact.max(1) as f64, in_contact as f64 / samples.max(1) as f64)
    };
    let (skating_mps, contact_fraction) = skating(&contact_pts);
    let (mut slide, mut spans) = (0.0, 0usize);
    for t in SLIDE_SPAN..n {
        for k in 0..l.contacts {
            if (t - SLIDE_SPAN..=t).all(|u| planted[u][k]) {
                let d = contact_pts[t][k] - contact_pts[t - SLIDE_SPAN][k];
                slide += horizontal(d) * fps / SLIDE_SPAN as f64;
                spans += 1;
            }
        }
    }
    let support_skating_mps = support_skating(&contact_pts, fps);
    let root_speed_mps = (SLIDE_SPAN..n)
        .filter_map(|t| Some(horizontal(*world[t].first()? - *world[t - SLIDE_SPAN].first()?)))
        .sum::<f64>()
        * fps
        / SLIDE_SPAN as f64
        / n.saturating_sub(SLIDE_SPAN).max(1) as f64;
    let mut locked = decoded.motion.clone();
    footlock::lock_root(skel, &mut locked, &planted, footlock::DEFAULT_MAX_SLIDE_MPS);
    let (skating_locked_mps, _) = skating(&world_positions(skel, &locked).1);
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
    let root_heights: Vec<f64> = world.iter().map(|joints| joints.first().map_or(0.0, |p| p.y)).collect();
    MotionStats {
        root_height_min: root_heights.iter().copied().fold(f64::INFINITY, f64::min),
        root_heights,
        frames: n,
        mean_running_variance: mean_rv,
        running_variance: running,
        skating_mps,
        skating_locked_mps,
        slide_mps: slide / spans.max(1) as f64,
        support_skating_mps,
        root_speed_mps,
        contact_fraction,
        accel_mean: am / na.max(1) as f64,
        accel_max: ax,
        jerk_mean: jm / nj.max(1) as f64,
        jerk_max: jx,
    }
}

/// `MotionStats::support_skating_mps` of contact-point positions per frame.
fn support_skating(contact_pts: &[Vec<Vec3>], fps: f64) -> f64 {
    let lowest = |pts: &[Vec3]| pts.iter().enumerate().min_by(|a, b| a.1.y.total_cmp(&b.1.y)).map(|(k, _)| k);
    let (mut speed, mut pairs) = (0.0, 0usize);
    for t in 1..contact_pts.len() {
        let (before, now) = (&contact_pts[t - 1], &contact_pts[t]);
        // A change of supporting point is a step, not a slide: only same-point pairs count.
        if let (Some(k), Some(k0)) = (lowest(now), lowest(before)) {
            if k == k0 {
                let d = now[k] - before[k];
                speed += horizontal(d) * fps;
                pairs += 1;
            }
        }
    }
    speed / pairs.max(1) as f64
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

/// Per-frame jerk magnitude, mean over joints (m/s^3), from the stencil over frames
/// t-1..t+2; entry t exists for t in 1..n-2 and is stored at index t - 1.
pub fn frame_jerk(skel: &Skeleton, decoded: &Decoded, fps: f64) -> Vec<f64> {
    let (world, _) = world_positions(skel, &decoded.motion);
    let n = world.len();
    (1..n.saturating_sub(2))
        .map(|t| {
            let j = world[t].len().max(1) as f64;
            world[t]
                .iter()
                .enumerate()
                .map(|(k, _)| {
                    (world[t + 2][k] - world[t + 1][k].scale(3.0) + world[t][k].scale(3.0) - world[t - 1][k]).length()
                })
                .sum::<f64>()
                * fps
                * fps
                * fps
                / j
        })
        .collect()
}

/// Several clips' statistics pooled, weighted by frames.
pub fn pooled(stats: &[(MotionStats, usize)]) -> MotionStats {
    let total: usize = stats.iter().map(|s| s.1).sum::<usize>().max(1);
    let w = |f: &dyn Fn(&MotionStats) -> f64| stats.iter().map(|(s, n)| f(s) * *n as f64).sum::<f64>() / total as f64;
    MotionStats {
        frames: total,
        running_variance: stats.iter().flat_map(|s| s.0.running_variance.clone()).collect(),
        mean_running_variance: w(&|s| s.mean_running_variance),
        skating_mps: w(&|s| s.skating_mps),
        skating_locked_mps: w(&|s| s.skating_locked_mps),
        slide_mps: w(&|s| s.slide_mps),
        support_skating_mps: w(&|s| s.support_skating_mps),
        root_speed_mps: w(&|s| s.root_speed_mps),
        contact_fraction: w(&|s| s.contact_fraction),
        accel_mean: w(&|s| s.accel_mean),
        accel_max: stats.iter().map(|s| s.0.accel_max).fold(0.0, f64::max),
        jerk_mean: w(&|s| s.jerk_mean),
        jerk_max: stats.iter().map(|s| s.0.jerk_max).fold(0.0, f64::max),
        root_height_min: stats.iter().map(|s| s.0.root_height_min).fold(f64::INFINITY, f64::min),
        root_heights: stats.iter().flat_map(|s| s.0.root_heights.clone()).collect(),
    }
}

/// The lowest mean over 500-frame blocks (50 windows at stride 10), skipping the first
/// `skip` blocks.
fn lowest_block(running: &[f64], skip: usize) -> f64 {
    running
        .chunks(50)
        .skip(skip)
        .filter(|b| b.len() == 50)
        .map(|b| b.iter().sum::<f64>() / 50.0)
        .fold(f64::INFINITY, f64::min)
}

/// The validation data as the reference every generated motion is scored against.
pub struct Reference {
    pub data: MotionStats,
    pub windows: Vec<Vec<f64>>,
    /// The data's own lowest 500-frame block and lowest window (5 clips pooled, so blocks
    /// span clip ends).
    pub block_min: f64,
    pub min: f64,
    /// Training-split windows against the validation windows.
    pub frechet_train_val: f64,
    pub clips: usize,
}

impl Reference {
    pub fn new(ds: &Dataset, skel: &Skeleton, fps: f64) -> Reference {
        let val: Vec<_> = ds.header.clips.iter().filter(|c| c.split == Split::Val).collect();
        let decoded: Vec<Decoded> = val.iter().map(|c| Decoded::new(skel, ds.clip_features(c), fps)).collect();
        let stats: Vec<(MotionStats, usize)> = val
            .iter()
            .zip(&decoded)
            .map(|(c, d)| (motion_stats(skel, ds.clip_features(c), d, fps), c.frames))
            .collect();
        let data = pooled(&stats);
        let windows: Vec<Vec<f64>> = decoded.iter().flat_map(|d| window_features(skel, d, fps)).collect();
        let train_windows: Vec<Vec<f64>> = ds
            .header
            .clips
            .iter()
            .filter(|c| c.split == Split::Train)
            .flat_map(|c| window_features(skel, &Decoded::new(skel, ds.clip_features(c), fps), fps))
            .collect();
        Reference {
            block_min: lowest_block(&data.running_variance, 0),
            min: data.running_variance.iter().copied().fold(f64::INFINITY, f64::min),
            frechet_train_val: frechet(&train_windows, &windows),
            clips: val.len(),
            windows,
            data,
        }
    }
}

/// Every metric of one long rollout (raw features) against the reference.
#[derive(Clone, Debug, Serialize)]
pub struct Score {
    pub stats: MotionStats,
    pub min_running_variance_after_500: f64,
    pub min_ratio_to_data: f64,
    /// Paper Fig. 6 form: running variance averaged over 500-frame blocks, the lowest block
    /// after frame 500, over the data's mean.
    pub min_500_block_ratio_to_data: f64,
    pub skating_ratio_to_data: f64,
    pub skating_locked_ratio_to_data: f64,
    /// `MotionStats::support_skating_mps` over the data's.
    pub support_skating_ratio_to_data: f64,
    /// Share of frames whose root joint (hip) is lower than the data's lowest: a stream that
    /// drops the hip to the floor can skate less without moving like the data.
    pub root_below_data_fraction: f64,
    pub diversity_m: f64,
    pub frechet: f64,
    pub frames_per_second: f64,
}

/// Share of `heights` strictly below `floor`.
pub fn below_fraction(heights: &[f64], floor: f64) -> f64 {
    heights.iter().filter(|&&h| h < floor).count() as f64 / heights.len().max(1) as f64
}

/// Scores `raw` (with its decoding `decoded`); `diversity_rollouts` are 400-frame rollouts
/// from one primer (frames 300-400 are compared).
pub fn score(
    skel: &Skeleton,
    raw: &[f32],
    decoded: &Decoded,
    diversity_rollouts: &[Vec<f32>],
    reference: &Reference,
    fps: f64,
    frames_per_second: f64,
) -> Score {
    let stats = motion_stats(skel, raw, decoded, fps);
    // Windows start every 10 frames: index 50 is frame 500.
    let min_after = stats.running_variance.iter().skip(50).copied().fold(f64::INFINITY, f64::min);
    let data_mean = reference.data.mean_running_variance.max(1e-12);
    Score {
        min_running_variance_after_500: min_after,
        min_ratio_to_data: min_after / data_mean,
        min_500_block_ratio_to_data: lowest_block(&stats.running_variance, 1) / data_mean,
        skating_ratio_to_data: stats.skating_mps / reference.data.skating_mps.max(1e-12),
        skating_locked_ratio_to_data: stats.skating_locked_mps / reference.data.skating_mps.max(1e-12),
        support_skating_ratio_to_data: stats.support_skating_mps / reference.data.support_skating_mps.max(1e-12),
        root_below_data_fraction: below_fraction(&stats.root_heights, reference.data.root_height_min),
        diversity_m: diversity(skel, diversity_rollouts, 300, 400),
        frechet: frechet(&window_features(skel, decoded, fps), &reference.windows),
        frames_per_second,
        stats,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The committed salsa fixture: skeleton, raw features, channels per frame.
    fn salsa_fixture() -> (Skeleton, Vec<f32>, usize) {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh");
        let clip = tedi_motion::load_clip(std::path::Path::new(path)).unwrap();
        let (raw, _) = features::encode(&clip.skeleton, &clip.motion);
        let c = features::layout(&clip.skeleton).channels();
        (clip.skeleton, raw, c)
    }

    /// `motion_stats` of raw features at the fixture's 30 fps.
    fn fixture_stats(skel: &Skeleton, raw: &[f32]) -> MotionStats {
        motion_stats(skel, raw, &Decoded::new(skel, raw, 30.0), 30.0)
    }

    #[test]
    fn sustained_slide_measures_drift_and_ignores_jitter() {
        let (skel, raw, c) = salsa_fixture();
        let stats = |raw: &[f32]| fixture_stats(&skel, raw);
        let base = stats(&raw);
        // 1 cm per frame along the heading's x: every planted point drifts at 0.3 m/s
        // (measured: slide 0.062 -> 0.314 m/s; jitter below: skating 0.126 -> 0.311, slide 0.086).
        let mut drift = raw.clone();
        for row in drift.chunks_exact_mut(c) {
            row[1] += 0.01;
        }
        // +-1 cm on alternate frames: as fast frame to frame, but no displacement over 5 frames
        // beyond one frame's worth.
        let mut jitter = raw.clone();
        for (t, row) in jitter.chunks_exact_mut(c).enumerate() {
            row[1] += if t % 2 == 0 { 0.01 } else { -0.01 };
        }
        let (d, j) = (stats(&drift), stats(&jitter));
        println!(
            "skating / slide m/s: data {:.3} / {:.3}, drift {:.3} / {:.3}, jitter {:.3} / {:.3}",
            base.skating_mps, base.slide_mps, d.skating_mps, d.slide_mps, j.skating_mps, j.slide_mps
        );
        assert!(base.slide_mps < base.skating_mps, "a planted foot's jitter averages out over a span");
        assert!(d.slide_mps > base.slide_mps + 0.2, "drift shows in the slide");
        assert!(j.skating_mps > base.skating_mps + 0.15, "jitter shows in the frame-to-frame skating");
        assert!(j.slide_mps < base.slide_mps + 0.1, "but hardly in the slide");
    }

    #[test]
    fn support_point_skating_reads_no_label_and_sees_drift() {
        let (skel, raw, c) = salsa_fixture();
        let l = features::layout(&skel);
        let stats = |raw: &[f32]| fixture_stats(&skel, raw);
        let base = stats(&raw);
        // Every label flipped: the label-based figure changes, the support-point one cannot.
        let mut relabelled = raw.clone();
        for row in relabelled.chunks_exact_mut(c) {
            for k in 0..l.contacts {
                row[l.contact_labels() + k] = 1.0 - row[l.contact_labels() + k];
            }
        }
        let r = stats(&relabelled);
        assert_ne!(r.skating_mps, base.skating_mps);
        assert_eq!(r.support_skating_mps, base.support_skating_mps);
        // The root drifting 1 cm per frame (0.3 m/s) moves whatever point supports the body.
        let mut drift = raw.clone();
        for row in drift.chunks_exact_mut(c) {
            row[1] += 0.01;
        }
        let d = stats(&drift);
        println!("support-point skating m/s: data {:.3}, drift {:.3}", base.support_skating_mps, d.support_skating_mps);
        assert!(
            base.support_skating_mps < 0.3,
            "a dancer's supporting foot mostly stands: {}",
            base.support_skating_mps
        );
        assert!(d.support_skating_mps > base.support_skating_mps + 0.15, "drift shows: {}", d.support_skating_mps);
    }

    #[test]
    fn root_travel_is_zero_for_a_still_root_and_the_speed_of_a_straight_walk() {
        let (skel, raw, c) = salsa_fixture();
        let stats = |raw: &[f32]| fixture_stats(&skel, raw);
        // A root that neither turns nor moves, then one that walks 1 cm per frame (0.3 m/s).
        let mut still = raw.clone();
        for row in still.chunks_exact_mut(c) {
            row[..3].fill(0.0);
        }
        assert!(stats(&still).root_speed_mps < 1e-6);
        let mut straight = still.clone();
        for row in straight.chunks_exact_mut(c) {
            row[1] = 0.01;
        }
        let travel = stats(&straight).root_speed_mps;
        println!("root travel m/s: data {:.3}, straight {travel:.4}", stats(&raw).root_speed_mps);
        assert!((travel - 0.3).abs() < 1e-3, "{travel}");
    }

    #[test]
    fn hip_height_follows_the_root_channel_and_counts_frames_below_a_floor() {
        let (skel, raw, c) = salsa_fixture();
        let stats = |raw: &[f32]| fixture_stats(&skel, raw);
        let base = stats(&raw);
        assert!(
            base.root_height_min > 0.5 && base.root_height_min < 1.2,
            "a standing dancer's hip: {}",
            base.root_height_min
        );
        assert_eq!(base.root_heights.len(), raw.len() / c);
        assert_eq!(below_fraction(&base.root_heights, base.root_height_min), 0.0);
        // Sink the hip by 40 cm in the second half: the minimum follows, and about half the
        // frames are below the original minimum.
        let mut sunk = raw.clone();
        let n = raw.len() / c;
        for row in sunk.chunks_exact_mut(c).skip(n / 2) {
            row[3] -= 0.4;
        }
        let s = stats(&sunk);
        let lowest = |h: &[f64]| h.iter().copied().fold(f64::INFINITY, f64::min);
        let expected = lowest(&base.root_heights[..n / 2]).min(lowest(&base.root_heights[n / 2..]) - 0.4);
        assert!((s.root_height_min - expected).abs() < 1e-4, "{} vs {expected}", s.root_height_min);
        let frac = below_fraction(&s.root_heights, base.root_height_min);
        assert!((frac - 0.5).abs() < 0.05, "share below the floor: {frac}");
    }

    #[test]
    fn frechet_of_identical_sets_is_zero_and_grows_with_shift() {
        let a: Vec<Vec<f64>> =
            (0..200).map(|i| vec![(i as f64 * 0.37).sin(), (i as f64 * 0.11).cos(), i as f64 % 7.0]).collect();
        assert!(frechet(&a, &a).abs() < 1e-9);
        let b: Vec<Vec<f64>> = a.iter().map(|r| r.iter().map(|v| v + 1.0).collect()).collect();
        assert!((frechet(&a, &b) - 3.0).abs() < 1e-6);
    }
}
