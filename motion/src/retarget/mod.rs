//! Retargeting: the motion of any humanoid BVH family onto the model's skeleton.
//!
//! Each model joint copies the rotation of one source joint *relative to the two reference
//! poses*: with `G` a joint's global rotation, the source's change from its reference,
//! `G_src(f) G_src(ref)^T`, is applied to the model joint's reference, `G_model(ref)`, so a
//! source standing in its reference pose gives the model in its own. Joints between mapped ones
//! (Hahne's `LowerBack`, `Neck1`) fold into the globals; model joints with no source follow their
//! parent. The root path is scaled by the leg-length ratio, the floor put at y = 0 and, unless
//! told otherwise, the feet kept planted where the source's are ([`feet`]). Every source frame
//! is kept, at the source's rate; [`Drops`] says which leading frames a dataset drops.

pub mod cli;
pub mod feet;
pub mod report;

use crate::bvh::Bvh;
use crate::math::{Mat3, Vec3};
use crate::profile::{Profile, ReferencePose};
use crate::skeleton::{FramePose, Motion, Skeleton};

/// The model's skeleton (names and bone lengths of `models/default`, metres) in its reference
/// pose, the T-pose frame 0 of the cmu-dance conversion (`data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh`).
pub const MODEL_REFERENCE_BVH: &str = include_str!("model-reference.bvh");

/// Joint rotations faster than this from one frame to the next, right after a reference frame,
/// are the conversion easing in from its reference pose, not motion (the DAZ conversion turns
/// joints 20-25 degrees a frame at 120 fps there; captured motion here stays under 6).
pub const EASE_IN_DEG_PER_S: f64 = 1200.0;
/// The longest ease-in looked for.
pub const EASE_IN_MAX_S: f64 = 0.1;

/// A skeleton to retarget onto, in its reference pose.
#[derive(Clone, Debug)]
pub struct Target {
    pub skeleton: Skeleton,
    /// Local rotations of the reference pose.
    pub reference: Vec<Mat3>,
    /// Left hip, right hip and a spine joint (the body's frame for an aligned reference).
    pub heading: [usize; 3],
}

impl Target {
    /// The model's skeleton and reference pose ([`MODEL_REFERENCE_BVH`]).
    ///
    /// # Errors
    /// Only if the embedded file were broken (a test reads it).
    pub fn model() -> Result<Target, String> {
        let bvh = Bvh::parse(MODEL_REFERENCE_BVH).map_err(|e| format!("the model's reference skeleton: {e}"))?;
        Target::from_bvh(&bvh, None)
    }

    /// A target from a BVH file: its skeleton (its profile's joints, metres) and its reference
    /// pose (the profile's reference frame, or frame 0).
    ///
    /// # Errors
    /// No profile matches, or the file has no frame.
    pub fn from_bvh(bvh: &Bvh, profile: Option<&'static Profile>) -> Result<Target, String> {
        let (skeleton, motion, profile) = read_source(bvh, profile)?;
        let f = profile.retarget.reference_frame.unwrap_or(0);
        if f >= motion.num_frames() {
            return Err(format!("the target needs its reference frame {f}, and has {} frames", motion.num_frames()));
        }
        let heading = heading_joints(&skeleton, profile)?;
        Ok(Target { reference: motion.frame_rotations(f).to_vec(), skeleton, heading })
    }
}

/// Leading frames a dataset drops, by reason (source frame indices).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Drops {
    /// The reference pose the conversion added.
    pub reference: Vec<usize>,
    /// Rows whose every channel is zero.
    pub zero_rows: Vec<usize>,
    /// The conversion easing from its reference pose into the motion.
    pub ease_in: Vec<usize>,
}

impl Drops {
    /// The first frame of motion: every frame before it is dropped.
    pub fn first_kept(&self) -> usize {
        self.reference.iter().chain(&self.zero_rows).chain(&self.ease_in).max().map_or(0, |&m| m + 1)
    }
}

/// What [`retarget`] does besides the copy.
#[derive(Clone, Copy, Debug)]
pub struct Options {
    /// Keep planted feet planted (false: `--plain`).
    pub feet: bool,
}

