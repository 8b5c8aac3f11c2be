//! The training loss (`losses::losses_with` and the weighted total of `step::step_loss`) and
//! its gradient with respect to the prediction, in plain loops over frames. On the CPU the
//! tensor form costs hundreds of small operations per step (forward kinematics joint by joint,
//! each contact point apart), forward and backward; these loops do the same maths in a few
//! milliseconds. The step feeds the gradient back as a surrogate `sum(pred * grad)`, so the
//! network's backward pass is unchanged. `losses_with` stays the reference (tests compare).

use crate::config::{ContactLabels, ErrorNorm};
use crate::losses::LossContext;
use tedi_core::layout::ROOT_CHANNELS;

type V3 = [f64; 3];
/// Row-major: `m[row][column]`.
type M3 = [[f64; 3]; 3];

/// The loss options `losses_with` takes, as plain values.
#[derive(Clone, Copy, Debug)]
pub struct FusedOptions {
    pub labels: ContactLabels,
    pub slide_frames: usize,
    pub norm: ErrorNorm,
    pub vel_norm: ErrorNorm,
    pub root_weight: f64,
    pub label_weight: f64,
}

/// The weights of the terms in the total.
#[derive(Clone, Copy, Debug)]
pub struct TermWeights {
    pub diff: f64,
    pub pos: f64,
    pub contact: f64,
    pub vel: f64,
    pub slide: f64,
}

/// A batch: prediction and target [B, C, K] (normalised), optional per-frame weights [B * K].
pub struct FusedInput<'a> {
    pub pred: &'a [f32],
    pub target: &'a [f32],
    pub batch: usize,
    pub window: usize,
    /// min-SNR weight of each frame (L_diff, L_pos, L_vel, L_contact).
    pub level_weights: Option<&'a [f64]>,
    /// Extra per-frame weight on L_contact (alpha-bar of the frame's level).
    pub frame_weights: Option<&'a [f64]>,
}

/// The five terms (diff, pos, contact, vel, slide), the weighted total, and d total / d pred.
pub struct FusedLoss {
    pub terms: [f64; 5],
    pub total: f64,
    pub grad: Vec<f32>,
}

fn score(e: f64, norm: ErrorNorm) -> f64 {
    match norm {
        ErrorNorm::L2 => e * e,
        ErrorNorm::L1 => e.abs(),
    }
}

fn score_grad(e: f64, norm: ErrorNorm) -> f64 {
    match norm {
        ErrorNorm::L2 => 2.0 * e,
        ErrorNorm::L1 => {
            if e > 0.0 {
                1.0
            } else if e < 0.0 {
                -1.0
            } else {
                0.0
            }
        }
    }
}

fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn mat_vec(m: &M3, v: V3) -> V3 {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}
fn mat_mul(a: &M3, b: &M3) -> M3 {
    let mut out = [[0.0; 3]; 3];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|m| a[r][m] * b[m][c]).sum();
        }
    }
    out
}

/// One joint's Gram–Schmidt values, kept for the backward pass.
#[derive(Clone, Copy, Default)]
struct SixD {
    a: V3,
    b: V3,
    na: f64,
    c0: V3,
    proj: f64,
    u: V3,
    nu: f64,
    c1: V3,
}

fn from_6d(a: V3, b: V3) -> (SixD, M3) {
    let na = (dot(a, a) + 1e-8).sqrt();
    let c0 = scale(a, 1.0 / na);
    let proj = dot(c0, b);
    let u = add(b, scale(c0, -proj));
    let nu = (dot(u, u) + 1e-8).sqrt();
    let c1 = scale(u, 1.0 / nu);
    let c2 = cross(c0, c1);
    let m = [[c0[0], c1[0], c2[0]], [c0[1], c1[1], c2[1]], [c0[2], c1[2], c2[2]]];
    (SixD { a, b, na, c0, proj, u, nu, c1 }, m)
}

/// d/d(a, b) of the 6D rotation for d/d(columns) `g` (g[col][row]).
fn from_6d_backward(s: &SixD, g: [V3; 3]) -> (V3, V3) {
    let c2_grad = g[2];
    let mut gc0 = add(g[0], cross(s.c1, c2_grad));
    let gc1 = add(g[1], cross(c2_grad, s.c0));
    let gu = add(scale(gc1, 1.0 / s.nu), scale(s.u, -dot(s.u, gc1) / (s.nu * s.nu * s.nu)));
    let mut gb = gu;
    gc0 = add(gc0, scale(gu, -s.proj));
    let gproj = -dot(s.c0, gu);
    gc0 = add(gc0, scale(s.b, gproj));
    gb = add(gb, scale(s.c0, gproj));
    let ga = add(scale(gc0, 1.0 / s.na), scale(s.a, -dot(s.a, gc0) / (s.na * s.na * s.na)));
    (ga, gb)
}

