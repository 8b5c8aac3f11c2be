//! Skeleton profiles (which joints the model uses, contact points, left/right pairs), the model
//! skeleton built from a BVH hierarchy, poses ([`Motion`]), forward kinematics, frame-rate
//! conversion and left/right mirroring.

use crate::bvh::{Bvh, Channel};
use crate::math::{Mat3, Quat, Vec3};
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

/// How left/right joint names pair up in a naming scheme.
#[derive(Clone, Copy, Debug)]
pub enum MirrorNaming {
    /// `lShldr` / `rShldr`: a lowercase l/r followed by an uppercase letter.
    LowerPrefix,
    /// `LeftArm` / `RightArm` and `LHipJoint` / `RHipJoint`.
    LeftRightPrefix,
    /// `Hand_L` / `Hand_R`.
    Suffix,
}

impl MirrorNaming {
    /// +1 for a left-side name, -1 for right, 0 for centre joints.
    pub fn side(self, name: &str) -> i8 {
        let upper_after = |s: &str, n: usize| s[n..].chars().next().is_some_and(|c| c.is_ascii_uppercase());
        let left = match self {
            MirrorNaming::LowerPrefix => (name.starts_with('l') && upper_after(name, 1)) || name.starts_with("left"),
            MirrorNaming::LeftRightPrefix => {
                name.starts_with("Left") || (name.starts_with('L') && upper_after(name, 1))
            }
            MirrorNaming::Suffix => name.ends_with("_L"),
        };
        if left {
            1
        } else if self.mirror_name(name) != name {
            -1
        } else {
            0
        }
    }

    pub fn mirror_name(self, name: &str) -> String {
        let upper_after = |s: &str, n: usize| s[n..].chars().next().is_some_and(|c| c.is_ascii_uppercase());
        match self {
            MirrorNaming::LowerPrefix => {
                if name.starts_with('l') && upper_after(name, 1) {
                    format!("r{}", &name[1..])
                } else if name.starts_with('r') && upper_after(name, 1) {
                    format!("l{}", &name[1..])
                } else if let Some(rest) = name.strip_prefix("left") {
                    format!("right{rest}")
                } else if let Some(rest) = name.strip_prefix("right") {
                    format!("left{rest}")
                } else {
                    name.to_string()
                }
            }
            MirrorNaming::LeftRightPrefix => {
                if let Some(rest) = name.strip_prefix("Left") {
                    format!("Right{rest}")
                } else if let Some(rest) = name.strip_prefix("Right") {
                    format!("Left{rest}")
                } else if name.starts_with('L') && upper_after(name, 1) {
                    format!("R{}", &name[1..])
                } else if name.starts_with('R') && upper_after(name, 1) {
                    format!("L{}", &name[1..])
                } else {
                    name.to_string()
                }
            }
            MirrorNaming::Suffix => {
                if let Some(rest) = name.strip_suffix("_L") {
                    format!("{rest}_R")
                } else if let Some(rest) = name.strip_suffix("_R") {
                    format!("{rest}_L")
                } else {
                    name.to_string()
                }
            }
        }
    }
}

/// A contact point: a joint, or the first End Site of a joint (toe tips on skeletons that have
/// no toe joint).
#[derive(Clone, Copy, Debug)]
pub struct ContactSpec {
    pub name: &'static str,
    pub joint: &'static str,
    pub end_site: bool,
}

