//! Feet that stay planted: the source's contacts (the project's own labeller: a contact point
//! slower than [`CONTACT_SPEED_THRESHOLD`] over a thirtieth of a second is planted), each
//! planted run of a heel or toe locked at its mean position (never below the floor), eased in
//! and out over a tenth of a second, and reached by a two-bone leg IK with the foot turned so
//! the toe lands on its lock too. The root is never moved: only the legs below the hips.

use crate::features::CONTACT_SPEED_THRESHOLD;
use crate::math::{Mat3, Vec3};
use crate::skeleton::{Motion, Skeleton, MODEL_FPS};

/// How long a lock eases in before a planted run and out after it.
pub const EASE_S: f64 = 0.1;

/// Frames between the two positions a contact speed is measured on: a thirtieth of a second,
/// so labels at any rate are the 30 fps labeller's.
pub fn speed_span(fps: f64) -> usize {
    ((fps / MODEL_FPS).round() as usize).max(1)
}

/// World positions of the contact points of every frame.
pub fn contact_track(skel: &Skeleton, motion: &Motion) -> Vec<Vec<Vec3>> {
    (0..motion.num_frames()).map(|f| skel.contact_positions(&skel.forward_kinematics(motion, f))).collect()
}

/// Speed of every contact point per frame over [`speed_span`] (backward; the first frames use
/// the first span), m/s.
pub fn contact_speeds(track: &[Vec<Vec3>], fps: f64) -> Vec<Vec<f64>> {
    let n = track.len();
    let k = speed_span(fps);
    (0..n)
        .map(|f| {
            let (a, b) = if f >= k { (f - k, f) } else { (0, k.min(n - 1)) };
            let dt = (b - a).max(1) as f64 / fps;
            track[b].iter().zip(&track[a]).map(|(p, q)| p.distance(*q) / dt).collect()
        })
        .collect()
}

/// Planted or not, per frame and contact point.
pub fn labels(skel: &Skeleton, motion: &Motion) -> Vec<Vec<bool>> {
    labels_holding(skel, motion, 1.0)
}

/// Labels for cleaning a file of the model's own family: a run starts where the labeller says
/// planted and goes on while the point stays under [`CLEAN_HOLD`] times the threshold, since
/// that conversion's planted feet slide (a median 0.31 m/s where the other CMU conversion's
/// toe is planted) and cross the threshold inside what is one step.
pub fn labels_held(skel: &Skeleton, motion: &Motion) -> Vec<Vec<bool>> {
    labels_holding(skel, motion, CLEAN_HOLD)
}

/// Planted below the threshold, and a planted run going on while under `hold` times it.
fn labels_holding(skel: &Skeleton, motion: &Motion, hold: f64) -> Vec<Vec<bool>> {
    let speeds = contact_speeds(&contact_track(skel, motion), motion.fps);
    let mut out: Vec<Vec<bool>> = Vec::with_capacity(speeds.len());
    for (f, s) in speeds.iter().enumerate() {
        let row = s
            .iter()
            .enumerate()
            .map(|(k, &v)| {
                let before = f > 0 && out[f - 1][k];
                v < CONTACT_SPEED_THRESHOLD || (before && v < hold * CONTACT_SPEED_THRESHOLD)
            })
            .collect();
        out.push(row);
    }
    out
}

/// How far over the threshold a planted run of [`labels_held`] may go on.
pub const CLEAN_HOLD: f64 = 1.5;

/// The value at quantile `q` (the nearest rank, rounding half up), `None` for no values.
pub(crate) fn percentile(mut v: Vec<f64>, q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    Some(v[i])
}

/// The floor's height: the median height of the lowest planted contact point over the frames
/// from `first` (the 5th percentile of the lowest contact point where nothing is planted).
pub fn floor_height(skel: &Skeleton, motion: &Motion, planted: &[Vec<bool>], first: usize) -> f64 {
    let track = contact_track(skel, motion);
    let mut planted_low = Vec::new();
    let mut low = Vec::new();
    for (f, pts) in track.iter().enumerate().skip(first) {
        let lowest = pts.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
        low.push(lowest);
        let on = pts.iter().zip(&planted[f]).filter(|(_, &c)| c).map(|(p, _)| p.y).fold(f64::INFINITY, f64::min);
        if on.is_finite() && (on - lowest).abs() < 1e-9 {
            planted_low.push(on);
        }
    }
    percentile(planted_low, 0.5).or_else(|| percentile(low, 0.05)).unwrap_or(0.0)
}