/// Forward kinematics of one frame: positions of the joints and contact points; with `keep`,
/// the values the backward pass needs.
struct Frame {
    six: Vec<SixD>,
    local: Vec<M3>,
    global: Vec<M3>,
    points: Vec<V3>,
}

impl Frame {
    fn new(joints: usize, points: usize) -> Frame {
        Frame {
            six: vec![SixD::default(); joints],
            local: vec![[[0.0; 3]; 3]; joints],
            global: vec![[[0.0; 3]; 3]; joints],
            points: vec![[0.0; 3]; points],
        }
    }

    /// `row`: the frame's denormalised channels.
    fn forward(&mut self, ctx: &LossContext, row: &[f64]) {
        let value = |ch: usize| row[ch];
        let l = ctx.layout;
        for j in 0..l.joints {
            let r = l.rotations() + 6 * j;
            let (six, m) = from_6d([value(r), value(r + 1), value(r + 2)], [value(r + 3), value(r + 4), value(r + 5)]);
            self.six[j] = six;
            self.local[j] = m;
            match ctx.parents[j] {
                None => {
                    self.global[j] = m;
                    self.points[j] = [0.0, value(3), 0.0];
                }
                Some(p) => {
                    self.global[j] = mat_mul(&self.global[p], &m);
                    let o = ctx.offsets[j].map(f64::from);
                    self.points[j] = add(self.points[p], mat_vec(&self.global[p], o));
                }
            }
        }
        for (i, &(j, o)) in ctx.contacts.iter().enumerate() {
            self.points[l.joints + i] = add(self.points[j], mat_vec(&self.global[j], o.map(f64::from)));
        }
    }

    /// Adds d/d(channel value) to the frame's row of `g` for d/d(points) `gp`.
    fn backward(&self, ctx: &LossContext, gp: &[V3], grow: &mut [f64]) {
        let mut g = |ch: usize, v: f64| grow[ch] += v;
        let l = ctx.layout;
        let mut gpos: Vec<V3> = gp[..l.joints].to_vec();
        let mut gglob: Vec<M3> = vec![[[0.0; 3]; 3]; l.joints];
        for (i, &(j, o)) in ctx.contacts.iter().enumerate() {
            let gc = gp[l.joints + i];
            gpos[j] = add(gpos[j], gc);
            for r in 0..3 {
                for m in 0..3 {
                    gglob[j][r][m] += gc[r] * o[m] as f64;
                }
            }
        }
        for j in (0..l.joints).rev() {
            let glocal: M3 = match ctx.parents[j] {
                None => {
                    g(3, gpos[j][1]);
                    gglob[j]
                }
                Some(p) => {
                    let o = ctx.offsets[j].map(f64::from);
                    gpos[p] = add(gpos[p], gpos[j]);
                    let (gp_, gj, lj, parent) = (&mut gglob, j, &self.local[j], &self.global[p]);
                    let child = gp_[gj];
                    let mut gl = [[0.0; 3]; 3];
                    for r in 0..3 {
                        for m in 0..3 {
                            // G_j = G_p R_j: dG_p += dG_j R_j^T, dR_j += G_p^T dG_j; p_j = p_p + G_p o.
                            gp_[p][r][m] += (0..3).map(|c| child[r][c] * lj[m][c]).sum::<f64>() + gpos[j][r] * o[m];
                            gl[r][m] = (0..3).map(|q| parent[q][r] * child[q][m]).sum();
                        }
                    }
                    gl
                }
            };
            let cols = [
                [glocal[0][0], glocal[1][0], glocal[2][0]],
                [glocal[0][1], glocal[1][1], glocal[2][1]],
                [glocal[0][2], glocal[1][2], glocal[2][2]],
            ];
            let (ga, gb) = from_6d_backward(&self.six[j], cols);
            let r = l.rotations() + 6 * j;
            for i in 0..3 {
                g(r + i, ga[i]);
                g(r + 3 + i, gb[i]);
            }
        }
    }
}

