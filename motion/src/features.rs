//! Per-frame TEDi features (paper §3.1) from a [`Motion`] and back, normalisation statistics,
//! and left/right mirroring as a signed channel permutation.
//!
//! Conventions (see `tedi_core::layout` for the channel table):
//! - heading angle `theta_t` = yaw of the root's forward axis ([`Skeleton::forward_local`]);
//!   `Ry(theta)` maps +z onto the facing direction;
//! - velocities are backward differences: frame t holds the change from t-1 to t, expressed in
//!   frame t's heading frame; frame 0 repeats frame 1's values;
//! - decoding integrates `theta_t = theta_{t-1} + w_t`, then `p_t = p_{t-1} + Ry(theta_t) d_t`,
//!   from an initial heading and ground position (zero for generated motion).

use crate::math::{wrap_angle, Mat3, Vec3};
use crate::skeleton::{Motion, Skeleton};
use serde::{Deserialize, Serialize};
use tedi_core::{ChannelKind, FeatureLayout};

/// Foot speed below which a contact point counts as planted, in m/s (paper §3.1 labels).
///
/// Tuned on cmu-dance (the default model's data) with `tedi-weights contact-stats`: against a
/// height proxy ("within 5 cm of that point's floor level"), 0.5 m/s is the largest threshold
/// whose labels stay at least 95% precise (0.951, recall 0.74). Speeds have no clear valley to
/// split at (a peak at rest and a long tail), so precision decides: a false contact makes the
/// contact loss pin a foot that should move. Bandai: precision 0.99, recall 0.81 at 0.5 m/s.
pub const CONTACT_SPEED_THRESHOLD: f64 = 0.5;

pub fn layout(skel: &Skeleton) -> FeatureLayout {
    FeatureLayout::new(skel.num_joints(), skel.contacts.len())
}

/// Where a clip starts in the world, needed to put decoded motion back in place.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RootStart {
    pub heading: f64,
    pub x: f64,
    pub z: f64,
}

fn heading_of(skel: &Skeleton, root_rot: &Mat3) -> f64 {
    let f = root_rot.mul_vec(Vec3::from_array(skel.forward_local));
    f.x.atan2(f.z)
}

/// Features of every frame, frame-major (`frames * layout.channels()`), and the clip's start.
pub fn encode(skel: &Skeleton, motion: &Motion) -> (Vec<f32>, RootStart) {
    let l = layout(skel);
    let n = motion.num_frames();
    let nj = skel.num_joints();
    let c = l.channels();
    let mut out = vec![0f32; n * c];
    let poses: Vec<_> = (0..n).map(|f| skel.forward_kinematics(motion, f)).collect();
    let contacts: Vec<Vec<Vec3>> = poses.iter().map(|p| skel.contact_positions(p)).collect();
    let headings: Vec<f64> = poses.iter().map(|p| heading_of(skel, &p.rotations[0])).collect();
    // Source frame for backward differences: frame 0 borrows frame 1's.
    let diff_frame = |t: usize| if t == 0 { 1.min(n - 1) } else { t };
    for t in 0..n {
        let row = &mut out[t * c..(t + 1) * c];
        let inv = Mat3::rot_y(-headings[t]);
        let root = motion.root_pos[t];
        let ground = Vec3::new(root.x, 0.0, root.z);
        let d = diff_frame(t);
        // Differences are expressed in the heading frame of their frame `d`.
        let inv_d = Mat3::rot_y(-headings[d]);
        let (w, disp) = if d == 0 {
            (0.0, Vec3::ZERO)
        } else {
            (wrap_angle(headings[d] - headings[d - 1]), inv_d.mul_vec(motion.root_pos[d] - motion.root_pos[d - 1]))
        };
        row[0] = w as f32;
        row[1] = disp.x as f32;
        row[2] = disp.z as f32;
        row[3] = root.y as f32;
        let pose = &poses[t];
        for j in 0..nj {
            let p = inv.mul_vec(pose.positions[j] - ground);
            let v = if d == 0 { Vec3::ZERO } else { inv_d.mul_vec(poses[d].positions[j] - poses[d - 1].positions[j]) };
            for k in 0..3 {
                row[l.positions() + 3 * j + k] = p.to_array()[k] as f32;
                row[l.velocities() + 3 * j + k] = v.to_array()[k] as f32;
            }
            let r = if j == 0 { inv * motion.frame_rotations(t)[0] } else { motion.frame_rotations(t)[j] };
            for (k, v) in r.to_6d().iter().enumerate() {
                row[l.rotations() + 6 * j + k] = *v as f32;
            }
        }
        for (k, _) in skel.contacts.iter().enumerate() {
            let speed = if d == 0 { 0.0 } else { contacts[d][k].distance(contacts[d - 1][k]) * motion.fps };
            row[l.contact_labels() + k] = if speed < CONTACT_SPEED_THRESHOLD { 1.0 } else { 0.0 };
        }
    }
    let start = match n {
        0 => RootStart::default(),
        _ => RootStart { heading: headings[0], x: motion.root_pos[0].x, z: motion.root_pos[0].z },
    };
    (out, start)
}