/// A retargeted clip: the motion on the target skeleton at the source's rate, every frame.
#[derive(Clone, Debug)]
pub struct Retargeted {
    pub skeleton: Skeleton,
    pub motion: Motion,
    /// The source as read (its kept joints, metres, its rate).
    pub source_skeleton: Skeleton,
    pub source_motion: Motion,
    pub profile: &'static str,
    /// The source family's terms (its profile's).
    pub licence: crate::profile::Licence,
    pub drops: Drops,
    /// Target leg length over the source's: the root path's scale.
    pub scale: f64,
    /// Metres the root was raised to put the floor at y = 0.
    pub floor_shift: f64,
    /// Target joints with no source joint (they follow their parent).
    pub unmapped: Vec<String>,
    /// The source's contact labels per frame (dropped frames: none planted).
    pub source_contacts: Vec<Vec<bool>>,
    /// Frames whose planted foot the correction could not reach (leg too short).
    pub unreachable: usize,
}

/// The source skeleton and motion of a BVH file in metres (profile detected unless given).
pub(crate) fn read_source(
    bvh: &Bvh,
    profile: Option<&'static Profile>,
) -> Result<(Skeleton, Motion, &'static Profile), String> {
    let p: &'static Profile = match profile {
        Some(p) => {
            p.check_joints(bvh).map_err(|e| e.to_string())?;
            p
        }
        None => Profile::detect(bvh).map_err(|e| e.to_string())?,
    };
    let unit = Profile { unit_m: p.file_unit_m(bvh), ..p.clone() };
    let (skel, motion) = Skeleton::from_bvh(bvh, &unit).map_err(|e| e.to_string())?;
    Ok((skel, motion, p))
}

fn heading_joints(skel: &Skeleton, p: &Profile) -> Result<[usize; 3], String> {
    let find = |n: &str| {
        let renamed = p.rename.iter().find(|r| r.0 == n).map_or(n, |r| r.1);
        skel.joint_index(renamed).ok_or_else(|| format!("profile '{}': heading joint '{n}' is missing", p.name))
    };
    Ok([find(p.heading[0])?, find(p.heading[1])?, find(p.heading[2])?])
}

/// For every target joint, the source joint whose rotation it copies.
fn joint_map(target: &Skeleton, source: &Skeleton, p: &Profile) -> Result<Vec<Option<usize>>, String> {
    let mut map = Vec::with_capacity(target.num_joints());
    for t in &target.joints {
        let named = p.retarget.map.iter().find(|m| m.0 == t.name).map(|m| m.1);
        let s = match named {
            Some(file_name) => {
                // The source skeleton carries the profile's renamed joint names.
                let renamed = p.rename.iter().find(|r| r.0 == file_name).map_or(file_name, |r| r.1);
                Some(source.joint_index(renamed).ok_or_else(|| {
                    format!(
                        "profile '{}' maps model joint '{}' to '{file_name}', which the file lacks or the profile drops",
                        p.name, t.name
                    )
                })?)
            }
            None => source.joint_index(&t.name),
        };
        map.push(s);
    }
    if map[0].is_none() {
        map[0] = Some(0);
    }
    Ok(map)
}

/// Global rotations and positions of a pose given by local rotations (root at the origin).
fn pose_of(skel: &Skeleton, locals: &[Mat3]) -> FramePose {
    let motion = Motion { fps: 1.0, root_pos: vec![Vec3::ZERO], rotations: locals.to_vec() };
    skel.forward_kinematics(&motion, 0)
}

/// The body's frame (x across the hips from right to left, y up the spine, z forward) in world
/// coordinates of a pose.
fn body_frame(pose: &FramePose, heading: [usize; 3]) -> Mat3 {
    let across = pose.positions[heading[0]] - pose.positions[heading[1]];
    let x = across.scale(1.0 / across.length().max(1e-12));
    let up = pose.positions[heading[2]] - pose.positions[0];
    let y = up - x.scale(x.dot(up));
    let y = y.scale(1.0 / y.length().max(1e-12));
    Mat3::from_cols(x, y, x.cross(y))
}

/// Whether `a` is `d` or one of its ancestors.
fn is_ancestor(skel: &Skeleton, a: usize, mut d: usize) -> bool {
    loop {
        if a == d {
            return true;
        }
        match skel.joints[d].parent {
            Some(p) => d = p,
            None => return false,
        }
    }
}

/// The point each target joint's bone aims at in a pose: its first child with a source joint
/// below its own, or, on a foot, the toe contact point.
fn bone_end(skel: &Skeleton, map: &[Option<usize>], src: &Skeleton, t: usize) -> Option<BoneEnd> {
    let ms = map[t]?;
    for (c, j) in skel.joints.iter().enumerate() {
        if j.parent == Some(t) {
            if let Some(sc) = map[c] {
                if sc != ms && is_ancestor(src, ms, sc) {
                    return Some(BoneEnd::Joint { target: c, source: sc });
                }
            }
        }
    }
    for toe in [1, 3] {
        let (tc, sc) = (skel.contacts.get(toe)?, src.contacts.get(toe)?);
        if tc.joint == t && is_ancestor(src, ms, sc.joint) {
            return Some(BoneEnd::Contact(toe));
        }
    }
    None
}

