//! Skeleton profiles: which joints of a BVH family the model uses, its unit, contact points,
//! heading joints, left/right naming and how it maps onto the model's skeleton for retargeting;
//! the built-in families and the JSON profile file that describes any other.

use crate::bvh::Bvh;
use crate::skeleton::SkeletonError;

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
    /// How `retarget` copies this family's motion onto the model's skeleton.
    pub retarget: RetargetSpec,
    /// The terms the files of this family come under; datasets and model cards carry them.
    pub licence: Licence,
}

/// The licence of a family's files, as a dataset records it for every source.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Licence {
    pub terms: &'static str,
    /// Whether a model trained on the files may be used commercially; `None`: not stated.
    pub commercial: Option<bool>,
}

impl Licence {
    /// The CMU Graphics Lab Motion Capture Database's terms.
    pub const CMU: Licence = Licence {
        terms: "CMU Graphics Lab Motion Capture Database (mocap.cs.cmu.edu): free for research and commercial use, not to be resold as data",
        commercial: Some(true),
    };
    pub const BANDAI_NAMCO: Licence = Licence {
        terms: "Bandai Namco Research Motion Dataset: CC BY-NC 4.0 (non-commercial; a model trained on it must say so)",
        commercial: Some(false),
    };
    /// A profile file that names no licence.
    pub const UNSTATED: Licence = Licence { terms: "not stated (the profile file has no licence)", commercial: None };
}

/// Which pose of a family's files is its reference (the pose whose joint rotations count as
/// "none" when rotations are copied onto the model) and which joint drives each model joint.
#[derive(Clone, Copy, Debug)]
pub struct RetargetSpec {
    /// Model joint -> this family's joint whose rotation it copies. Model joints not named here
    /// take the joint of the same name (after `rename`), or follow their parent.
    pub map: &'static [(&'static str, &'static str)],
    /// The frame that holds the reference pose (a T-pose the conversion added: frame 0 of the
    /// CMU conversions), or `None` for the zero-rotation pose.
    pub reference_frame: Option<usize>,
    pub reference_pose: ReferencePose,
}

/// How the source's reference pose relates to the model's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReferencePose {
    /// The same calibration pose as the model's reference (the T-pose frame 0 of the CMU
    /// conversions): rotations are copied relative to the two reference poses as they are.
    Model,
    /// Any pose: the source's reference is first turned so that each mapped bone points where
    /// the model's reference bone points, so the copy keeps every bone's world direction.
    Aligned,
}