/// Motion from features (rotations and root channels; positions and velocities are the
/// network's auxiliary outputs and are not needed to pose the skeleton).
pub fn decode(skel: &Skeleton, features: &[f32], fps: f64, start: RootStart) -> Motion {
    let l = layout(skel);
    let c = l.channels();
    let n = features.len() / c;
    let nj = skel.num_joints();
    let mut root_pos = Vec::with_capacity(n);
    let mut rotations = Vec::with_capacity(n * nj);
    let mut heading = start.heading;
    let (mut x, mut z) = (start.x, start.z);
    let mut six = [0f64; 6];
    for t in 0..n {
        let row = &features[t * c..(t + 1) * c];
        if t > 0 {
            heading += row[0] as f64;
            let step = Mat3::rot_y(heading).mul_vec(Vec3::new(row[1] as f64, 0.0, row[2] as f64));
            x += step.x;
            z += step.z;
        }
        root_pos.push(Vec3::new(x, row[3] as f64, z));
        for j in 0..nj {
            for (k, s) in six.iter_mut().enumerate() {
                *s = row[l.rotations() + 6 * j + k] as f64;
            }
            let r = Mat3::from_6d(&six);
            rotations.push(if j == 0 { Mat3::rot_y(heading) * r } else { r });
        }
    }
    Motion { fps, root_pos, rotations }
}

/// Contact labels of raw (denormalised) features, per frame and contact point: planted when
/// the label is above 0.5.
pub fn contact_flags(layout: FeatureLayout, features: &[f32]) -> Vec<Vec<bool>> {
    features
        .chunks_exact(layout.channels())
        .map(|row| (0..layout.contacts).map(|k| row[layout.contact_labels() + k] > 0.5).collect())
        .collect()
}

/// Mirroring in feature space: `mirrored[c] = sign[c] * features[source[c]]`. Equal to
/// encoding the mirrored motion (`skeleton::mirror`), so training can augment on the fly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeatureMirror {
    pub source: Vec<usize>,
    pub sign: Vec<f32>,
}

impl FeatureMirror {
    pub fn new(skel: &Skeleton) -> FeatureMirror {
        let l = layout(skel);
        let mut source: Vec<usize> = (0..l.channels()).collect();
        let mut sign = vec![1f32; l.channels()];
        let wm = crate::skeleton::WORLD_MIRROR;
        // Heading angle flips; x displacement flips.
        sign[0] = -1.0;
        sign[1] = wm[0] as f32;
        sign[2] = wm[2] as f32;
        for j in 0..skel.num_joints() {
            let p = skel.mirror_pair[j];
            for k in 0..3 {
                for base in [l.positions(), l.velocities()] {
                    source[base + 3 * j + k] = base + 3 * p + k;
                    sign[base + 3 * j + k] = wm[k] as f32;
                }
            }
            // R' = S_left * R_p * S_j: entry (r, col) of R' is s_left[r] * s_j[col] * R_p(r, col);
            // the 6D vector holds columns 0 and 1.
            let s_left = skel.joints[j].parent.map_or(wm, |q| skel.mirror_signs[q]);
            let s_j = skel.mirror_signs[j];
            for col in 0..2 {
                for r in 0..3 {
                    let k = 3 * col + r;
                    source[l.rotations() + 6 * j + k] = l.rotations() + 6 * p + k;
                    sign[l.rotations() + 6 * j + k] = (s_left[r] * s_j[col]) as f32;
                }
            }
        }
        for (k, &p) in skel.contact_pair.iter().enumerate() {
            source[l.contact_labels() + k] = l.contact_labels() + p;
        }
        FeatureMirror { source, sign }
    }

    pub fn apply(&self, features: &[f32]) -> Vec<f32> {
        let c = self.source.len();
        let mut out = vec![0f32; features.len()];
        for (row_out, row_in) in out.chunks_mut(c).zip(features.chunks(c)) {
            for (k, o) in row_out.iter_mut().enumerate() {
                *o = self.sign[k] * row_in[self.source[k]];
            }
        }
        out
    }
}

