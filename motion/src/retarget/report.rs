//! What a retargeting did, measured: frames kept and dropped, contacts before and after, how
//! still the planted feet are, the floor; and the comparisons against a ground truth (a second
//! conversion of the same take) or the source's bone directions.

use super::feet::{contact_speeds, contact_track, labels, percentile};
use super::Retargeted;
use crate::math::Vec3;
use crate::skeleton::{Motion, Skeleton};
use serde::Serialize;

/// A clip's retargeting report (`tedi-data retarget --report`).
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub profile: String,
    pub fps: f64,
    pub frames: usize,
    pub kept_frames: usize,
    pub minutes_kept: f64,
    pub dropped_reference: Vec<usize>,
    pub dropped_zero_rows: Vec<usize>,
    pub dropped_ease_in: Vec<usize>,
    pub scale: f64,
    pub floor_shift_m: f64,
    pub unmapped: Vec<String>,
    /// Share of kept frames each contact point (left heel, left toe, right heel, right toe) is
    /// planted in the source and in the output.
    pub contacts_source: [f64; 4],
    pub contacts_output: [f64; 4],
    /// Share of kept (frame, contact point) pairs whose label the output keeps.
    pub contact_agreement: f64,
    /// Median toe speed over the frames where the source's toe is planted, m/s.
    pub planted_toe_speed_source: f64,
    pub planted_toe_speed_output: f64,
    /// Kept frames with a contact point more than 1 cm below the floor, and the 1st percentile
    /// of the lowest contact point's height (m).
    pub below_floor_frames: usize,
    pub lowest_p1_m: f64,
    pub unreachable_frames: usize,
}

/// Median speed of the toe points (contacts 1 and 3) of `motion` over the frames from `first`
/// where `planted` (another skeleton's labels, frame for frame) has that toe planted.
pub fn planted_toe_speed(skel: &Skeleton, motion: &Motion, planted: &[Vec<bool>], first: usize) -> f64 {
    let speeds = contact_speeds(&contact_track(skel, motion), motion.fps);
    let mut v = Vec::new();
    for f in first..speeds.len().min(planted.len()) {
        for k in [1, 3] {
            if planted[f].get(k).copied().unwrap_or(false) {
                v.push(speeds[f][k]);
            }
        }
    }
    percentile(v, 0.5).unwrap_or(f64::NAN)
}

/// Frames from `first` with a contact point below -1 cm, and the 1st percentile of the lowest
/// contact point's height.
pub fn floor_figures(skel: &Skeleton, motion: &Motion, first: usize) -> (usize, f64) {
    let track = contact_track(skel, motion);
    let low: Vec<f64> = track.iter().skip(first).map(|p| p.iter().map(|q| q.y).fold(f64::INFINITY, f64::min)).collect();
    let below = low.iter().filter(|&&y| y < -0.01).count();
    (below, percentile(low, 0.01).unwrap_or(f64::NAN))
}

impl Report {
    pub fn of(r: &Retargeted) -> Report {
        let first = r.drops.first_kept();
        let n = r.motion.num_frames();
        let kept = n.saturating_sub(first);
        let out = labels(&r.skeleton, &r.motion);
        let share = |l: &[Vec<bool>], k: usize| {
            l.iter().skip(first).filter(|c| c.get(k).copied().unwrap_or(false)).count() as f64 / kept.max(1) as f64
        };
        let mut contacts_source = [0.0; 4];
        let mut contacts_output = [0.0; 4];
        for k in 0..4 {
            contacts_source[k] = share(&r.source_contacts, k);
            contacts_output[k] = share(&out, k);
        }
        let mut same = 0usize;
        let mut total = 0usize;
        for f in first..n {
            for k in 0..4 {
                same += usize::from(out[f][k] == r.source_contacts[f][k]);
                total += 1;
            }
        }
        let (below_floor_frames, lowest_p1_m) = floor_figures(&r.skeleton, &r.motion, first);
        Report {
            profile: r.profile.to_string(),
            fps: r.motion.fps,
            frames: n,
            kept_frames: kept,
            minutes_kept: kept as f64 / r.motion.fps / 60.0,
            dropped_reference: r.drops.reference.clone(),
            dropped_zero_rows: r.drops.zero_rows.clone(),
            dropped_ease_in: r.drops.ease_in.clone(),
            scale: r.scale,
            floor_shift_m: r.floor_shift,
            unmapped: r.unmapped.clone(),
            contacts_source,
            contacts_output,
            contact_agreement: same as f64 / total.max(1) as f64,
            planted_toe_speed_source: planted_toe_speed(
                &r.source_skeleton,
                &r.source_motion,
                &r.source_contacts,
                first,
            ),
            planted_toe_speed_output: planted_toe_speed(&r.skeleton, &r.motion, &r.source_contacts, first),
            below_floor_frames,
            lowest_p1_m,
            unreachable_frames: r.unreachable,
        }
    }

