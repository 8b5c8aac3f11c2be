//! The training losses of paper §3.3.1 as tensor code: x0 reconstruction (eq. 1), forward
//! kinematics positions (eq. 4) and foot contact (eq. 5).
//!
//! Units: positions are compared in units of 10 cm and contact-point velocities in m/s, so the
//! three terms have comparable magnitudes with weights near 1.

use crate::config::{ContactLabels, ErrorNorm};
use burn::prelude::*;
use tedi_core::layout::ROOT_CHANNELS;
use tedi_core::FeatureLayout;
use tedi_motion::Skeleton;

/// What the losses need of the skeleton and the normalisation, as tensors.
#[derive(Clone, Debug)]
pub struct LossContext {
    pub layout: FeatureLayout,
    pub parents: Vec<Option<usize>>,
    pub offsets: Vec<[f32; 3]>,
    /// (joint, offset in the joint's frame) of each contact point.
    pub contacts: Vec<(usize, [f32; 3])>,
    pub fps: f32,
    /// [C] normalisation statistics.
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl LossContext {
    pub fn new(skel: &Skeleton, mean: &[f32], std: &[f32], fps: f64) -> LossContext {
        let f3 = |a: [f64; 3]| [a[0] as f32, a[1] as f32, a[2] as f32];
        LossContext {
            layout: tedi_motion::features::layout(skel),
            parents: skel.joints.iter().map(|j| j.parent).collect(),
            offsets: skel.joints.iter().map(|j| f3(j.offset)).collect(),
            contacts: skel.contacts.iter().map(|c| (c.joint, f3(c.offset))).collect(),
            fps: fps as f32,
            mean: mean.to_vec(),
            std: std.to_vec(),
        }
    }
}

/// A rotation as its three columns, each [N, 3].
#[derive(Clone)]
struct Rot {
    c: [Tensor<2>; 3],
}

impl Rot {
    /// `R v` for a batch of vectors v [N, 3].
    fn apply(&self, v: Tensor<2>) -> Tensor<2> {
        let x = v.clone().narrow(1, 0, 1);
        let y = v.clone().narrow(1, 1, 1);
        let z = v.narrow(1, 2, 1);
        self.c[0].clone() * x + self.c[1].clone() * y + self.c[2].clone() * z
    }

    /// `R o` for one constant offset.
    fn apply_const(&self, o: [f32; 3]) -> Tensor<2> {
        self.c[0].clone().mul_scalar(o[0]) + self.c[1].clone().mul_scalar(o[1]) + self.c[2].clone().mul_scalar(o[2])
    }