/// Per-channel normalisation `x_norm = (x - mean) / std`.
///
/// Rules, by channel kind:
/// - root, positions, velocities: per-channel mean and standard deviation from the training
///   split, with a floor on the deviation (`STD_FLOOR`) so constant channels (the root's own
///   root-space x and z are identically zero) map to zero instead of dividing by zero;
/// - 6D rotations: per-channel mean, but one deviation per joint, pooled over its six
///   channels. Scaling each component separately would magnify the components that hardly vary
///   (the twist entries of a hinge-like knee), so diffusion noise of unit size would become a
///   huge rotation error on exactly those; a shared scale keeps the normalised 6D vector a
///   uniformly scaled copy of the geometric one;
/// - contact labels: fixed mean 0.5 and deviation 0.5, mapping {0, 1} to {-1, +1} whatever the
///   contact frequency: symmetric around the diffusion prior's mean, unit magnitude, and the
///   decision threshold stays at 0.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// Smallest deviation allowed per channel kind, in that kind's units.
pub fn std_floor(kind: ChannelKind) -> f64 {
    match kind {
        ChannelKind::RootAngularVelocity => 1e-4,
        ChannelKind::RootDisplacement => 1e-4,
        ChannelKind::RootHeight => 1e-3,
        ChannelKind::Position => 1e-3,
        ChannelKind::Velocity => 1e-4,
        ChannelKind::Rotation6d => 1e-3,
        ChannelKind::Contact => 0.5,
    }
}

impl Normalization {
    /// Statistics over `frames` (rows of `layout.channels()`), accumulated in f64.
    pub fn from_frames<'a>(layout: FeatureLayout, frames: impl Iterator<Item = &'a [f32]>) -> Normalization {
        let c = layout.channels();
        let mut sum = vec![0f64; c];
        let mut sq = vec![0f64; c];
        let mut n = 0f64;
        for row in frames {
            for k in 0..c {
                let v = row[k] as f64;
                sum[k] += v;
                sq[k] += v * v;
            }
            n += 1.0;
        }
        let n = n.max(1.0);
        let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
        let var: Vec<f64> = (0..c).map(|k| (sq[k] / n - mean[k] * mean[k]).max(0.0)).collect();
        let mut std: Vec<f64> = var.iter().map(|v| v.sqrt()).collect();
        for j in 0..layout.joints {
            let b = layout.rotations() + 6 * j;
            let pooled = (var[b..b + 6].iter().sum::<f64>() / 6.0).sqrt();
            std[b..b + 6].fill(pooled);
        }
        let mut mean_out: Vec<f32> = mean.iter().map(|&m| m as f32).collect();
        let mut std_out = vec![0f32; c];
        for k in 0..c {
            let kind = layout.kind(k).unwrap_or(ChannelKind::Position);
            std_out[k] = std[k].max(std_floor(kind)) as f32;
            if kind == ChannelKind::Contact {
                mean_out[k] = 0.5;
                std_out[k] = 0.5;
            }
        }
        Normalization { mean: mean_out, std: std_out }
    }

    pub fn normalize(&self, features: &mut [f32]) {
        let c = self.mean.len();
        for row in features.chunks_mut(c) {
            for (k, v) in row.iter_mut().enumerate() {
                *v = (*v - self.mean[k]) / self.std[k];
            }
        }
    }

    pub fn denormalize(&self, features: &mut [f32]) {
        let c = self.mean.len();
        for row in features.chunks_mut(c) {
            for (k, v) in row.iter_mut().enumerate() {
                *v = *v * self.std[k] + self.mean[k];
            }
        }
    }
}

/// Human-readable channel names, e.g. `pos.lShldr.x`, `rot6d.hip.3`, `contact.left_toe`.
pub fn channel_names(skel: &Skeleton) -> Vec<String> {
    let mut names =
        vec!["root.ang_vel_y".to_string(), "root.disp_x".into(), "root.disp_z".into(), "root.height".into()];
    for prefix in ["pos", "vel"] {
        for j in &skel.joints {
            for a in ["x", "y", "z"] {
                names.push(format!("{prefix}.{}.{a}", j.name));
            }
        }
    }
    for j in &skel.joints {
        for k in 0..6 {
            names.push(format!("rot6d.{}.{k}", j.name));
        }
    }
    for c in &skel.contacts {
        names.push(format!("contact.{}", c.name));
    }
    names
}