    /// The report as lines a person reads.
    pub fn lines(&self) -> Vec<String> {
        let list = |v: &[usize]| match v {
            [] => "none".to_string(),
            [a] => format!("frame {a}"),
            [a, .., b] => format!("frames {a}-{b} ({})", v.len()),
        };
        let pct = |v: &[f64; 4]| v.iter().map(|x| format!("{:.0}%", 100.0 * x)).collect::<Vec<_>>().join(" / ");
        vec![
            format!(
                "profile {}, {} frames at {} fps; kept {} ({:.2} min)",
                self.profile, self.frames, self.fps, self.kept_frames, self.minutes_kept
            ),
            format!(
                "dropped: reference pose {}, all-zero rows {}, ease-in {}",
                list(&self.dropped_reference),
                list(&self.dropped_zero_rows),
                list(&self.dropped_ease_in)
            ),
            format!(
                "root path x{:.4} (leg-length ratio), floor: root raised {:+.3} m; model joints with no source: {}",
                self.scale,
                self.floor_shift_m,
                if self.unmapped.is_empty() { "none".to_string() } else { self.unmapped.join(", ") }
            ),
            format!(
                "contacts planted (left heel / left toe / right heel / right toe): source {}, output {}; labels kept on {:.1}% of frames",
                pct(&self.contacts_source),
                pct(&self.contacts_output),
                100.0 * self.contact_agreement
            ),
            format!(
                "planted toe speed (median, source's toe-contact frames): source {:.3} m/s, output {:.3} m/s",
                self.planted_toe_speed_source, self.planted_toe_speed_output
            ),
            format!(
                "floor: {} frames more than 1 cm below, lowest contact point's 1st percentile {:+.3} m; foot targets out of reach on {} frames",
                self.below_floor_frames, self.lowest_p1_m, self.unreachable_frames
            ),
        ]
    }
}

/// Mean joint-position error between two motions on skeletons with the same joint names
/// (matched by name), over frames `from..`: root-relative (each frame's root subtracted), and
/// in the world after one constant translation (the mean difference) is taken out. Metres.
pub fn position_error(a: (&Skeleton, &Motion), b: (&Skeleton, &Motion), from: usize) -> (f64, f64) {
    let pairs: Vec<(usize, usize)> =
        a.0.joints.iter().enumerate().filter_map(|(i, j)| b.0.joint_index(&j.name).map(|k| (i, k))).collect();
    let n = a.1.num_frames().min(b.1.num_frames());
    let mut rel = 0.0;
    let mut diffs = Vec::new();
    for f in from..n {
        let (pa, pb) = (a.0.forward_kinematics(a.1, f), b.0.forward_kinematics(b.1, f));
        for &(i, k) in &pairs {
            let (x, y) = (pa.positions[i], pb.positions[k]);
            rel += ((x - pa.positions[0]) - (y - pb.positions[0])).length();
            diffs.push(x - y);
        }
    }
    let count = diffs.len().max(1) as f64;
    let mean = diffs.iter().fold(Vec3::ZERO, |s, d| s + *d).scale(1.0 / count);
    let world = diffs.iter().map(|d| (*d - mean).length()).sum::<f64>() / count;
    (rel / count, world)
}

/// A bone of the output and the same bone of the source, each as (parent joint, child joint).
pub type BonePair<'a> = ((&'a str, &'a str), (&'a str, &'a str));

/// Per frame from `from`, the largest angle (degrees) between a limb bone of the output and the
/// same bone of the source: upper arm, forearm, thigh and shin of both sides, each bone given
/// as (parent joint, child joint) names in the output and the source.
pub fn bone_direction_error(
    out: (&Skeleton, &Motion),
    src: (&Skeleton, &Motion),
    bones: &[BonePair],
    from: usize,
) -> Result<Vec<f64>, String> {
    let idx = |s: &Skeleton, n: &str| s.joint_index(n).ok_or_else(|| format!("no joint '{n}'"));
    let mut pairs = Vec::new();
    for ((a0, a1), (b0, b1)) in bones {
        pairs.push(((idx(out.0, a0)?, idx(out.0, a1)?), (idx(src.0, b0)?, idx(src.0, b1)?)));
    }
    let n = out.1.num_frames().min(src.1.num_frames());
    let mut worst = Vec::with_capacity(n.saturating_sub(from));
    for f in from..n {
        let (po, ps) = (out.0.forward_kinematics(out.1, f), src.0.forward_kinematics(src.1, f));
        let mut w: f64 = 0.0;
        for &((a0, a1), (b0, b1)) in &pairs {
            let (u, v) = (po.positions[a1] - po.positions[a0], ps.positions[b1] - ps.positions[b0]);
            let c = (u.dot(v) / (u.length() * v.length()).max(1e-12)).clamp(-1.0, 1.0);
            w = w.max(c.acos().to_degrees());
        }
        worst.push(w);
    }
    Ok(worst)
}
