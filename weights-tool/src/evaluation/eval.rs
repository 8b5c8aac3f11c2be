//! Quality metrics of streamed motion against data (issue: collapse, skating, smoothness,
//! diversity, Fréchet distance). All figures are computed on decoded motion, the same way for
//! generated and for validation clips.

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use serde::Serialize;
use tedi_motion::dataset::{Dataset, Split};
use tedi_motion::features::{self, RootStart};
use tedi_motion::footlock;
use tedi_motion::math::{Mat3, Vec3};
use tedi_motion::Skeleton;

/// Frames of the running-variance window (paper Fig. 6 uses the variance over time).
pub const VARIANCE_WINDOW: usize = 50;
/// Frames of the sustained-slide span (`MotionStats::slide_mps`).
pub const SLIDE_SPAN: usize = 5;
/// Frames per window of the Fréchet features.
pub const FD_WINDOW: usize = 32;
/// Frames of a root-path span (`MotionStats::path_straightness`): 2 s.
pub const PATH_SPAN: usize = 60;
/// Path length a span must have for its straightness to count (standing still has none), m.
pub const PATH_MIN_M: f64 = 0.2;
/// A joint whose 95th-percentile angle from its mean rotation is below this in the data
/// (degrees) is left out of the joint-angle range line.
pub const MIN_ANGLE_RANGE_DEG: f64 = 2.0;
/// Joints whose world height is the amplitude line (the model skeleton's wrists).
pub const WRIST_JOINTS: [&str; 2] = ["rHand", "lHand"];

/// The `q`-quantile (0..=1) of `v` by nearest rank; NaN for an empty slice.
pub fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut sorted = v.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted[((q * (sorted.len() - 1) as f64).round() as usize).min(sorted.len() - 1)]
}

/// `MotionStats::path_straightness` of the root's world positions.
pub fn path_straightness(root: &[Vec3]) -> f64 {
    let (mut sum, mut spans) = (0.0, 0usize);
    let mut start = 0;
    while start + PATH_SPAN < root.len() {
        let length: f64 = (start..start + PATH_SPAN)
            .step_by(SLIDE_SPAN)
            .map(|t| horizontal(root[(t + SLIDE_SPAN).min(start + PATH_SPAN)] - root[t]))
            .sum();
        if length >= PATH_MIN_M {
            sum += horizontal(root[start + PATH_SPAN] - root[start]) / length;
            spans += 1;
        }
        start += SLIDE_SPAN;
    }
    if spans == 0 {
        f64::NAN
    } else {
        sum / spans as f64
    }
}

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
    /// Depth: 5th percentile of the root joint's world height, m.
    pub hip_p5: f64,
    /// World heights of the wrist joints (`WRIST_JOINTS`), every frame, m (not serialised).
    #[serde(skip)]
    pub wrist_heights: Vec<f64>,
    /// Amplitude: 95th percentile of `wrist_heights`, m.
    pub wrist_p95: f64,
    /// Root path: net horizontal displacement over `PATH_SPAN` frames / the path length over
    /// them (sampled every `SLIDE_SPAN` frames), mean over spans that travel at least
    /// `PATH_MIN_M`; 1 is a straight line, a zigzag or a loop is lower.
    pub path_straightness: f64,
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
    let wrists: Vec<usize> = skel
        .joints
        .iter()
        .enumerate()
        .filter(|(_, j)| WRIST_JOINTS.contains(&j.name.as_str()))
        .map(|(i, _)| i)
        .collect();
    let wrist_heights: Vec<f64> =
        world.iter().flat_map(|joints| wrists.iter().filter_map(|&w| joints.get(w).map(|p| p.y))).collect();
    let root_path: Vec<Vec3> = world.iter().filter_map(|joints| joints.first().copied()).collect();
    MotionStats {
        hip_p5: percentile(&root_heights, 0.05),
        wrist_p95: percentile(&wrist_heights, 0.95),
        wrist_heights,
        path_straightness: path_straightness(&root_path),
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
    let root_heights: Vec<f64> = stats.iter().flat_map(|s| s.0.root_heights.iter().copied()).collect();
    let wrist_heights: Vec<f64> = stats.iter().flat_map(|s| s.0.wrist_heights.iter().copied()).collect();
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
        hip_p5: percentile(&root_heights, 0.05),
        root_heights,
        wrist_p95: percentile(&wrist_heights, 0.95),
        wrist_heights,
        // Clips too short or too still for a span give NaN and are left out.
        path_straightness: {
            let v: Vec<(f64, usize)> = stats
                .iter()
                .filter(|s| s.0.path_straightness.is_finite())
                .map(|s| (s.0.path_straightness, s.1))
                .collect();
            let n: usize = v.iter().map(|x| x.1).sum();
            if n == 0 {
                f64::NAN
            } else {
                v.iter().map(|(x, w)| x * *w as f64).sum::<f64>() / n as f64
            }
        },
    }
}