/// Per frame: how much a contact point's lock counts (1 inside a planted run, easing to 0 over
/// [`EASE_S`] outside it) and where it is.
fn locks(track: &[Vec<Vec3>], planted: &[Vec<bool>], k: usize, first: usize, fps: f64) -> Vec<(f64, Vec3)> {
    let n = track.len();
    let mut out = vec![(0.0, Vec3::ZERO); n];
    let ramp = ((EASE_S * fps).round() as usize).max(1);
    let mut f = first;
    while f < n {
        if !planted[f][k] {
            f += 1;
            continue;
        }
        let start = f;
        while f < n && planted[f][k] {
            f += 1;
        }
        if f - start < 2 {
            continue;
        }
        let sum = (start..f).fold(Vec3::ZERO, |s, g| s + track[g][k]);
        let mut lock = sum.scale(1.0 / (f - start) as f64);
        lock.y = lock.y.max(0.0);
        for g in start..f {
            out[g] = (1.0, lock);
        }
        for d in 1..=ramp {
            // Cubic: the foot is nearly free again by the first frame the source moves.
            let w = (1.0 - d as f64 / (ramp + 1) as f64).powi(3);
            for g in
                [start.checked_sub(d).filter(|&g| g >= first), Some(f + d - 1).filter(|&g| g < n)].into_iter().flatten()
            {
                if w > out[g].0 {
                    out[g] = (w, lock);
                }
            }
        }
    }
    out
}

/// Rotations that bend the knee and swing the hip so the ankle at `a` (hip `h`, knee `k`)
/// reaches `target`, the leg's bending plane kept; and whether it was in reach (within 1 mm).
fn two_bone(h: Vec3, k: Vec3, a: Vec3, target: Vec3, fallback_axis: Vec3) -> (Mat3, Mat3, bool) {
    let (l1, l2) = ((k - h).length(), (a - k).length());
    let want = (target - h).length();
    let d = want.clamp((l1 - l2).abs() + 1e-6, l1 + l2 - 1e-6);
    let (u, v) = (k - h, a - k);
    let bend_now = (u.dot(v) / (l1 * l2).max(1e-12)).clamp(-1.0, 1.0).acos();
    let cos_inner = ((l1 * l1 + l2 * l2 - d * d) / (2.0 * l1 * l2).max(1e-12)).clamp(-1.0, 1.0);
    let bend_want = std::f64::consts::PI - cos_inner.acos();
    let mut axis = u.cross(v);
    if axis.length() < 1e-9 * l1 * l2 {
        axis = fallback_axis;
    }
    let knee = Mat3::from_axis_angle(axis, bend_want - bend_now);
    let a1 = k + knee.mul_vec(v);
    let hip = Mat3::rotation_between(a1 - h, target - h);
    (hip, knee, (want - d).abs() < 1e-3)
}

/// One leg's joints and contact points.
#[derive(Clone, Copy)]
struct Leg {
    heel: usize,
    toe: usize,
    foot: usize,
    shin: usize,
    thigh: usize,
}

/// Where a leg's heel and toe should be in a frame: the locks where they count, a contact that
/// is free carried along with the foot, nothing below the floor.
fn foot_targets(leg: Leg, all: &[Vec<(f64, Vec3)>], f: usize, pts: &[Vec3]) -> (Vec3, Vec3) {
    let ((wh, lh), (wt, lt)) = (all[leg.heel][f], all[leg.toe][f]);
    let (ph, pt) = (pts[leg.heel], pts[leg.toe]);
    let (oh, ot) = ((lh - ph).scale(wh), (lt - pt).scale(wt));
    let mut heel_to = ph + oh + ot.scale(1.0 - wh);
    let mut toe_to = pt + ot + oh.scale(1.0 - wt);
    let deficit = (-heel_to.y.min(toe_to.y)).max(0.0);
    heel_to.y += deficit;
    toe_to.y += deficit;
    (heel_to, toe_to)
}