    fn compose(&self, local: &Rot) -> Rot {
        Rot { c: [self.apply(local.c[0].clone()), self.apply(local.c[1].clone()), self.apply(local.c[2].clone())] }
    }
}

fn normalize_rows(v: Tensor<2>) -> Tensor<2> {
    let n = (v.clone() * v.clone()).sum_dim(1).add_scalar(1e-8).sqrt();
    v / n
}

fn cross(a: Tensor<2>, b: Tensor<2>) -> Tensor<2> {
    let g = |t: &Tensor<2>, i: usize| t.clone().narrow(1, i, 1);
    let x = g(&a, 1) * g(&b, 2) - g(&a, 2) * g(&b, 1);
    let y = g(&a, 2) * g(&b, 0) - g(&a, 0) * g(&b, 2);
    let z = g(&a, 0) * g(&b, 1) - g(&a, 1) * g(&b, 0);
    Tensor::cat(vec![x, y, z], 1)
}

/// 6D [N, 6] -> rotation by Gram–Schmidt (as in `Mat3::from_6d`).
fn rot_from_6d(six: Tensor<2>) -> Rot {
    let a = six.clone().narrow(1, 0, 3);
    let b = six.narrow(1, 3, 3);
    let c0 = normalize_rows(a);
    let proj = (c0.clone() * b.clone()).sum_dim(1);
    let c1 = normalize_rows(b - c0.clone() * proj);
    let c2 = cross(c0.clone(), c1.clone());
    Rot { c: [c0, c1, c2] }
}

/// Denormalised channels `[start, start + n)` of x [B, C, K], as [B, K, n].
fn channels(ctx: &LossContext, x: &Tensor<3>, start: usize, n: usize) -> Tensor<3> {
    // Constants follow the input's dtype, so the f64 gradient check stays in f64.
    let opts = (&x.device(), x.dtype());
    let mean = Tensor::<1>::from_data(TensorData::new(ctx.mean[start..start + n].to_vec(), [n]), opts);
    let std = Tensor::<1>::from_data(TensorData::new(ctx.std[start..start + n].to_vec(), [n]), opts);
    let part = x.clone().narrow(1, start, n).swap_dims(1, 2); // [B, K, n]
    part * std.reshape([1, 1, n]) + mean.reshape([1, 1, n])
}

/// Root-space positions of every joint and contact point: [B*K, J + C, 3] as a list of [N, 3]
/// tensors (joints first, then contact points), from the 6D rotations and the root height.
pub fn root_space_positions(ctx: &LossContext, x: &Tensor<3>) -> Vec<Tensor<2>> {
    let l = ctx.layout;
    let [b, _, k] = x.dims();
    let n = b * k;
    let six = channels(ctx, x, l.rotations(), 6 * l.joints).reshape([n, l.joints, 6]);
    let height = channels(ctx, x, 3, 1).reshape([n, 1]);
    let zeros = height.zeros_like();
    let root = Tensor::cat(vec![zeros.clone(), height, zeros], 1);
    let mut rots: Vec<Rot> = Vec::with_capacity(l.joints);
    let mut pos: Vec<Tensor<2>> = Vec::with_capacity(l.joints + ctx.contacts.len());
    for j in 0..l.joints {
        let local = rot_from_6d(six.clone().narrow(1, j, 1).reshape([n, 6]));
        match ctx.parents[j] {
            None => {
                rots.push(local);
                pos.push(root.clone());
            }
            Some(p) => {
                let g = rots[p].compose(&local);
                let pj = pos[p].clone() + rots[p].apply_const(ctx.offsets[j]);
                rots.push(g);
                pos.push(pj);
            }
        }
    }
    for &(j, o) in &ctx.contacts {
        pos.push(pos[j].clone() + rots[j].apply_const(o));
    }
    pos
}

/// The loss terms for predicted and true x0 (both normalised, [B, C, K]).
pub struct Losses {
    pub diff: Tensor<1>,
    pub pos: Tensor<1>,
    pub contact: Tensor<1>,
    /// Contact-point velocity against the data's ([`contact_velocities`]), (m/s)^2.
    pub vel: Tensor<1>,
    /// Horizontal contact-point velocity error averaged over `slide_frames` consecutive frames,
    /// squared ([`slide_loss`]), (m/s)^2.
    pub slide: Tensor<1>,
}

pub use crate::config::DEFAULT_SLIDE_FRAMES;

pub fn losses(ctx: &LossContext, pred: &Tensor<3>, target: &Tensor<3>) -> Losses {
    losses_with(ctx, pred, target, &LossOptions::default())
}

/// The choices [`losses_with`] takes beyond the tensors; the default is how the default
/// model was trained.
#[derive(Clone, Copy)]
pub struct LossOptions<'a> {
    /// Which labels weight the contact term.
    pub labels: ContactLabels,
    /// A weight per frame ([B, K], e.g. alpha-bar of each frame's level) on the contact term.
    pub frame_weights: Option<&'a Tensor<2>>,
    /// The window of the slide term.
    pub slide_frames: usize,
    /// How L_diff and L_pos score an error.
    pub norm: ErrorNorm,
    /// How L_vel and L_slide score an error.
    pub vel_norm: ErrorNorm,
    /// How many times the root channels' errors count in L_diff's mean over channels.
    pub root_weight: f64,
    /// How many times the contact-label channels' errors count in L_diff's mean over channels.
    pub label_weight: f64,
    /// A weight per frame ([B, K], e.g. min-SNR of each frame's level) on L_diff, L_pos, L_vel
    /// and L_contact; a velocity between two frames takes the mean of their weights.
    pub level_weights: Option<&'a Tensor<2>>,
}

impl Default for LossOptions<'_> {
    fn default() -> Self {
        LossOptions {
            labels: ContactLabels::Predicted,
            frame_weights: None,
            slide_frames: DEFAULT_SLIDE_FRAMES,
            norm: ErrorNorm::L2,
            vel_norm: ErrorNorm::L2,
            root_weight: 1.0,
            label_weight: 1.0,
            level_weights: None,
        }
    }
}

/// `e^2` or `|e|`, elementwise.
fn score<const D: usize>(e: Tensor<D>, norm: ErrorNorm) -> Tensor<D> {
    match norm {
        ErrorNorm::L2 => e.powi_scalar(2),
        ErrorNorm::L1 => e.abs(),
    }
}