#[derive(Clone, Copy)]
enum BoneEnd {
    Joint { target: usize, source: usize },
    Contact(usize),
}

fn end_point(skel: &Skeleton, pose: &FramePose, end: BoneEnd, source: bool) -> Vec3 {
    match end {
        BoneEnd::Joint { target, source: s } => pose.positions[if source { s } else { target }],
        BoneEnd::Contact(k) => skel.contact_positions(pose)[k],
    }
}

/// The source's reference globals turned so that every mapped bone points where the target's
/// does in its reference pose: root by the body's frame, then each joint by the smallest swing,
/// parents first, unmapped joints keeping their reference rotation relative to the parent.
fn aligned_reference(
    src: &Skeleton,
    src_locals: &[Mat3],
    src_heading: [usize; 3],
    tgt: &Target,
    tgt_pose: &FramePose,
    map: &[Option<usize>],
) -> Vec<Mat3> {
    let rest = pose_of(src, src_locals);
    let mut locals = src_locals.to_vec();
    // Root: the source's body frame onto the target's.
    locals[0] = body_frame(tgt_pose, tgt.heading) * body_frame(&rest, src_heading).transpose() * rest.rotations[0];
    let ends: Vec<Option<(usize, BoneEnd)>> = (0..tgt.skeleton.num_joints())
        .map(|t| bone_end(&tgt.skeleton, map, src, t).and_then(|e| map[t].map(|s| (s, e))))
        .collect();
    for (t, end) in ends.iter().enumerate().skip(1) {
        let Some((s, end)) = *end else { continue };
        if s == 0 {
            continue;
        }
        let pose = pose_of(src, &locals);
        let want = end_point(&tgt.skeleton, tgt_pose, end, false) - tgt_pose.positions[t];
        let have = end_point(src, &pose, end, true) - pose.positions[s];
        let swing = Mat3::rotation_between(have, want);
        let parent = src.joints[s].parent.map_or(Mat3::IDENTITY, |p| pose.rotations[p]);
        // New global = swing * old global; back to a local rotation under the same parent.
        locals[s] = parent.transpose() * swing * pose.rotations[s];
    }
    pose_of(src, &locals).rotations
}

/// Thigh plus shin length, averaged over the two legs (the heel contact's joint is the ankle).
fn leg_length(skel: &Skeleton) -> Option<f64> {
    let mut sum = 0.0;
    for heel in [0, 2] {
        let ankle = skel.contacts.get(heel)?.joint;
        let knee = skel.joints[ankle].parent?;
        sum +=
            Vec3::from_array(skel.joints[ankle].offset).length() + Vec3::from_array(skel.joints[knee].offset).length();
    }
    Some(sum / 2.0).filter(|l| *l > 1e-6)
}

/// Leading frames to drop and a refusal for all-zero rows inside the clip.
pub fn find_drops(bvh: &Bvh, motion: &Motion, profile: &Profile) -> Result<Drops, String> {
    let n = bvh.num_frames;
    let zero = |f: usize| bvh.frame(f).iter().all(|&v| v == 0.0);
    let mut drops = Drops::default();
    let reference = profile.retarget.reference_frame.filter(|&r| r < n);
    let mut f = 0;
    while f < n {
        if Some(f) == reference {
            drops.reference.push(f);
        } else if zero(f) {
            drops.zero_rows.push(f);
        } else {
            break;
        }
        f += 1;
    }
    let inside: Vec<usize> = (f..n).filter(|&g| zero(g)).collect();
    if !inside.is_empty() {
        let shown: Vec<String> = inside.iter().take(10).map(|g| g.to_string()).collect();
        return Err(format!(
            "{} all-zero motion rows inside the clip (frames {}{}; motion starts at frame {f}): the file is broken",
            inside.len(),
            shown.join(", "),
            if inside.len() > 10 { ", ..." } else { "" }
        ));
    }
    if reference.is_some() {
        let limit = EASE_IN_DEG_PER_S.to_radians() / motion.fps;
        let max_frames = (EASE_IN_MAX_S * motion.fps).round() as usize;
        while f + 1 < n && drops.ease_in.len() < max_frames {
            let (a, b) = (motion.frame_rotations(f), motion.frame_rotations(f + 1));
            let fastest = a.iter().zip(b).skip(1).map(|(x, y)| x.angle_to(y)).fold(0.0, f64::max);
            if fastest <= limit {
                break;
            }
            drops.ease_in.push(f);
            f += 1;
        }
    }
    Ok(drops)
}