/// Whether the loops can take this skeleton: every joint after its parent (BVH order).
pub fn supports(ctx: &LossContext) -> bool {
    ctx.parents.iter().enumerate().all(|(j, p)| p.is_none_or(|p| p < j))
        && ctx.layout.contact_labels() + ctx.contacts.len() <= ctx.mean.len()
}

/// The loss terms and the gradient of the weighted total.
pub fn fused_losses(ctx: &LossContext, opts: &FusedOptions, w: &TermWeights, input: &FusedInput) -> FusedLoss {
    let l = ctx.layout;
    let (b, k) = (input.batch, input.window);
    let c = ctx.mean.len();
    let (nj, nc) = (l.joints, ctx.contacts.len());
    let np = nj + nc;
    let at = |bi: usize, ch: usize, t: usize| (bi * c + ch) * k + t;
    let lw = |bi: usize, t: usize| input.level_weights.map_or(1.0, |v| v[bi * k + t]);
    // Denormalised values, frame-major ([B * K, C]: one frame's channels side by side).
    let frame_major = |x: &[f32]| {
        let mut v = vec![0f64; b * k * c];
        for bi in 0..b {
            for ch in 0..c {
                let (sd, mu) = (ctx.std[ch] as f64, ctx.mean[ch] as f64);
                for t in 0..k {
                    v[(bi * k + t) * c + ch] = x[at(bi, ch, t)] as f64 * sd + mu;
                }
            }
        }
        v
    };
    let (pv, tv) = (frame_major(input.pred), frame_major(input.target));
    let label_v = match opts.labels {
        ContactLabels::Predicted => &pv,
        ContactLabels::Target => &tv,
    };
    let val = |v: &[f64], bi: usize, ch: usize, t: usize| v[(bi * k + t) * c + ch];
    // Gradient in denormalised channel units, frame-major, scaled by std at the end (except the
    // diff term's, which is in normalised units already).
    let mut graw = vec![0f64; b * k * c];
    let gat = |bi: usize, ch: usize, t: usize| (bi * k + t) * c + ch;
    let mut grad = vec![0f64; b * c * k];

    // L_diff.
    let labels = l.contact_labels()..l.contact_labels() + nc;
    let mut diff = 0.0;
    let n_diff = (b * c * k) as f64;
    for bi in 0..b {
        for ch in 0..c {
            let cw = if ch < ROOT_CHANNELS {
                opts.root_weight
            } else if labels.contains(&ch) {
                opts.label_weight
            } else {
                1.0
            };
            for t in 0..k {
                let e = input.pred[at(bi, ch, t)] as f64 - input.target[at(bi, ch, t)] as f64;
                let wt = cw * lw(bi, t);
                diff += wt * score(e, opts.norm);
                grad[at(bi, ch, t)] += w.diff * wt * score_grad(e, opts.norm) / n_diff;
            }
        }
    }
    diff /= n_diff;

    // Forward kinematics of every frame.
    let mut pf: Vec<Frame> = Vec::with_capacity(b * k);
    let mut tp: Vec<Vec<V3>> = Vec::with_capacity(b * k);
    let mut scratch = Frame::new(nj, np);
    for bi in 0..b {
        for t in 0..k {
            let mut f = Frame::new(nj, np);
            let row = (bi * k + t) * c;
            f.forward(ctx, &pv[row..row + c]);
            pf.push(f);
            scratch.forward(ctx, &tv[row..row + c]);
            tp.push(scratch.points.clone());
        }
    }
    let mut gpts: Vec<Vec<V3>> = vec![vec![[0.0; 3]; np]; b * k];

    // L_pos, in units of 0.1 m.
    let pos_scale = match opts.norm {
        ErrorNorm::L2 => 100.0,
        ErrorNorm::L1 => 10.0,
    };
    let n_pos = (b * k * np * 3) as f64;
    let mut pos = 0.0;
    for n in 0..b * k {
        let wt = lw(n / k, n % k);
        for p in 0..np {
            for a in 0..3 {
                let e = pf[n].points[p][a] - tp[n][p][a];
                pos += wt * score(e, opts.norm);
                gpts[n][p][a] += w.pos * pos_scale * wt * score_grad(e, opts.norm) / n_pos;
            }
        }
    }
    pos *= pos_scale / n_pos;

    // L_vel and L_slide: heading-frame contact velocities, v_t = p_t + d_t - Ry(-w_t) p_(t-1).
    let steps = k - 1;
    let velocity = |x: &[f64], pts: &dyn Fn(usize) -> V3, bi: usize, t: usize| -> V3 {
        let wv = val(x, bi, 0, t);
        let (s, co) = (wv.sin(), wv.cos());
        let (dx, dz) = (val(x, bi, 1, t), val(x, bi, 2, t));
        let (now, before) = (pts(t), pts(t - 1));
        let fps = ctx.fps as f64;
        [
            (now[0] + dx - (co * before[0] - s * before[2])) * fps,
            (now[1] - before[1]) * fps,
            (now[2] + dz - (s * before[0] + co * before[2])) * fps,
        ]
    };
    let mut err = vec![[0.0f64; 3]; b * steps * nc];
    for bi in 0..b {
        for ci in 0..nc {
            for t in 1..k {
                let vp = velocity(&pv, &|f| pf[bi * k + f].points[nj + ci], bi, t);
                let vt = velocity(&tv, &|f| tp[bi * k + f][nj + ci], bi, t);
                err[(bi * steps + t - 1) * nc + ci] = [vp[0] - vt[0], vp[1] - vt[1], vp[2] - vt[2]];
            }
        }
    }
    let mut gerr = vec![[0.0f64; 3]; b * steps * nc];
    let n_vel = (b * steps * nc * 3) as f64;
    let mut vel = 0.0;
    for bi in 0..b {
        for t in 0..steps {
            let pair = 0.5 * (lw(bi, t) + lw(bi, t + 1));
            for ci in 0..nc {
                let i = (bi * steps + t) * nc + ci;
                for a in 0..3 {
                    vel += pair * score(err[i][a], opts.vel_norm);
                    gerr[i][a] += w.vel * pair * score_grad(err[i][a], opts.vel_norm) / n_vel;
                }
            }
        }
    }
    vel /= n_vel;
    let n = opts.slide_frames.clamp(1, steps.max(1));
    let runs = steps + 1 - n;
    let n_slide = (b * runs * nc * 2) as f64;
    let mut slide = 0.0;
    for bi in 0..b {
        for ci in 0..nc {
            for r in 0..runs {
                for a in [0usize, 2] {
                    let sum: f64 = (0..n).map(|j| err[(bi * steps + r + j) * nc + ci][a]).sum::<f64>() / n as f64;
                    slide += score(sum, opts.vel_norm);
                    let g = w.slide * score_grad(sum, opts.vel_norm) / n as f64 / n_slide;
                    for j in 0..n {
                        gerr[(bi * steps + r + j) * nc + ci][a] += g;
                    }
                }
            }
        }
    }
    slide /= n_slide;
    // Back through the predicted velocities.
    let fps = ctx.fps as f64;
    for bi in 0..b {
        for t in 1..k {
            let wv = val(&pv, bi, 0, t);
            let (s, co) = (wv.sin(), wv.cos());
            let (mut gs, mut gc, mut gdx, mut gdz) = (0.0, 0.0, 0.0, 0.0);
            for ci in 0..nc {
                let g = gerr[(bi * steps + t - 1) * nc + ci];
                let g = scale(g, fps);
                let before = pf[bi * k + t - 1].points[nj + ci];
                let now = &mut gpts[bi * k + t][nj + ci];
                *now = add(*now, g);
                gdx += g[0];
                gdz += g[2];
                let gb = &mut gpts[bi * k + t - 1][nj + ci];
                gb[0] -= g[0] * co + g[2] * s;
                gb[1] -= g[1];
                gb[2] -= -g[0] * s + g[2] * co;
                gc += -g[0] * before[0] - g[2] * before[2];
                gs += g[0] * before[2] - g[2] * before[0];
            }
            graw[gat(bi, 0, t)] += -s * gc + co * gs;
            graw[gat(bi, 1, t)] += gdx;
            graw[gat(bi, 2, t)] += gdz;
        }
    }

    // L_contact: the prediction's contact points in its own integrated world frame.
    let contact_w = |bi: usize, t: usize| {
        let f = input.frame_weights.map(|v| v[bi * k + t]);
        let lv = input.level_weights.map(|v| v[bi * k + t]);
        match (f, lv) {
            (Some(f), Some(lv)) => f * lv,
            (f, lv) => f.or(lv).unwrap_or(1.0),
        }
    };
    let n_contact = (b * steps) as f64 * nc as f64;
    let mut contact = 0.0;
    for bi in 0..b {
        let mut theta = vec![0f64; k];
        let (mut gx, mut gz) = (vec![0f64; k], vec![0f64; k]);
        let (mut acc_t, mut acc_x, mut acc_z) = (0.0, 0.0, 0.0);
        for t in 0..k {
            acc_t += val(&pv, bi, 0, t);
            theta[t] = acc_t;
            let (s, co) = (acc_t.sin(), acc_t.cos());
            let (dx, dz) = (val(&pv, bi, 1, t), val(&pv, bi, 2, t));
            acc_x += co * dx + s * dz;
            acc_z += co * dz - s * dx;
            gx[t] = acc_x;
            gz[t] = acc_z;
        }
        let world = |t: usize, p: V3| {
            let (s, co) = (theta[t].sin(), theta[t].cos());
            [co * p[0] + s * p[2] + gx[t], p[1], co * p[2] - s * p[0] + gz[t]]
        };
        let (mut g_theta, mut g_gx, mut g_gz) = (vec![0f64; k], vec![0f64; k], vec![0f64; k]);
        for ci in 0..nc {
            let lab = l.contact_labels() + ci;
            for t in 0..steps {
                let z = (-12.0 * (val(label_v, bi, lab, t) - 0.5)).clamp(-30.0, 30.0);
                let weight = 1.0 / (1.0 + z.exp());
                let pair = if input.frame_weights.is_some() || input.level_weights.is_some() {
                    0.5 * (contact_w(bi, t) + contact_w(bi, t + 1))
                } else {
                    1.0
                };
                let (p0, p1) = (pf[bi * k + t].points[nj + ci], pf[bi * k + t + 1].points[nj + ci]);
                let (w0, w1) = (world(t, p0), world(t + 1, p1));
                let v = scale(add(w1, scale(w0, -1.0)), fps);
                let speed2 = dot(v, v);
                contact += speed2 * weight * pair;
                let coef = w.contact / n_contact;
                // d/d world of frames t + 1 and t.
                let gv = scale(v, 2.0 * weight * pair * coef * fps);
                for (frame, p, sign) in [(t + 1, p1, 1.0), (t, p0, -1.0)] {
                    let gw = scale(gv, sign);
                    let (s, co) = (theta[frame].sin(), theta[frame].cos());
                    let gp = &mut gpts[bi * k + frame][nj + ci];
                    gp[0] += co * gw[0] - s * gw[2];
                    gp[1] += gw[1];
                    gp[2] += s * gw[0] + co * gw[2];
                    // d wx / d theta = -s px + c pz, d wz / d theta = -s pz - c px.
                    g_theta[frame] += gw[0] * (-s * p[0] + co * p[2]) + gw[2] * (-s * p[2] - co * p[0]);
                    g_gx[frame] += gw[0];
                    g_gz[frame] += gw[2];
                }
                if matches!(opts.labels, ContactLabels::Predicted) && z > -30.0 && z < 30.0 {
                    let gweight = speed2 * pair * coef;
                    graw[gat(bi, lab, t)] += gweight * (-weight * (1.0 - weight)) * -12.0;
                }
            }
        }
        // Back through the cumulative sums: gx = cumsum(c dx + s dz), gz = cumsum(c dz - s dx).
        let (mut rx, mut rz) = (0.0, 0.0);
        for t in (0..k).rev() {
            rx += g_gx[t];
            rz += g_gz[t];
            let (s, co) = (theta[t].sin(), theta[t].cos());
            let (dx, dz) = (val(&pv, bi, 1, t), val(&pv, bi, 2, t));
            graw[gat(bi, 1, t)] += rx * co - rz * s;
            graw[gat(bi, 2, t)] += rx * s + rz * co;
            g_theta[t] += rx * (-s * dx + co * dz) + rz * (-s * dz - co * dx);
        }
        let mut rt = 0.0;
        for t in (0..k).rev() {
            rt += g_theta[t];
            graw[gat(bi, 0, t)] += rt;
        }
    }
    contact /= n_contact;

    // Forward kinematics backward, frame by frame.
    for (n, f) in pf.iter().enumerate() {
        f.backward(ctx, &gpts[n], &mut graw[n * c..(n + 1) * c]);
    }
    for bi in 0..b {
        for ch in 0..c {
            let sd = ctx.std[ch] as f64;
            for t in 0..k {
                grad[at(bi, ch, t)] += graw[gat(bi, ch, t)] * sd;
            }
        }
    }
    let terms = [diff, pos, contact, vel, slide];
    let total = w.diff * diff + w.pos * pos + w.contact * contact + w.vel * vel + w.slide * slide;
    FusedLoss { terms, total, grad: grad.into_iter().map(|v| v as f32).collect() }
}