/// As [`losses`], with the choices of `options`.
pub fn losses_with(ctx: &LossContext, pred: &Tensor<3>, target: &Tensor<3>, options: &LossOptions) -> Losses {
    let norm = options.norm;
    let [b, c, k] = pred.dims();
    let mut diff_err = score(pred.clone() - target.clone(), norm);
    if let Some(lw) = options.level_weights {
        diff_err = diff_err * lw.clone().reshape([b, 1, k]);
    }
    let diff = if options.root_weight == 1.0 && options.label_weight == 1.0 {
        diff_err.mean()
    } else {
        // Still divided by every channel: the other channels' share of the loss is unchanged.
        let mut w = vec![1.0f32; c];
        w[..ROOT_CHANNELS.min(c)].fill(options.root_weight as f32);
        let labels = ctx.layout.contact_labels().min(c)..(ctx.layout.contact_labels() + ctx.contacts.len()).min(c);
        w[labels].fill(options.label_weight as f32);
        let w = Tensor::<1>::from_data(TensorData::new(w, [c]), (&pred.device(), pred.dtype()));
        (diff_err * w.reshape([1, c, 1])).mean()
    };
    let pp = root_space_positions(ctx, pred);
    let tp = root_space_positions(ctx, target);
    // In units of 0.1 m: (m / 0.1 m)^2 or m / 0.1 m.
    let pos_scale = match norm {
        ErrorNorm::L2 => 100.0,
        ErrorNorm::L1 => 10.0,
    };
    let pos_err: Vec<Tensor<2>> = pp.iter().zip(&tp).map(|(a, b)| score(a.clone() - b.clone(), norm)).collect();
    let mut pos_err = Tensor::cat(pos_err, 1); // [B*K, 3 (J + C)]
    if let Some(lw) = options.level_weights {
        pos_err = pos_err * lw.clone().reshape([b * k, 1]);
    }
    let pos = pos_err.mean().mul_scalar(pos_scale);
    let label_source = match options.labels {
        ContactLabels::Predicted => pred,
        ContactLabels::Target => target,
    };
    let contact_weights = match (options.frame_weights, options.level_weights) {
        (Some(f), Some(lw)) => Some(f.clone() * lw.clone()),
        (f, lw) => f.or(lw).cloned(),
    };
    let contact = contact_loss(ctx, pred, &pp, label_source, contact_weights.as_ref());
    let vel_err: Vec<Tensor<3>> = contact_velocities(ctx, pred, &pp)
        .into_iter()
        .zip(contact_velocities(ctx, target, &tp))
        .map(|(a, b)| a - b)
        .collect();
    let slide = slide_loss(&vel_err, options.slide_frames, options.vel_norm);
    let mut vel_score = Tensor::cat(vel_err.into_iter().map(|e| score(e, options.vel_norm)).collect(), 2);
    if let Some(lw) = options.level_weights {
        let pair = (lw.clone().narrow(1, 0, k - 1) + lw.clone().narrow(1, 1, k - 1)).mul_scalar(0.5);
        vel_score = vel_score * pair.reshape([b, k - 1, 1]);
    }
    let vel = vel_score.mean();
    Losses { diff, pos, contact, vel, slide }
}

/// Horizontal velocity error of each contact point averaged over `n` consecutive frames and
/// scored by `norm` (`vel_err`: predicted minus data, [B, K - 1, 3] per point), i.e. the error
/// in the point's displacement over the run divided by its duration. The per-frame term weights a
/// steady slide (the generated stream's planted feet drift at 3x the data's speed) no more
/// than jitter of the same size; averaging first leaves mostly the drift. `n` is clamped to
/// the window.
pub fn slide_loss(vel_err: &[Tensor<3>], n: usize, norm: ErrorNorm) -> Tensor<1> {
    let terms: Vec<Tensor<3>> = vel_err
        .iter()
        .map(|e| {
            let steps = e.dims()[1];
            let n = n.clamp(1, steps.max(1));
            let runs = steps + 1 - n;
            let horizontal = Tensor::cat(vec![e.clone().narrow(2, 0, 1), e.clone().narrow(2, 2, 1)], 2);
            let sum = (1..n)
                .fold(horizontal.clone().narrow(1, 0, runs), |acc, j| acc + horizontal.clone().narrow(1, j, runs));
            score(sum.div_scalar(n as f64), norm)
        })
        .collect();
    Tensor::cat(terms, 2).mean()
}

/// Heading-frame velocity of each contact point between consecutive frames, m/s, [B, K - 1, 3]
/// per point, from root-space `positions` ([`root_space_positions`] of `x`) and the root
/// channels of `x`: `v_t = p_t + d_t - Ry(-w_t) p_(t-1)` (d: the frame's xz displacement, w: its
/// heading change), which is how the features define joint velocities (in the heading frame
/// of frame t). Nothing is integrated over the window, so an error in one frame's root stays
/// in that frame; a root that slides under a planted foot shows as that foot's velocity.
pub fn contact_velocities(ctx: &LossContext, x: &Tensor<3>, positions: &[Tensor<2>]) -> Vec<Tensor<3>> {
    heading_velocities(ctx, x, &positions[ctx.layout.joints..])
}