impl RetargetSpec {
    pub const SAME_NAMES: RetargetSpec =
        RetargetSpec { map: &[], reference_frame: None, reference_pose: ReferencePose::Aligned };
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
    #[serde(default)]
    retarget: Option<RetargetFile>,
    #[serde(default)]
    licence: Option<LicenceFile>,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct LicenceFile {
    terms: String,
    commercial: bool,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RetargetFile {
    /// Model joint -> file joint.
    #[serde(default)]
    map: std::collections::BTreeMap<String, String>,
    #[serde(default)]
    reference_frame: Option<usize>,
    /// `model` or `aligned` (the default).
    #[serde(default)]
    reference_pose: Option<String>,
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
        // The model's own family: joint names as they are, frame 0 the conversion's T-pose.
        retarget: RetargetSpec { map: &[], reference_frame: Some(0), reference_pose: ReferencePose::Model },
        licence: Licence::CMU,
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
        // Matched on the 40 takes that are in both CMU conversions: the spine by rotation
        // (LowerBack and Neck1 fold into the joints above them), LHipJoint in lButtock's place.
        retarget: RetargetSpec {
            map: &[
                ("hip", "Hips"),
                ("abdomen", "Spine"),
                ("chest", "Spine1"),
                ("neck", "Neck"),
                ("head", "Head"),
                ("rCollar", "RightShoulder"),
                ("rShldr", "RightArm"),
                ("rForeArm", "RightForeArm"),
                ("rHand", "RightHand"),
                ("lCollar", "LeftShoulder"),
                ("lShldr", "LeftArm"),
                ("lForeArm", "LeftForeArm"),
                ("lHand", "LeftHand"),
                ("rButtock", "RHipJoint"),
                ("rThigh", "RightUpLeg"),
                ("rShin", "RightLeg"),
                ("rFoot", "RightFoot"),
                ("lButtock", "LHipJoint"),
                ("lThigh", "LeftUpLeg"),
                ("lShin", "LeftLeg"),
                ("lFoot", "LeftFoot"),
            ],
            reference_frame: Some(0),
            reference_pose: ReferencePose::Model,
        },
        licence: Licence::CMU,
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
        // No reference frame, and its zero-rotation pose lays every bone along x: the
        // reference is aligned bone by bone to the model's. No hip joint: the buttocks follow
        // the pelvis.
        retarget: RetargetSpec {
            map: &[
                ("hip", "Hips"),
                ("abdomen", "Spine"),
                ("chest", "Chest"),
                ("neck", "Neck"),
                ("head", "Head"),
                ("rCollar", "Shoulder_R"),
                ("rShldr", "UpperArm_R"),
                ("rForeArm", "LowerArm_R"),
                ("rHand", "Hand_R"),
                ("lCollar", "Shoulder_L"),
                ("lShldr", "UpperArm_L"),
                ("lForeArm", "LowerArm_L"),
                ("lHand", "Hand_L"),
                ("rThigh", "UpperLeg_R"),
                ("rShin", "LowerLeg_R"),
                ("rFoot", "Foot_R"),
                ("lThigh", "UpperLeg_L"),
                ("lShin", "LowerLeg_L"),
                ("lFoot", "Foot_L"),
            ],
            reference_frame: None,
            reference_pose: ReferencePose::Aligned,
        },
        licence: Licence::BANDAI_NAMCO,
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
    ///  "rename": {"Hips": "hip", "Spine": "abdomen"},
    ///  "retarget": {"map": {"hip": "Hips", "abdomen": "Spine", "lThigh": "LeftUpLeg"},
    ///               "reference_frame": 0, "reference_pose": "aligned"},
    ///  "licence": {"terms": "our studio's captures, all rights reserved", "commercial": true}}
    /// ```
    ///
    /// `retarget` (optional) says how `tedi-data retarget` copies the motion onto the model's
    /// skeleton: `map` (model joint -> file joint; unnamed model joints take the file joint of
    /// the same name, or follow their parent), `reference_frame` (the frame holding the
    /// reference pose; absent: the zero-rotation pose), `reference_pose`: `model` when that pose
    /// is the model's own reference (the CMU conversions' T-pose), `aligned` (the default) to
    /// turn it bone by bone onto the model's first.
    ///
    /// `licence` (optional): the terms of the files and whether a model trained on them may be
    /// used commercially; datasets list it per source and `export-model` puts it in the model
    /// card (absent: "not stated").
    ///
    /// `mirror` is `lower-prefix` (`lShldr`), `left-right-prefix` (`LeftArm`, `LHip`) or
    /// `suffix` (`Hand_L`). Read once per run: its strings live for the process.
    ///
    /// # Errors
    /// The file unreadable, malformed (serde names the field and the line), or a value out of
    /// range, named.
    pub fn from_file(path: &std::path::Path) -> Result<&'static Profile, SkeletonError> {
        let text = crate::read_text_capped(path, crate::MAX_PROFILE_BYTES)
            .map_err(|e| SkeletonError(format!("profile {}: {e}", path.display())))?;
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
        let retarget = match f.retarget {
            None => RetargetSpec::SAME_NAMES,
            Some(r) => {
                let reference_pose = match r.reference_pose.as_deref() {
                    None | Some("aligned") => ReferencePose::Aligned,
                    Some("model") => ReferencePose::Model,
                    Some(other) => {
                        return Err(bad(&format!(
                            "retarget.reference_pose must be \"model\" or \"aligned\", got \"{other}\""
                        )))
                    }
                };
                let map: Vec<(&'static str, &'static str)> =
                    r.map.into_iter().map(|(a, b)| (leak(a), leak(b))).collect();
                RetargetSpec {
                    map: Box::leak(map.into_boxed_slice()),
                    reference_frame: r.reference_frame,
                    reference_pose,
                }
            }
        };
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
            retarget,
            licence: match f.licence {
                None => Licence::UNSTATED,
                Some(l) if l.terms.trim().is_empty() => return Err(bad("licence.terms must not be empty")),
                Some(l) => Licence { terms: leak(l.terms), commercial: Some(l.commercial) },
            },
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
        named.extend(self.retarget.map.iter().map(|r| r.1));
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

    pub(crate) fn keeps(&self, name: &str) -> bool {
        !self.drop_containing.iter().any(|d| name.contains(d))
    }
}