/// Per joint, the rotation that is the mean of `motions`' local rotations (the mean matrix's
/// 6D columns through Gram–Schmidt); [`joint_angles`] reads joints 1.., the root's rotation
/// holding the heading.
pub fn mean_rotations(motions: &[&tedi_motion::Motion]) -> Vec<Mat3> {
    let joints = motions.first().map_or(0, |m| m.num_joints());
    (0..joints)
        .map(|j| {
            let mut acc = [0.0; 6];
            for m in motions {
                for f in 0..m.num_frames() {
                    for (a, v) in acc.iter_mut().zip(m.rotations[f * joints + j].to_6d()) {
                        *a += v;
                    }
                }
            }
            Mat3::from_6d(&acc)
        })
        .collect()
}

/// Angle (degrees) of each frame's local rotation of joint `j` from `rest[j]`, per joint
/// 1..: the joint-angle range of the amplitude line is its 95th percentile.
pub fn joint_angles(motion: &tedi_motion::Motion, rest: &[Mat3]) -> Vec<Vec<f64>> {
    let joints = motion.num_joints();
    (1..joints.min(rest.len()))
        .map(|j| {
            (0..motion.num_frames())
                .map(|f| {
                    let d = rest[j].transpose() * motion.rotations[f * joints + j];
                    let cos = ((d.m[0][0] + d.m[1][1] + d.m[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0);
                    cos.acos().to_degrees()
                })
                .collect()
        })
        .collect()
}

/// Each row's Euclidean distance to its nearest row of `to`, every dimension divided by
/// `scale` (the training windows' spread, so each feature counts alike).
pub fn nearest_distances(rows: &[Vec<f64>], to: &[Vec<f64>], scale: &[f64]) -> Vec<f64> {
    rows.iter()
        .map(|r| {
            to.iter()
                .map(|t| r.iter().zip(t).zip(scale).map(|((a, b), s)| ((a - b) / s).powi(2)).sum::<f64>())
                .fold(f64::INFINITY, f64::min)
                .sqrt()
        })
        .collect()
}

/// Per-dimension standard deviation of feature rows (floored so a constant one divides by 1).
fn feature_scale(rows: &[Vec<f64>]) -> Vec<f64> {
    let d = rows.first().map_or(0, |r| r.len());
    let n = rows.len().max(1) as f64;
    (0..d)
        .map(|k| {
            let mean = rows.iter().map(|r| r[k]).sum::<f64>() / n;
            let sd = (rows.iter().map(|r| (r[k] - mean).powi(2)).sum::<f64>() / n).sqrt();
            if sd > 1e-9 {
                sd
            } else {
                1.0
            }
        })
        .collect()
}

/// The lowest mean over 500-frame blocks (50 windows at stride 10), skipping the first
/// `skip` blocks.
pub(crate) fn lowest_block(running: &[f64], skip: usize) -> f64 {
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
    /// The data's own spread between clips: `diversity` between the validation clips'
    /// middle `DIVERSITY_FRAMES` frames, m.
    pub diversity_between_clips: f64,
    /// Per joint 1.., the mean local rotation of the validation clips and the 95th
    /// percentile of each frame's angle from it (degrees).
    pub rest: Vec<Mat3>,
    pub angle_p95: Vec<f64>,
    /// Window features of the training clips and their mirror images (what training saw),
    /// their per-dimension spread, and the validation windows' median distance to the
    /// nearest of them: the novelty line's unit.
    pub train_windows: Vec<Vec<f64>>,
    pub window_scale: Vec<f64>,
    pub val_nearest_median: f64,
}

/// Frames compared by the diversity line (frames 300-400 of each rollout; the middle 100
/// frames of each validation clip for the data's own).
pub const DIVERSITY_FRAMES: usize = 100;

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
        let train: Vec<_> = ds.header.clips.iter().filter(|c| c.split == Split::Train).collect();
        let train_windows: Vec<Vec<f64>> = train
            .iter()
            .flat_map(|c| window_features(skel, &Decoded::new(skel, ds.clip_features(c), fps), fps))
            .collect();
        let frechet_train_val = frechet(&train_windows, &windows);
        let mut seen = train_windows;
        seen.extend(train.iter().flat_map(|c| {
            window_features(skel, &Decoded::new(skel, &ds.header.mirror.apply(ds.clip_features(c)), fps), fps)
        }));
        let window_scale = feature_scale(&seen);
        let val_nearest_median = percentile(&nearest_distances(&windows, &seen, &window_scale), 0.5);
        let c = features::layout(skel).channels();
        let middles: Vec<Vec<f32>> = val
            .iter()
            .filter(|clip| clip.frames >= DIVERSITY_FRAMES)
            .map(|clip| {
                let from = (clip.frames - DIVERSITY_FRAMES) / 2;
                ds.clip_features(clip)[from * c..(from + DIVERSITY_FRAMES) * c].to_vec()
            })
            .collect();
        let motions: Vec<&tedi_motion::Motion> = decoded.iter().map(|d| &d.motion).collect();
        let rest = mean_rotations(&motions);
        let angles: Vec<Vec<Vec<f64>>> = decoded.iter().map(|d| joint_angles(&d.motion, &rest)).collect();
        let angle_p95 = (0..angles.first().map_or(0, |a| a.len()))
            .map(|j| percentile(&angles.iter().flat_map(|a| a[j].clone()).collect::<Vec<_>>(), 0.95))
            .collect();
        Reference {
            block_min: lowest_block(&data.running_variance, 0),
            min: data.running_variance.iter().copied().fold(f64::INFINITY, f64::min),
            frechet_train_val,
            clips: val.len(),
            diversity_between_clips: diversity(skel, &middles, 0, DIVERSITY_FRAMES),
            rest,
            angle_p95,
            train_windows: seen,
            window_scale,
            val_nearest_median,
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
    /// Mean running variance over the data's.
    pub mean_variance_ratio_to_data: f64,
    /// Fréchet over the data's own (training against validation windows).
    pub frechet_ratio_to_data: f64,
    /// Diversity over the data's own spread between clips.
    pub diversity_ratio_to_data: f64,
    /// Per joint, the 95th-percentile angle from the data's mean rotation over the data's:
    /// mean over joints, the lowest and its joint.
    pub angle_range_ratio_mean: f64,
    pub angle_range_ratio_min: f64,
    pub angle_range_lowest_joint: String,
    pub jerk_ratio_to_data: f64,
    /// Median distance of each window to its nearest training window over the validation
    /// windows' own: below 1, the stream is nearer what training saw than unseen data are
    /// (copying); the raw median beside it.
    pub novelty_ratio_to_validation: f64,
    pub nearest_training_median: f64,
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
    let windows = window_features(skel, decoded, fps);
    let nearest = percentile(&nearest_distances(&windows, &reference.train_windows, &reference.window_scale), 0.5);
    let angles = joint_angles(&decoded.motion, &reference.rest);
    // Joints the data hardly turn (a range under `MIN_ANGLE_RANGE_DEG`) have no line.
    let ratios: Vec<(usize, f64)> = angles
        .iter()
        .zip(&reference.angle_p95)
        .enumerate()
        .filter(|(_, (_, &d))| d >= MIN_ANGLE_RANGE_DEG)
        .map(|(j, (a, d))| (j, percentile(a, 0.95) / d))
        .collect();
    let (lowest, lowest_ratio) =
        ratios.iter().fold((0, f64::INFINITY), |acc, &(j, r)| if r < acc.1 { (j, r) } else { acc });
    let diversity_m = diversity(skel, diversity_rollouts, 300, 300 + DIVERSITY_FRAMES);
    let frechet_value = frechet(&windows, &reference.windows);
    Score {
        mean_variance_ratio_to_data: stats.mean_running_variance / data_mean,
        frechet_ratio_to_data: frechet_value / reference.frechet_train_val.max(1e-12),
        // No figure where fewer than two validation clips are long enough to compare (NaN).
        diversity_ratio_to_data: if reference.diversity_between_clips > 0.0 {
            diversity_m / reference.diversity_between_clips
        } else {
            f64::NAN
        },
        angle_range_ratio_mean: ratios.iter().map(|r| r.1).sum::<f64>() / ratios.len().max(1) as f64,
        angle_range_ratio_min: lowest_ratio,
        // Joint 0 (the root) has no line: ratio k is joint k + 1.
        angle_range_lowest_joint: skel.joints.get(lowest + 1).map_or(String::new(), |j| j.name.clone()),
        jerk_ratio_to_data: stats.jerk_mean / reference.data.jerk_mean.max(1e-12),
        novelty_ratio_to_validation: nearest / reference.val_nearest_median.max(1e-12),
        nearest_training_median: nearest,
        min_running_variance_after_500: min_after,
        min_ratio_to_data: min_after / data_mean,
        min_500_block_ratio_to_data: lowest_block(&stats.running_variance, 1) / data_mean,
        skating_ratio_to_data: stats.skating_mps / reference.data.skating_mps.max(1e-12),
        skating_locked_ratio_to_data: stats.skating_locked_mps / reference.data.skating_mps.max(1e-12),
        support_skating_ratio_to_data: stats.support_skating_mps / reference.data.support_skating_mps.max(1e-12),
        root_below_data_fraction: below_fraction(&stats.root_heights, reference.data.root_height_min),
        diversity_m,
        frechet: frechet_value,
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
    fn depth_and_amplitude_percentiles_follow_the_hip_and_the_wrists() {
        let (skel, raw, c) = salsa_fixture();
        let base = fixture_stats(&skel, &raw);
        assert_eq!(base.wrist_heights.len(), 2 * raw.len() / c);
        assert_eq!(base.hip_p5, percentile(&base.root_heights, 0.05));
        assert!(base.wrist_p95 > base.hip_p5, "wrists {} over hip {}", base.wrist_p95, base.hip_p5);
        // The whole figure 25 cm lower: both percentiles move by exactly that.
        let mut low = raw.clone();
        for row in low.chunks_exact_mut(c) {
            row[3] -= 0.25;
        }
        let s = fixture_stats(&skel, &low);
        assert!((s.hip_p5 - (base.hip_p5 - 0.25)).abs() < 1e-4, "{} vs {}", s.hip_p5, base.hip_p5);
        assert!((s.wrist_p95 - (base.wrist_p95 - 0.25)).abs() < 1e-4, "{} vs {}", s.wrist_p95, base.wrist_p95);
        assert_eq!(percentile(&[3.0, 1.0, 2.0], 0.0), 1.0);
        assert_eq!(percentile(&[3.0, 1.0, 2.0], 1.0), 3.0);
        assert_eq!(percentile(&[3.0, 1.0, 2.0], 0.5), 2.0);
        assert!(percentile(&[], 0.5).is_nan());
    }

    #[test]
    fn root_path_straightness_is_one_on_a_line_lower_on_a_zigzag_and_absent_when_still() {
        let line: Vec<Vec3> = (0..300).map(|t| Vec3::new(0.02 * t as f64, 0.9, 0.0)).collect();
        assert!((path_straightness(&line) - 1.0).abs() < 1e-12);
        // Forward 2 cm a frame with a 20 cm side step every 10 frames.
        let zigzag: Vec<Vec3> =
            (0..300).map(|t| Vec3::new(0.02 * t as f64, 0.9, if (t / 10) % 2 == 0 { 0.0 } else { 0.2 })).collect();
        let z = path_straightness(&zigzag);
        assert!(z > 0.2 && z < 0.7, "zigzag straightness {z}");
        let still: Vec<Vec3> = (0..300).map(|t| Vec3::new(0.0001 * t as f64, 0.9, 0.0)).collect();
        assert!(path_straightness(&still).is_nan());
    }

    #[test]
    fn joint_angles_are_zero_at_the_mean_rotation_and_measure_a_turn() {
        let (skel, raw, _) = salsa_fixture();
        let d = Decoded::new(&skel, &raw, 30.0);
        let rest = mean_rotations(&[&d.motion]);
        assert_eq!(rest.len(), skel.joints.len());
        let angles = joint_angles(&d.motion, &rest);
        assert_eq!(angles.len(), skel.joints.len() - 1);
        // Every frame's own rotation as the rest: zero angle; a 30-degree turn about x: 30.
        let n = d.motion.num_joints();
        let own: Vec<Mat3> = (0..n).map(|j| d.motion.rotations[j]).collect();
        let first = joint_angles(&d.motion, &own);
        assert!(first.iter().all(|a| a[0].abs() < 1e-5), "{:?}", first.iter().map(|a| a[0]).collect::<Vec<_>>());
        let turned: Vec<Mat3> = own.iter().map(|r| *r * Mat3::axis_rotation(0, 30f64.to_radians())).collect();
        let t = joint_angles(&d.motion, &turned);
        assert!(t.iter().all(|a| (a[0] - 30.0).abs() < 1e-5));
    }

    #[test]
    fn nearest_window_distance_is_zero_for_a_copy_and_grows_away_from_it() {
        let (skel, raw, _) = salsa_fixture();
        let w = window_features(&skel, &Decoded::new(&skel, &raw, 30.0), 30.0);
        let scale = feature_scale(&w);
        assert!(nearest_distances(&w, &w, &scale).iter().all(|&d| d == 0.0));
        let moved: Vec<Vec<f64>> = w.iter().map(|r| r.iter().zip(&scale).map(|(x, s)| x + 0.5 * s).collect()).collect();
        let d = nearest_distances(&moved, &w, &scale);
        // Half a spread in each of the features: at most sqrt(n) / 2 from the same window.
        let bound = (w[0].len() as f64).sqrt() / 2.0;
        assert!(d.iter().all(|&x| x > 0.0 && x <= bound + 1e-9), "{d:?}");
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
