//! Skeleton profiles (which joints the model uses, contact points, left/right pairs), the model
//! skeleton built from a BVH hierarchy, poses ([`Motion`]), forward kinematics, frame-rate
//! conversion and left/right mirroring.

use crate::bvh::{Bvh, Channel};
use crate::math::{Mat3, Quat, Vec3};
pub use crate::profile::{ContactSpec, MirrorNaming, Profile, PROFILES};
use serde::{Deserialize, Serialize};
use std::fmt;

/// The frame rate every motion is converted to before feature extraction.
pub const MODEL_FPS: f64 = 30.0;

/// The reflection of the world used for mirroring: x -> -x (y is up, so this swaps left and
/// right for a character facing +z).
pub const WORLD_MIRROR: [f64; 3] = [-1.0, 1.0, 1.0];

#[derive(Debug, Clone, PartialEq)]
pub struct SkeletonError(pub String);

impl fmt::Display for SkeletonError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "skeleton: {}", self.0)
    }
}
impl std::error::Error for SkeletonError {}

fn serr<T>(m: impl Into<String>) -> Result<T, SkeletonError> {
    Err(SkeletonError(m.into()))
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Joint {
    pub name: String,
    pub parent: Option<usize>,
    /// Offset from the parent in metres, in the parent's frame.
    pub offset: [f64; 3],
    /// Rotation axes in the source file's channel order (0 = X, 1 = Y, 2 = Z).
    pub euler_order: [usize; 3],
    /// End Sites plus the offsets of dropped children (fingers, eyes), for drawing.
    pub end_sites: Vec<[f64; 3]>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContactPoint {
    pub name: String,
    pub joint: usize,
    /// Offset in the joint's frame, metres (zero for the joint itself).
    pub offset: [f64; 3],
}

/// The skeleton the model sees: joints in parent-before-child order, root first.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Skeleton {
    pub profile: String,
    pub joints: Vec<Joint>,
    pub contacts: Vec<ContactPoint>,
    /// Left/right partner of each joint (itself for centre joints).
    pub mirror_pair: Vec<usize>,
    /// Partner of each contact point.
    pub contact_pair: Vec<usize>,
    /// Diagonal of the local reflection `S_j` of each joint used by mirroring (see [`mirror`]).
    pub mirror_signs: Vec<[f64; 3]>,
    /// The root's forward axis in its own frame (unit, from the rest pose).
    pub forward_local: [f64; 3],
}

/// A motion on a [`Skeleton`]: root position (metres, world) and rotations per frame. The root
/// rotation is global; every other rotation is local to its parent.
#[derive(Clone, Debug, PartialEq)]
pub struct Motion {
    pub fps: f64,
    pub root_pos: Vec<Vec3>,
    /// `rotations[frame * joints + joint]`.
    pub rotations: Vec<Mat3>,
}

impl Motion {
    pub fn num_frames(&self) -> usize {
        self.root_pos.len()
    }

    pub fn num_joints(&self) -> usize {
        self.rotations.len().checked_div(self.num_frames()).unwrap_or(0)
    }

    pub fn frame_rotations(&self, f: usize) -> &[Mat3] {
        let j = self.num_joints();
        &self.rotations[f * j..(f + 1) * j]
    }

    /// Frames `start..end` as a new motion.
    pub fn slice(&self, start: usize, end: usize) -> Motion {
        let j = self.num_joints();
        Motion {
            fps: self.fps,
            root_pos: self.root_pos[start..end].to_vec(),
            rotations: self.rotations[start * j..end * j].to_vec(),
        }
    }
}

/// Global transforms of one frame.
#[derive(Clone, Debug)]
pub struct FramePose {
    pub rotations: Vec<Mat3>,
    pub positions: Vec<Vec3>,
}

/// Full forward kinematics of a BVH frame in file units, every joint, all channels honoured.
pub fn bvh_frame_globals(bvh: &Bvh, frame: usize) -> FramePose {
    let values = bvh.frame(frame);
    let n = bvh.joints.len();
    let mut rotations: Vec<Mat3> = Vec::with_capacity(n);
    let mut positions: Vec<Vec3> = Vec::with_capacity(n);
    for j in &bvh.joints {
        let (local_t, local_r) = bvh_local(j, values);
        let (r, p) = match j.parent {
            Some(p) => (rotations[p] * local_r, positions[p] + rotations[p].mul_vec(local_t)),
            None => (local_r, local_t),
        };
        rotations.push(r);
        positions.push(p);
    }
    FramePose { rotations, positions }
}

/// Local translation and rotation of one BVH joint from its channel values. Position channels
/// replace the OFFSET (the convention of every exporter that writes them on non-root joints).
fn bvh_local(j: &crate::bvh::BvhJoint, values: &[f64]) -> (Vec3, Mat3) {
    let mut t = j.offset;
    let mut has_pos = false;
    let mut r = Mat3::IDENTITY;
    for (k, c) in j.channels.iter().enumerate() {
        let v = values[j.channel_start + k];
        match c.axis() {
            (a, false) => {
                if !has_pos {
                    t = [0.0; 3];
                    has_pos = true;
                }
                t[a] = v;
            }
            (a, true) => r = r * Mat3::axis_rotation(a, v.to_radians()),
        }
    }
    (Vec3::from_array(t), r)
}

impl Skeleton {
    pub fn num_joints(&self) -> usize {
        self.joints.len()
    }

    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Builds the model skeleton and the 30 fps-or-source-rate motion of a BVH file.
    /// The motion keeps the file's frame rate; see [`resample`].
    pub fn from_bvh(bvh: &Bvh, profile: &Profile) -> Result<(Skeleton, Motion), SkeletonError> {
        let root_src = bvh
            .joint_index(profile.root)
            .ok_or_else(|| SkeletonError(format!("profile '{}' needs root joint '{}'", profile.name, profile.root)))?;
        // Kept joints: the root and its descendants whose names pass the drop filter and whose
        // parent is kept. BVH order is depth-first, so parents come first.
        let mut src_to_model: Vec<Option<usize>> = vec![None; bvh.joints.len()];
        let mut joints: Vec<Joint> = Vec::new();
        let mut sources: Vec<usize> = Vec::new();
        let u = profile.unit_m;
        let scale = |o: [f64; 3]| [o[0] * u, o[1] * u, o[2] * u];
        for (i, j) in bvh.joints.iter().enumerate() {
            let parent_model = j.parent.and_then(|p| src_to_model[p]);
            let is_root = i == root_src;
            if !(is_root || (parent_model.is_some() && profile.keeps(&j.name))) {
                // A dropped direct child of a kept joint becomes an End Site (for drawing).
                if let Some(p) = parent_model {
                    let first =
                        if bvh.num_frames > 0 { bvh_local(j, bvh.frame(0)).0 } else { Vec3::from_array(j.offset) };
                    joints[p].end_sites.push(scale(first.to_array()));
                }
                continue;
            }
            let euler_order = j
                .rotation_order()
                .ok_or_else(|| SkeletonError(format!("joint '{}' needs three distinct rotation channels", j.name)))?;
            // Non-root joints with position channels: their translation is the offset. Take it
            // from the first frame; the round-trip test measures anything this loses.
            let offset = if is_root {
                [0.0; 3]
            } else if bvh.num_frames > 0 {
                scale(bvh_local(j, bvh.frame(0)).0.to_array())
            } else {
                scale(j.offset)
            };
            src_to_model[i] = Some(joints.len());
            joints.push(Joint {
                name: j.name.clone(),
                parent: if is_root { None } else { parent_model },
                offset,
                euler_order,
                end_sites: j.end_sites.iter().map(|&o| scale(o)).collect(),
            });
            sources.push(i);
        }
        let find = |name: &str| {
            joints.iter().position(|j| j.name == name).ok_or_else(|| {
                SkeletonError(format!("profile '{}' needs joint '{name}', which is missing or dropped", profile.name))
            })
        };
        let mut contacts = Vec::new();
        for c in &profile.contacts {
            let joint = find(c.joint)?;
            let offset = if c.end_site {
                *joints[joint].end_sites.first().ok_or_else(|| {
                    SkeletonError(format!("contact '{}' needs an End Site on joint '{}'", c.name, c.joint))
                })?
            } else {
                [0.0; 3]
            };
            contacts.push(ContactPoint { name: c.name.to_string(), joint, offset });
        }
        let mut mirror_pair = Vec::new();
        for j in &joints {
            let m = profile.naming.mirror_name(&j.name);
            mirror_pair
                .push(find(&m).map_err(|_| SkeletonError(format!("joint '{}' has no mirror partner '{m}'", j.name)))?);
        }
        let contact_pair = vec![2, 3, 0, 1];

        // Facing direction in the root frame: (left hip - right hip) x up, from the rest pose.
        let rest = rest_positions(&joints);
        let [lh, rh, sp] = [find(profile.heading[0])?, find(profile.heading[1])?, find(profile.heading[2])?];
        let across = rest[lh] - rest[rh];
        let up = rest[sp] - rest[0];
        let fwd = across.cross(up);
        if fwd.length() < 1e-9 {
            return serr("hip and spine joints are collinear in the rest pose; cannot define a facing direction");
        }
        let forward_local = fwd.scale(1.0 / fwd.length()).to_array();

        let mut skel = Skeleton {
            profile: profile.name.to_string(),
            joints,
            contacts,
            mirror_pair,
            contact_pair,
            mirror_signs: Vec::new(),
            forward_local,
        };
        skel.mirror_signs = mirror_signs(&skel);
        // The model's names last: mirroring and the profile's own names are the file's.
        for j in &mut skel.joints {
            if let Some((_, to)) = profile.rename.iter().find(|(from, _)| *from == j.name) {
                j.name = to.to_string();
            }
        }

        // The motion: global root transform (folding in any ancestors), local rotations from
        // the channels of every other kept joint.
        let nj = skel.joints.len();
        let mut root_pos = Vec::with_capacity(bvh.num_frames);
        let mut rotations = Vec::with_capacity(bvh.num_frames * nj);
        for f in 0..bvh.num_frames {
            let values = bvh.frame(f);
            let needs_fk = bvh.joints[root_src].parent.is_some();
            let (rp, rr) = if needs_fk {
                let g = bvh_frame_globals(bvh, f);
                (g.positions[root_src], g.rotations[root_src])
            } else {
                bvh_local(&bvh.joints[root_src], values)
            };
            root_pos.push(rp.scale(u));
            rotations.push(rr);
            for &s in &sources[1..] {
                rotations.push(bvh_local(&bvh.joints[s], values).1);
            }
        }
        let fps = snap_fps(1.0 / bvh.frame_time);
        Ok((skel, Motion { fps, root_pos, rotations }))
    }

    /// Global rotations and positions of every joint of one frame.
    pub fn forward_kinematics(&self, motion: &Motion, frame: usize) -> FramePose {
        let local = motion.frame_rotations(frame);
        let mut rotations: Vec<Mat3> = Vec::with_capacity(self.joints.len());
        let mut positions: Vec<Vec3> = Vec::with_capacity(self.joints.len());
        for (i, j) in self.joints.iter().enumerate() {
            match j.parent {
                None => {
                    rotations.push(local[i]);
                    positions.push(motion.root_pos[frame]);
                }
                Some(p) => {
                    rotations.push(rotations[p] * local[i]);
                    positions.push(positions[p] + rotations[p].mul_vec(Vec3::from_array(j.offset)));
                }
            }
        }
        FramePose { rotations, positions }
    }

    /// World positions of the contact points for a frame's global pose.
    pub fn contact_positions(&self, pose: &FramePose) -> Vec<Vec3> {
        self.contacts
            .iter()
            .map(|c| pose.positions[c.joint] + pose.rotations[c.joint].mul_vec(Vec3::from_array(c.offset)))
            .collect()
    }

    /// World position of every End Site of a frame, with the joint it hangs from.
    pub fn end_site_positions(&self, pose: &FramePose) -> Vec<(usize, Vec3)> {
        let mut out = Vec::new();
        for (i, j) in self.joints.iter().enumerate() {
            for o in &j.end_sites {
                out.push((i, pose.positions[i] + pose.rotations[i].mul_vec(Vec3::from_array(*o))));
            }
        }
        out
    }

    /// The skeleton as a BVH file: root with 6 channels, other joints with 3 rotation channels in
    /// the source order, angles in degrees, lengths in metres.
    pub fn to_bvh(&self, motion: &Motion) -> Bvh {
        let mut joints = Vec::new();
        let mut start = 0;
        for j in &self.joints {
            let mut channels = Vec::new();
            if j.parent.is_none() {
                channels.extend([Channel::Xposition, Channel::Yposition, Channel::Zposition]);
            }
            for a in j.euler_order {
                channels.push([Channel::Xrotation, Channel::Yrotation, Channel::Zrotation][a]);
            }
            let n = channels.len();
            joints.push(crate::bvh::BvhJoint {
                name: j.name.clone(),
                parent: j.parent,
                offset: j.offset,
                channels,
                channel_start: start,
                end_sites: j.end_sites.clone(),
            });
            start += n;
        }
        let mut data = Vec::with_capacity(motion.num_frames() * start);
        for f in 0..motion.num_frames() {
            data.extend(self.bvh_frame(motion, f));
        }
        Bvh { joints, frame_time: 1.0 / motion.fps, num_frames: motion.num_frames(), motion: data }
    }

    /// Frame `f` of `motion` as BVH channel values (root position, then each joint's Euler
    /// angles in degrees in its own channel order), as [`Skeleton::to_bvh`] writes them.
    pub fn bvh_frame(&self, motion: &Motion, f: usize) -> Vec<f64> {
        let mut data = Vec::with_capacity(3 + 3 * self.joints.len());
        data.extend(motion.root_pos[f].to_array());
        for (j, r) in self.joints.iter().zip(motion.frame_rotations(f)) {
            data.extend(r.to_euler(j.euler_order).map(f64::to_degrees));
        }
        data
    }
}

/// Rest-pose (all rotations identity) position of every joint relative to the root.
fn rest_positions(joints: &[Joint]) -> Vec<Vec3> {
    let mut out: Vec<Vec3> = Vec::with_capacity(joints.len());
    for j in joints {
        let p = match j.parent {
            Some(p) => out[p] + Vec3::from_array(j.offset),
            None => Vec3::ZERO,
        };
        out.push(p);
    }
    out
}

/// Frame rates within 0.1% of an integer are taken as that integer: files store the frame time
/// rounded (0.00833333 for 120 fps), and exact rates keep 120 -> 30 fps an exact decimation.
pub fn snap_fps(fps: f64) -> f64 {
    let r = fps.round();
    if r > 0.0 && (fps - r).abs() < 1e-3 * r {
        r
    } else {
        fps
    }
}

/// Converts a motion to `fps`: rotations by slerp, root positions by linear interpolation,
/// sampled at `k / fps` seconds for every k inside the source's duration.
pub fn resample(motion: &Motion, fps: f64) -> Motion {
    let n = motion.num_frames();
    let nj = motion.num_joints();
    if n == 0 || (motion.fps - fps).abs() < 1e-9 {
        return Motion { fps, ..motion.clone() };
    }
    let step = motion.fps / fps;
    let count = (((n - 1) as f64) / step + 1e-9).floor() as usize + 1;
    let mut root_pos = Vec::with_capacity(count);
    let mut rotations = Vec::with_capacity(count * nj);
    for k in 0..count {
        let t = k as f64 * step;
        let i = (t.floor() as usize).min(n - 1);
        let a = t - i as f64;
        if a < 1e-9 || i + 1 >= n {
            root_pos.push(motion.root_pos[i]);
            rotations.extend_from_slice(motion.frame_rotations(i));
        } else {
            root_pos.push(motion.root_pos[i].lerp(motion.root_pos[i + 1], a));
            let (r0, r1) = (motion.frame_rotations(i), motion.frame_rotations(i + 1));
            for j in 0..nj {
                let q = Quat::from_mat3(&r0[j]).slerp(Quat::from_mat3(&r1[j]), a);
                rotations.push(q.to_mat3());
            }
        }
    }
    Motion { fps, root_pos, rotations }
}

/// Chooses, for every joint, the axis reflection `S_j` (diag with one -1) that maps the rest
/// offsets of its descendants onto those of its partner's descendants. Descendants are compared
/// level by level (children first) so that a joint is judged by what its own rotation moves;
/// a joint with nothing off-axis below it inherits its parent's choice.
fn mirror_signs(s: &Skeleton) -> Vec<[f64; 3]> {
    let n = s.joints.len();
    let candidates: [[f64; 3]; 3] = [[-1.0, 1.0, 1.0], [1.0, -1.0, 1.0], [1.0, 1.0, -1.0]];
    let children: Vec<Vec<usize>> =
        (0..n).map(|p| (0..n).filter(|&c| s.joints[c].parent == Some(p)).collect()).collect();
    let mut out: Vec<[f64; 3]> = Vec::with_capacity(n);
    for j in 0..n {
        let partner = s.mirror_pair[j];
        // Points below j (relative to j) paired with the points below its partner, by level.
        let mut level_j: Vec<(usize, Vec3)> = vec![(j, Vec3::ZERO)];
        let mut level_p: Vec<(usize, Vec3)> = vec![(partner, Vec3::ZERO)];
        let mut alive: Vec<usize> = (0..3).collect();
        let scale = s.joints.iter().map(|j| Vec3::from_array(j.offset).length()).fold(0.0, f64::max).max(1e-9);
        let tol = 1e-3 * scale;
        while alive.len() > 1 && !level_j.is_empty() {
            let mut pts_j = Vec::new();
            let mut pts_p = Vec::new();
            let mut next_j = Vec::new();
            let mut next_p = Vec::new();
            for (&(a, pa), &(b, pb)) in level_j.iter().zip(&level_p) {
                for (k, o) in s.joints[a].end_sites.iter().enumerate() {
                    pts_j.push(pa + Vec3::from_array(*o));
                    pts_p.push(pb + Vec3::from_array(s.joints[b].end_sites.get(k).copied().unwrap_or(*o)));
                }
                for &c in &children[a] {
                    let pc = s.mirror_pair[c];
                    let qa = pa + Vec3::from_array(s.joints[c].offset);
                    let qb = pb + Vec3::from_array(s.joints[pc].offset);
                    pts_j.push(qa);
                    pts_p.push(qb);
                    next_j.push((c, qa));
                    next_p.push((pc, qb));
                }
            }
            let error = |d: &[f64; 3]| -> f64 {
                pts_j
                    .iter()
                    .zip(&pts_p)
                    .map(|(a, b)| (Vec3::new(a.x * d[0], a.y * d[1], a.z * d[2]) - *b).length())
                    .fold(0.0, f64::max)
            };
            let errs: Vec<f64> = alive.iter().map(|&c| error(&candidates[c])).collect();
            let best = errs.iter().copied().fold(f64::INFINITY, f64::min);
            let keep: Vec<usize> = alive.iter().zip(&errs).filter(|(_, &e)| e <= best + tol).map(|(&c, _)| c).collect();
            alive = keep;
            level_j = next_j;
            level_p = next_p;
        }
        let inherited = s.joints[j].parent.map_or(WORLD_MIRROR, |p| out[p]);
        let choice = alive
            .iter()
            .map(|&c| candidates[c])
            .find(|c| *c == inherited)
            .or_else(|| alive.first().map(|&c| candidates[c]))
            .unwrap_or(inherited);
        out.push(choice);
    }
    out
}

/// Left/right mirror of a motion: the world is reflected by [`WORLD_MIRROR`] and every joint
/// takes its partner's motion. With `S_j` the local reflection of joint j, the mirrored local
/// rotation is `S_parent(j) * R_pair(j) * S_j` (for the root `M * R * S_root`), which keeps every
/// bone on its partner's mirrored path. Mirroring twice is the identity.
pub fn mirror(skel: &Skeleton, motion: &Motion) -> Motion {
    let nj = skel.num_joints();
    let m = Mat3::diag(WORLD_MIRROR);
    let mut rotations = Vec::with_capacity(motion.rotations.len());
    for f in 0..motion.num_frames() {
        let r = motion.frame_rotations(f);
        for j in 0..nj {
            let left = skel.joints[j].parent.map_or(m, |p| Mat3::diag(skel.mirror_signs[p]));
            rotations.push(left * r[skel.mirror_pair[j]] * Mat3::diag(skel.mirror_signs[j]));
        }
    }
    let root_pos = motion.root_pos.iter().map(|p| Vec3::new(-p.x, p.y, p.z)).collect();
    Motion { fps: motion.fps, root_pos, rotations }
}

/// Drops leading frames in the rest pose (every non-root joint within 10 degrees of its rest
/// orientation), such as the T-pose frame that starts each cmu-dance clip: a jump from the
/// rest pose into the dance is not motion the model should learn. Returns the motion and how many frames
/// were dropped; a clip that is all rest pose is left as it is.
pub fn drop_leading_rest_frames(motion: &Motion) -> (Motion, usize) {
    // Rotation angle from the trace: cos(angle) = (tr R - 1) / 2.
    let near_identity = |r: &Mat3| (r.m[0][0] + r.m[1][1] + r.m[2][2] - 1.0) / 2.0 > 10f64.to_radians().cos();
    let is_rest = |f: usize| motion.frame_rotations(f).iter().skip(1).all(near_identity);
    let n = (0..motion.num_frames()).take_while(|&f| is_rest(f)).count();
    if n == 0 || n == motion.num_frames() {
        return (motion.clone(), 0);
    }
    (motion.slice(n, motion.num_frames()), n)
}