/// Keeps the planted contacts of `planted` (the source's labels) in place on `motion` from
/// frame `first` on, by leg IK; where a leg is too short for its target, the root first comes
/// down by as much (spread over [`EASE_S`] either side). Returns how many frames still had a
/// target out of the leg's reach.
pub fn plant(skel: &Skeleton, motion: &mut Motion, planted: &[Vec<bool>], first: usize) -> usize {
    let n = motion.num_frames();
    let nj = skel.num_joints();
    if skel.contacts.len() < 4 || n == 0 {
        return 0;
    }
    let track = contact_track(skel, motion);
    let all: Vec<Vec<(f64, Vec3)>> = (0..4).map(|k| locks(&track, planted, k, first, motion.fps)).collect();
    let mut legs = Vec::new();
    for (heel, toe) in [(0, 1), (2, 3)] {
        let foot = skel.contacts[heel].joint;
        let Some(shin) = skel.joints[foot].parent else { continue };
        let Some(thigh) = skel.joints[shin].parent else { continue };
        legs.push(Leg { heel, toe, foot, shin, thigh });
    }
    // How far each frame's root must come down for both legs to reach their ankles' targets.
    let mut drop = vec![0.0f64; n];
    for f in first..n {
        let pose = skel.forward_kinematics(motion, f);
        for &leg in &legs {
            let (heel_to, _) = foot_targets(leg, &all, f, &track[f]);
            let reach = Vec3::from_array(skel.joints[leg.shin].offset).length()
                + Vec3::from_array(skel.joints[leg.foot].offset).length();
            let hip = pose.positions[leg.thigh];
            let (dxz, dy) = (((heel_to.x - hip.x).powi(2) + (heel_to.z - hip.z).powi(2)), hip.y - heel_to.y);
            let max_dy = (reach * 0.995).powi(2) - dxz;
            if max_dy > 0.0 && dy > max_dy.sqrt() {
                drop[f] = drop[f].max(dy - max_dy.sqrt());
            }
        }
    }
    let ramp = ((EASE_S * motion.fps).round() as usize).max(1);
    let spread: Vec<f64> = (0..n)
        .map(|f| {
            let (a, b) = (f.saturating_sub(ramp), (f + ramp + 1).min(n));
            (a..b).map(|g| drop[g] * (1.0 - (g as f64 - f as f64).abs() / (ramp + 1) as f64)).fold(0.0, f64::max)
        })
        .collect();
    for (r, d) in motion.root_pos.iter_mut().zip(&spread) {
        r.y -= d;
    }
    let mut unreachable = 0;
    for f in first..n {
        let pose = skel.forward_kinematics(motion, f);
        // The contact points as the root's drop moved them; the locks stay where they are.
        let pts: Vec<Vec3> = track[f].iter().map(|p| Vec3::new(p.x, p.y - spread[f], p.z)).collect();
        let mut short = false;
        for &leg in &legs {
            let Leg { heel, foot, shin, thigh, toe } = leg;
            let (ph, pt) = (pts[heel], pts[toe]);
            let (mut heel_to, toe_to) = foot_targets(leg, &all, f, &pts);
            if heel_to.distance(ph) < 1e-7 && toe_to.distance(pt) < 1e-7 {
                continue;
            }
            let swing = Mat3::rotation_between(pt - ph, toe_to - heel_to);
            // The foot keeps its length: where the turned toe misses a locked toe's target (or
            // the floor), the heel moves instead, so the toe's lock wins.
            let landed = heel_to + swing.mul_vec(pt - ph);
            let mut shift = (toe_to - landed).scale(all[toe][f].0);
            shift.y = shift.y.max(-(landed.y + shift.y).min(0.0) + shift.y);
            heel_to = heel_to + shift;
            let g_foot = swing * pose.rotations[foot];
            let ankle_to = heel_to - g_foot.mul_vec(Vec3::from_array(skel.contacts[heel].offset));
            let (h, k, a) = (pose.positions[thigh], pose.positions[shin], pose.positions[foot]);
            let (hip, knee, reached) = two_bone(h, k, a, ankle_to, pose.rotations[thigh].col(0));
            short |= !reached;
            let g_thigh = hip * pose.rotations[thigh];
            let g_shin = hip * knee * pose.rotations[shin];
            let above = skel.joints[thigh].parent.map_or(Mat3::IDENTITY, |p| pose.rotations[p]);
            let r = &mut motion.rotations[f * nj..(f + 1) * nj];
            r[thigh] = above.transpose() * g_thigh;
            r[shin] = g_thigh.transpose() * g_shin;
            r[foot] = g_shin.transpose() * g_foot;
        }
        unreachable += usize::from(short);
    }
    unreachable
}