/// Everything the pipeline needs to know about one family of BVH skeletons.
#[derive(Clone, Debug)]
pub struct Profile {
    pub name: &'static str,
    /// All of these joints must exist for [`Profile::detect`] to pick this profile.
    pub signature: &'static [&'static str],
    /// Length unit of the files, in metres.
    pub unit_m: f64,
    /// The joint whose global transform is the model's root (ancestors are folded into it).
    pub root: &'static str,
    /// Joints whose name contains one of these are dropped, with all their descendants.
    pub drop_containing: &'static [&'static str],
    /// Left heel, left toe, right heel, right toe (paper §3.1, C = 4).
    pub contacts: [ContactSpec; 4],
    /// Left and right hip joints and a spine joint: they define the facing direction.
    pub heading: [&'static str; 3],
    pub naming: MirrorNaming,
    /// File joint name -> the name it takes in the model skeleton (a profile file's `rename`),
    /// so a new source's clips join a dataset of the model's skeleton.
    pub rename: &'static [(&'static str, &'static str)],
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ProfileFile {
    name: String,
    unit_m: f64,
    root: String,
    #[serde(default)]
    drop_containing: Vec<String>,
    /// left_heel, left_toe, right_heel, right_toe: a joint, or `JOINT:end` for its first End Site.
    contacts: ContactsFile,
    heading: [String; 3],
    mirror: String,
    #[serde(default)]
    rename: std::collections::BTreeMap<String, String>,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ContactsFile {
    left_heel: String,
    left_toe: String,
    right_heel: String,
    right_toe: String,
}

/// A `'static` string for a profile read once per run (the built-in profiles are constants).
fn leak(s: String) -> &'static str {
    Box::leak(s.into_boxed_str())
}

const fn contact(name: &'static str, joint: &'static str, end_site: bool) -> ContactSpec {
    ContactSpec { name, joint, end_site }
}

/// The three skeletons of `../shared/data`.
pub const PROFILES: [Profile; 3] = [
    Profile {
        name: "cmu-dance",
        signature: &["hip", "abdomen", "lShldr", "lFoot"],
        unit_m: 0.01,
        root: "hip",
        drop_containing: &["Eye", "Thumb", "Index", "Mid", "Ring", "Pinky"],
        contacts: [
            contact("left_heel", "lFoot", false),
            contact("left_toe", "lFoot", true),
            contact("right_heel", "rFoot", false),
            contact("right_toe", "rFoot", true),
        ],
        heading: ["lThigh", "rThigh", "abdomen"],
        naming: MirrorNaming::LowerPrefix,
        rename: &[],
    },
    Profile {
        name: "cmu-hahne",
        signature: &["Hips", "LHipJoint", "LeftUpLeg", "LowerBack"],
        // CMU FAQ: 1 unit = (1.0 / 0.45) * 2.54 / 100 m.
        unit_m: (1.0 / 0.45) * 2.54 / 100.0,
        root: "Hips",
        drop_containing: &["FingerBase", "HandIndex", "Fingers", "Thumb"],
        contacts: [
            contact("left_heel", "LeftFoot", false),
            contact("left_toe", "LeftToeBase", false),
            contact("right_heel", "RightFoot", false),
            contact("right_toe", "RightToeBase", false),
        ],
        heading: ["LeftUpLeg", "RightUpLeg", "Spine1"],
        naming: MirrorNaming::LeftRightPrefix,
        rename: &[],
    },
    Profile {
        name: "bandai-namco",
        signature: &["joint_Root", "Hips", "UpperLeg_L", "Toes_R"],
        unit_m: 0.01,
        root: "Hips",
        drop_containing: &[],
        contacts: [
            contact("left_heel", "Foot_L", false),
            contact("left_toe", "Toes_L", false),
            contact("right_heel", "Foot_R", false),
            contact("right_toe", "Toes_R", false),
        ],
        heading: ["UpperLeg_L", "UpperLeg_R", "Spine"],
        naming: MirrorNaming::Suffix,
        rename: &[],
    },
];

impl Profile {
    /// A skeleton profile from a JSON file, so a new BVH family needs no code:
    ///
    /// ```json
    /// {"name": "studio", "unit_m": 0.01, "root": "Hips", "drop_containing": ["Finger"],
    ///  "contacts": {"left_heel": "LeftFoot", "left_toe": "LeftFoot:end",
    ///               "right_heel": "RightFoot", "right_toe": "RightFoot:end"},
    ///  "heading": ["LeftUpLeg", "RightUpLeg", "Spine"], "mirror": "left-right-prefix",
    ///  "rename": {"Hips": "hip", "Spine": "abdomen"}}
    /// ```
    ///
    /// `mirror` is `lower-prefix` (`lShldr`), `left-right-prefix` (`LeftArm`, `LHip`) or
    /// `suffix` (`Hand_L`). Read once per run: its strings live for the process.
    ///
    /// # Errors
    /// The file unreadable, malformed (serde names the field and the line), or a value out of
    /// range, named.
    pub fn from_file(path: &std::path::Path) -> Result<&'static Profile, SkeletonError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| SkeletonError(format!("profile {}: cannot read: {e}", path.display())))?;
        let f: ProfileFile =
            serde_json::from_str(&text).map_err(|e| SkeletonError(format!("profile {}: {e}", path.display())))?;
        let bad = |what: &str| SkeletonError(format!("profile {}: {what}", path.display()));
        if !(f.unit_m.is_finite() && f.unit_m > 0.0) {
            return Err(bad("unit_m must be a positive number of metres per file unit"));
        }
        let naming = match f.mirror.as_str() {
            "lower-prefix" => MirrorNaming::LowerPrefix,
            "left-right-prefix" => MirrorNaming::LeftRightPrefix,
            "suffix" => MirrorNaming::Suffix,
            _ => return Err(bad("mirror must be lower-prefix, left-right-prefix or suffix")),
        };
        if f.name.is_empty() || f.root.is_empty() {
            return Err(bad("name and root must not be empty"));
        }
        let contact = |name: &'static str, spec: String| {
            let (joint, end_site) = match spec.strip_suffix(":end") {
                Some(j) => (j.to_string(), true),
                None => (spec, false),
            };
            ContactSpec { name, joint: leak(joint), end_site }
        };
        let c = f.contacts;
        let [h0, h1, h2] = f.heading;
        let rename: Vec<(&'static str, &'static str)> = f.rename.into_iter().map(|(a, b)| (leak(a), leak(b))).collect();
        let root = leak(f.root);
        let profile = Profile {
            name: leak(f.name),
            signature: Box::leak(vec![root].into_boxed_slice()),
            unit_m: f.unit_m,
            root,
            drop_containing: Box::leak(f.drop_containing.into_iter().map(leak).collect::<Vec<_>>().into_boxed_slice()),
            contacts: [
                contact("left_heel", c.left_heel),
                contact("left_toe", c.left_toe),
                contact("right_heel", c.right_heel),
                contact("right_toe", c.right_toe),
            ],
            heading: [leak(h0), leak(h1), leak(h2)],
            naming,
            rename: Box::leak(rename.into_boxed_slice()),
        };
        Ok(Box::leak(Box::new(profile)))
    }

    /// Before a file is read with this profile: every joint it names, the file must have
    /// (all missing ones named at once).
    pub fn check_joints(&self, bvh: &Bvh) -> Result<(), SkeletonError> {
        let mut named: Vec<&str> = vec![self.root];
        named.extend(self.contacts.iter().map(|c| c.joint));
        named.extend(self.heading);
        named.extend(self.rename.iter().map(|r| r.0));
        let mut missing: Vec<&str> = named.into_iter().filter(|n| bvh.joint_index(n).is_none()).collect();
        missing.sort_unstable();
        missing.dedup();
        if missing.is_empty() {
            Ok(())
        } else {
            serr(format!("profile '{}' names joints this file lacks: {}", self.name, missing.join(", ")))
        }
    }

    pub fn by_name(name: &str) -> Option<&'static Profile> {
        PROFILES.iter().find(|p| p.name == name)
    }

    pub fn detect(bvh: &Bvh) -> Result<&'static Profile, SkeletonError> {
        PROFILES.iter().find(|p| p.signature.iter().all(|n| bvh.joint_index(n).is_some())).map_or_else(
            || {
                // Per known profile, the joints of its signature this file lacks.
                let lacks: Vec<String> = PROFILES
                    .iter()
                    .map(|p| {
                        let missing: Vec<&str> =
                            p.signature.iter().copied().filter(|n| bvh.joint_index(n).is_none()).collect();
                        format!("{} needs {}", p.name, missing.join(", "))
                    })
                    .collect();
                serr(format!(
                    "no skeleton profile matches this hierarchy (root '{}'): {}",
                    bvh.joints.first().map_or("", |j| j.name.as_str()),
                    lacks.join("; ")
                ))
            },
            Ok,
        )
    }

    /// Metres per unit of this file: the profile's unit, or 1 when the file is in metres already
    /// (the project's own BVH files: `stream.bvh`, rollouts, primers, decoded clips). Told by
    /// the leg, root to the first contact joint (a heel): 0.3 m to 3 m in one of the two units.
    pub fn file_unit_m(&self, bvh: &Bvh) -> f64 {
        let Some(mut j) = bvh.joint_index(self.contacts[0].joint) else { return self.unit_m };
        let mut leg = 0.0;
        while let Some(p) = bvh.joints[j].parent {
            let o = bvh.joints[j].offset;
            leg += (o[0] * o[0] + o[1] * o[1] + o[2] * o[2]).sqrt();
            j = p;
        }
        let plausible = |m: f64| (0.3..=3.0).contains(&m);
        if !plausible(leg * self.unit_m) && plausible(leg) {
            1.0
        } else {
            self.unit_m
        }
    }

    fn keeps(&self, name: &str) -> bool {
        !self.drop_containing.iter().any(|d| name.contains(d))
    }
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
