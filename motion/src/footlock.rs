//! Root locking: the root's horizontal path re-integrated from planted contact points.
//!
//! A network that predicts root displacement and limb rotations separately lets planted feet
//! slide a little (foot skating). This post-process moves the root so that, in every frame
//! whose contact points are labelled planted in it and in the frame before, their mean
//! horizontal position stays where it was: the stance foot carries the body, as in real
//! locomotion. Limb rotations are untouched (the servos of a fixed-base figure never see it);
//! only root translation changes, causally (one frame of look-back), so it runs while
//! streaming. A "planted" point that moves faster than `max_slide_mps` is taken as a wrong
//! label and left alone. With a trajectory imposed the root is the specification: callers do
//! not lock then.

use crate::math::Vec3;
use crate::skeleton::{Motion, Skeleton};

/// The default bound on the slide a lock may remove: twice the labelling threshold of the
/// data (contact = slower than 0.5 m/s).
pub const DEFAULT_MAX_SLIDE_MPS: f64 = 1.0;

/// Streaming state: the offset added to the root so far and the previous frame's (locked)
/// contact positions and labels.
#[derive(Clone, Debug, Default)]
pub struct RootLock {
    pub offset: Vec3,
    prev: Option<(Vec<Vec3>, Vec<bool>)>,
    pub max_slide_mps: f64,
    /// Frames moved, and the total horizontal distance removed (m).
    pub locked_frames: usize,
    pub removed_m: f64,
}

impl RootLock {
    pub fn new(max_slide_mps: f64) -> RootLock {
        RootLock { max_slide_mps, ..Default::default() }
    }

    /// Locks frame `t` of `motion` (frames before it already locked): adds the running offset
    /// to its root, then the shift that keeps its planted points in place.
    pub fn apply(&mut self, skel: &Skeleton, motion: &mut Motion, t: usize, planted: &[bool]) {
        let Some(root) = motion.root_pos.get_mut(t) else { return };
        *root = *root + self.offset;
        let pose = skel.forward_kinematics(motion, t);
        let mut points = skel.contact_positions(&pose);
        let (mut shift, mut n) = (Vec3::ZERO, 0usize);
        if let Some((prev_points, prev_planted)) = &self.prev {
            for k in 0..points.len().min(planted.len()).min(prev_points.len()) {
                if planted[k] && prev_planted.get(k).copied().unwrap_or(false) {
                    let d = prev_points[k] - points[k];
                    shift = shift + Vec3::new(d.x, 0.0, d.z);
                    n += 1;
                }
            }
        }
        if n > 0 {
            let shift = shift.scale(1.0 / n as f64);
            if shift.length() * motion.fps <= self.max_slide_mps {
                if let Some(root) = motion.root_pos.get_mut(t) {
                    *root = *root + shift;
                }
                self.offset = self.offset + shift;
                for p in &mut points {
                    *p = *p + shift;
                }
                self.locked_frames += 1;
                self.removed_m += shift.length();
            }
        }
        self.prev = Some((points, planted.to_vec()));
    }
}

impl RootLock {
    /// Frame `t` whose root is given (a planned path): the running offset only, so the path
    /// keeps its shape and stays continuous with the locked frames around it; its contact
    /// points become the ones the next locked frame holds to.
    pub fn carry(&mut self, skel: &Skeleton, motion: &mut Motion, t: usize, planted: &[bool]) {
        let Some(root) = motion.root_pos.get_mut(t) else { return };
        *root = *root + self.offset;
        let pose = skel.forward_kinematics(motion, t);
        self.prev = Some((skel.contact_positions(&pose), planted.to_vec()));
    }
}

/// Locks a whole motion; `planted[t][k]` is contact point k's label in frame t.
pub fn lock_root(skel: &Skeleton, motion: &mut Motion, planted: &[Vec<bool>], max_slide_mps: f64) -> RootLock {
    let mut lock = RootLock::new(max_slide_mps);
    for t in 0..motion.num_frames() {
        lock.apply(skel, motion, t, planted.get(t).map_or(&[][..], |p| p.as_slice()));
    }
    lock
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features;

    fn fixture() -> (Skeleton, Motion) {
        let text = include_str!("../../data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh");
        let clip = crate::clip_from_text(text).expect("fixture");
        (clip.skeleton, clip.motion)
    }

    fn horizontal_slide(skel: &Skeleton, m: &Motion, planted: &[Vec<bool>]) -> f64 {
        let pts: Vec<Vec<Vec3>> =
            (0..m.num_frames()).map(|t| skel.contact_positions(&skel.forward_kinematics(m, t))).collect();
        let (mut s, mut n) = (0.0, 0);
        for t in 1..pts.len() {
            for k in 0..pts[t].len() {
                if planted[t][k] && planted[t - 1][k] {
                    let d = pts[t][k] - pts[t - 1][k];
                    s += (d.x * d.x + d.z * d.z).sqrt() * m.fps;
                    n += 1;
                }
            }
        }
        s / n.max(1) as f64
    }

    #[test]
    fn a_root_drift_under_planted_feet_is_removed_and_limbs_are_untouched() {
        let (skel, clean) = fixture();
        let (raw, _) = features::encode(&skel, &clean);
        let planted = features::contact_flags(features::layout(&skel), &raw);
        // Skate: the root drifts 0.3 m/s sideways that the limbs do not explain.
        let mut skated = clean.clone();
        for (t, r) in skated.root_pos.iter_mut().enumerate() {
            r.x += 0.3 * t as f64 / clean.fps;
        }
        let before = horizontal_slide(&skel, &skated, &planted);
        let reference = horizontal_slide(&skel, &clean, &planted);
        let mut locked = skated.clone();
        let lock = lock_root(&skel, &mut locked, &planted, DEFAULT_MAX_SLIDE_MPS);
        let after = horizontal_slide(&skel, &locked, &planted);
        println!(
            "slide: clean {reference:.3} m/s, skated {before:.3}, locked {after:.3}; {} frames locked",
            lock.locked_frames
        );
        assert!(before > reference + 0.2, "the drift skates: {before} vs {reference}");
        assert!(after < 0.5 * reference, "locking removes the slide of planted points: {after} vs {reference}");
        assert_eq!(locked.rotations, skated.rotations, "rotations are untouched");
        assert!(locked.root_pos.iter().zip(&skated.root_pos).all(|(a, b)| a.y == b.y), "height is untouched");
        // Causal: locking a prefix gives the same frames as locking the whole clip.
        let mut prefix = skated.clone();
        prefix.root_pos.truncate(100);
        prefix.rotations.truncate(100 * skel.num_joints());
        lock_root(&skel, &mut prefix, &planted[..100], DEFAULT_MAX_SLIDE_MPS);
        assert_eq!(prefix.root_pos[..], locked.root_pos[..100]);
    }

    #[test]
    fn fast_planted_points_are_taken_as_wrong_labels() {
        let (skel, clean) = fixture();
        let mut fast = clean.clone();
        for (t, r) in fast.root_pos.iter_mut().enumerate() {
            r.z += 3.0 * t as f64 / clean.fps;
        }
        let all = vec![vec![true; skel.contacts.len()]; fast.num_frames()];
        let mut locked = fast.clone();
        let lock = lock_root(&skel, &mut locked, &all, DEFAULT_MAX_SLIDE_MPS);
        // 3 m/s is beyond the bound in (nearly) every frame: the root keeps its path.
        assert!(lock.locked_frames < fast.num_frames() / 10, "{} frames locked", lock.locked_frames);
    }
}