/// Retargets a parsed BVH (profile detected unless given) onto `target`.
///
/// # Errors
/// No profile matches, a mapped joint is missing, the file has no frame, or all-zero rows
/// inside the clip: each named.
pub fn retarget(
    bvh: &Bvh,
    profile: Option<&'static Profile>,
    target: &Target,
    opts: Options,
) -> Result<Retargeted, String> {
    let (src, src_motion, p) = read_source(bvh, profile)?;
    let n = src_motion.num_frames();
    if n == 0 {
        return Err("the file has no frames".into());
    }
    let drops = find_drops(bvh, &src_motion, p)?;
    let tgt = &target.skeleton;
    let map = joint_map(tgt, &src, p)?;
    let unmapped: Vec<String> =
        tgt.joints.iter().zip(&map).filter(|(_, m)| m.is_none()).map(|(j, _)| j.name.clone()).collect();
    let src_ref_locals: Vec<Mat3> = match p.retarget.reference_frame {
        Some(r) if r < n => src_motion.frame_rotations(r).to_vec(),
        Some(r) => return Err(format!("profile '{}' puts the reference pose at frame {r}; the file has {n}", p.name)),
        None => vec![Mat3::IDENTITY; src.num_joints()],
    };
    // The model's own family, joint for joint: the file's reference is the model's reference
    // (the same conversion), so rotations copy unchanged.
    let same_family =
        p.name == tgt.profile && map.iter().enumerate().all(|(t, m)| *m == src.joint_index(&tgt.joints[t].name));
    let tgt_ref_locals: Vec<Mat3> = if same_family {
        map.iter().map(|m| m.map_or(Mat3::IDENTITY, |s| src_ref_locals[s])).collect()
    } else {
        target.reference.clone()
    };
    let tgt_ref = pose_of(tgt, &tgt_ref_locals);
    let src_ref_globals = match (p.retarget.reference_pose, same_family) {
        (ReferencePose::Aligned, false) => {
            let heading = heading_joints(&src, p)?;
            aligned_reference(&src, &src_ref_locals, heading, target, &tgt_ref, &map)
        }
        _ => pose_of(&src, &src_ref_locals).rotations,
    };
    let scale = match (leg_length(tgt), leg_length(&src)) {
        (Some(a), Some(b)) => a / b,
        _ => 1.0,
    };

    let nt = tgt.num_joints();
    let mut rotations = Vec::with_capacity(n * nt);
    let mut root_pos = Vec::with_capacity(n);
    let mut globals = vec![Mat3::IDENTITY; nt];
    for f in 0..n {
        let pose = src.forward_kinematics(&src_motion, f);
        for t in 0..nt {
            let parent = tgt.joints[t].parent;
            let delta = match map[t] {
                Some(s) => pose.rotations[s] * src_ref_globals[s].transpose(),
                // Follows the parent: the parent's change from its reference.
                None => parent.map_or(Mat3::IDENTITY, |q| globals[q] * tgt_ref.rotations[q].transpose()),
            };
            globals[t] = delta * tgt_ref.rotations[t];
            rotations.push(match parent {
                Some(q) => globals[q].transpose() * globals[t],
                None => globals[t],
            });
        }
        root_pos.push(src_motion.root_pos[f].scale(scale));
    }
    let mut motion = Motion { fps: src_motion.fps, root_pos, rotations };

    let first = drops.first_kept();
    let mut source_contacts =
        if same_family && opts.feet { feet::labels_held(&src, &src_motion) } else { feet::labels(&src, &src_motion) };
    for l in source_contacts.iter_mut().take(first) {
        l.iter_mut().for_each(|c| *c = false);
    }
    let floor_shift = -feet::floor_height(tgt, &motion, &source_contacts, first);
    for r in &mut motion.root_pos {
        r.y += floor_shift;
    }
    let unreachable = if opts.feet { feet::plant(tgt, &mut motion, &source_contacts, first) } else { 0 };
    Ok(Retargeted {
        skeleton: tgt.clone(),
        motion,
        source_skeleton: src,
        source_motion: src_motion,
        profile: p.name,
        licence: p.licence,
        drops,
        scale,
        floor_shift,
        unmapped,
        source_contacts,
        unreachable,
    })
}