/// [`contact_velocities`] of any root-space points ([B*K, 3] each) of `x`.
pub fn heading_velocities(ctx: &LossContext, x: &Tensor<3>, points: &[Tensor<2>]) -> Vec<Tensor<3>> {
    let [b, _, k] = x.dims();
    let w = channels(ctx, x, 0, 1).reshape([b, k]).narrow(1, 1, k - 1);
    let d = channels(ctx, x, 1, 2).narrow(1, 1, k - 1); // [B, K-1, 2]
    let (s, c) = (w.clone().sin(), w.cos());
    let dx = d.clone().narrow(2, 0, 1).reshape([b, k - 1]);
    let dz = d.narrow(2, 1, 1).reshape([b, k - 1]);
    points
        .iter()
        .map(|p| {
            let p = p.clone().reshape([b, k, 3]);
            let (now, before) = (p.clone().narrow(1, 1, k - 1), p.narrow(1, 0, k - 1));
            let coord = |t: &Tensor<3>, i: usize| t.clone().narrow(2, i, 1).reshape([b, k - 1]);
            // Ry(-w) (x, z) = (c x - s z, s x + c z).
            let (bx, by, bz) = (coord(&before, 0), coord(&before, 1), coord(&before, 2));
            let vx = coord(&now, 0) + dx.clone() - (c.clone() * bx.clone() - s.clone() * bz.clone());
            let vy = coord(&now, 1) - by;
            let vz = coord(&now, 2) + dz.clone() - (s.clone() * bx + c.clone() * bz);
            Tensor::stack::<3>(vec![vx, vy, vz], 2).mul_scalar(ctx.fps)
        })
        .collect()
}

/// Eq. 5: squared world velocity of each contact point of the prediction, weighted by `s(L)`
/// with `s(x) = 1 / (1 + exp(-12 (x - 0.5)))` on the labels of `labels` (the prediction or the
/// target). The window's root trajectory is integrated from the predicted heading and
/// displacement channels. `frame_weights` ([B, K]) scales each velocity term by the mean of
/// its two frames' weights.
pub fn contact_loss(
    ctx: &LossContext,
    pred: &Tensor<3>,
    positions: &[Tensor<2>],
    labels: &Tensor<3>,
    frame_weights: Option<&Tensor<2>>,
) -> Tensor<1> {
    let l = ctx.layout;
    let [b, _, k] = pred.dims();
    let nc = ctx.contacts.len();
    let w = channels(ctx, pred, 0, 1).reshape([b, k]);
    let d = channels(ctx, pred, 1, 2); // [B, K, 2] heading-frame (x, z)
    let theta = w.cumsum(1); // heading relative to the window's first frame
    let (s, c) = (theta.clone().sin(), theta.cos());
    let dx = d.clone().narrow(2, 0, 1).reshape([b, k]);
    let dz = d.narrow(2, 1, 1).reshape([b, k]);
    // Ry(theta) (x, z) = (c x + s z, -s x + c z).
    let gx = (c.clone() * dx.clone() + s.clone() * dz.clone()).cumsum(1);
    let gz = (c.clone() * dz - s.clone() * dx).cumsum(1);
    let label = channels(ctx, labels, l.contact_labels(), nc); // [B, K, C]

    // Clamped so that exp stays inside f32's range: past |z| = 30 the weight is within 1e-13
    // of 0 or 1 either way, but exp(z) = inf made its gradient -inf / inf = NaN.
    let z = label.sub_scalar(0.5).mul_scalar(-12.0).clamp(-30.0, 30.0);
    let weight = z.exp().add_scalar(1.0).recip();
    let pair_weight =
        frame_weights.map(|f| (f.clone().narrow(1, 0, k - 1) + f.clone().narrow(1, 1, k - 1)).mul_scalar(0.5));
    let mut terms = Vec::with_capacity(nc);
    for (ci, p) in positions[l.joints..].iter().enumerate() {
        let p = p.clone().reshape([b, k, 3]);
        let px = p.clone().narrow(2, 0, 1).reshape([b, k]);
        let py = p.clone().narrow(2, 1, 1).reshape([b, k]);
        let pz = p.narrow(2, 2, 1).reshape([b, k]);
        let wx = c.clone() * px.clone() + s.clone() * pz.clone() + gx.clone();
        let wz = c.clone() * pz - s.clone() * px + gz.clone();
        let world = Tensor::stack::<3>(vec![wx, py, wz], 2); // [B, K, 3]
        let vel = (world.clone().narrow(1, 1, k - 1) - world.narrow(1, 0, k - 1)).mul_scalar(ctx.fps);
        let speed2 = vel.powi_scalar(2).sum_dim(2).reshape([b, k - 1]);
        let mut wt = weight.clone().narrow(2, ci, 1).reshape([b, k]).narrow(1, 0, k - 1);
        if let Some(pw) = &pair_weight {
            wt = wt * pw.clone();
        }
        terms.push((speed2 * wt).mean());
    }
    Tensor::cat(terms, 0).mean()
}
