//! `tedi-motion`: the std-side motion pipeline shared by the host simulator and the weights
//! tool. BVH in and out ([`bvh`]), skeleton profiles, forward kinematics, resampling and
//! mirroring ([`skeleton`]), TEDi's per-frame features and their statistics ([`features`]),
//! dataset files ([`dataset`]) and stick-figure pictures ([`render`]).

pub mod bvh;
pub mod dataset;
pub mod features;
pub mod footlock;
pub mod math;
pub mod prep;
pub mod profile;
pub mod render;
pub mod retarget;
pub mod roundtrip;
pub mod skeleton;
pub mod stdout;
pub mod styles;
pub mod text;
pub mod trajectory;

pub use bvh::{Bvh, BvhError};
pub use skeleton::{Motion, Profile, Skeleton};

use std::path::Path;

/// A clip loaded from disk, converted to the model frame rate.
#[derive(Clone, Debug)]
pub struct Clip {
    pub skeleton: Skeleton,
    /// At [`skeleton::MODEL_FPS`].
    pub motion: Motion,
    /// The file as parsed (source rate, all joints), for reference measurements.
    pub source: Bvh,
}

/// Errors of file-level operations, each naming the file.
#[derive(Debug)]
pub struct LoadError {
    pub path: String,
    pub message: String,
}

impl std::fmt::Display for LoadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.path, self.message)
    }
}
impl std::error::Error for LoadError {}

/// The largest BVH file any tool reads, bytes.
pub const MAX_BVH_BYTES: u64 = 512 << 20;
/// The largest skeleton profile file read, bytes.
pub const MAX_PROFILE_BYTES: u64 = 1 << 20;

/// Reads a text file after checking that it is a regular file (not a FIFO, a device or a
/// folder, which could block or never end) of at most `cap` bytes.
///
/// # Errors
/// Not there, not a regular file, larger than `cap`, unreadable or not UTF-8: each says which.
pub fn read_text_capped(path: &Path, cap: u64) -> Result<String, String> {
    String::from_utf8(read_bytes_capped(path, cap)?).map_err(|_| "is not UTF-8 text".to_string())
}

/// [`read_text_capped`] for a binary file: its bytes.
///
/// # Errors
/// Not there, not a regular file, larger than `cap` or unreadable: each says which.
pub fn read_bytes_capped(path: &Path, cap: u64) -> Result<Vec<u8>, String> {
    // The type is checked before the file is opened: opening a FIFO blocks until a writer comes.
    let meta = std::fs::metadata(path).map_err(|e| format!("cannot read: {e}"))?;
    if !meta.is_file() {
        return Err("is not a regular file".to_string());
    }
    if meta.len() > cap {
        return Err(format!("is {} bytes, more than the {} bytes read at most", meta.len(), cap));
    }
    let mut bytes = Vec::new();
    use std::io::Read;
    std::fs::File::open(path)
        .and_then(|f| f.take(cap + 1).read_to_end(&mut bytes))
        .map_err(|e| format!("cannot read: {e}"))?;
    if bytes.len() as u64 > cap {
        return Err(format!("grew past the {cap} bytes read at most while being read"));
    }
    Ok(bytes)
}

/// Reads a BVH file, detects its profile, builds the model skeleton and resamples to 30 fps.
pub fn load_clip(path: &Path) -> Result<Clip, LoadError> {
    let le = |m: String| LoadError { path: path.display().to_string(), message: m };
    let text = read_text_capped(path, MAX_BVH_BYTES).map_err(le)?;
    clip_from_text(&text).map_err(le)
}

/// As [`load_clip_at_speed`], read with `profile` where one is given.
pub fn load_clip_with(path: &Path, speed: f64, profile: Option<&Profile>) -> Result<Clip, LoadError> {
    let le = |m: String| LoadError { path: path.display().to_string(), message: m };
    let text = read_text_capped(path, MAX_BVH_BYTES).map_err(le)?;
    clip_from_text_with(&text, speed, profile).map_err(le)
}

/// As [`load_clip`] for text already in memory.
pub fn clip_from_text(text: &str) -> Result<Clip, String> {
    clip_from_text_at_speed(text, 1.0)
}

/// As [`load_clip`], with the motion played `speed` times as fast (resampled from the file's
/// own rate, so no 30 fps frame is interpolated twice): 1.25 takes a quarter less time, 0.8 a
/// quarter more. For training augmentation (`dataset --speeds`).
pub fn load_clip_at_speed(path: &Path, speed: f64) -> Result<Clip, LoadError> {
    let le = |m: String| LoadError { path: path.display().to_string(), message: m };
    let text = read_text_capped(path, MAX_BVH_BYTES).map_err(le)?;
    clip_from_text_at_speed(&text, speed).map_err(le)
}

/// As [`load_clip_at_speed`] for text already in memory.
pub fn clip_from_text_at_speed(text: &str, speed: f64) -> Result<Clip, String> {
    clip_from_text_with(text, speed, None)
}

/// As [`clip_from_text_at_speed`] read with `profile` (a profile file's) instead of the
/// detected one.
pub fn clip_from_text_with(text: &str, speed: f64, profile: Option<&Profile>) -> Result<Clip, String> {
    if !(speed.is_finite() && speed > 0.0) {
        return Err(format!("speed must be a positive number, got {speed}"));
    }
    let bvh = Bvh::parse(text).map_err(|e| e.to_string())?;
    let profile = match profile {
        Some(p) => {
            p.check_joints(&bvh).map_err(|e| e.to_string())?;
            p
        }
        None => Profile::detect(&bvh).map_err(|e| e.to_string())?,
    };
    let profile = Profile { unit_m: profile.file_unit_m(&bvh), ..profile.clone() };
    let (skeleton, motion) = Skeleton::from_bvh(&bvh, &profile).map_err(|e| e.to_string())?;
    // Sampling at MODEL_FPS / speed and calling the result MODEL_FPS plays it `speed` times as fast.
    let mut motion = skeleton::resample(&motion, skeleton::MODEL_FPS / speed);
    motion.fps = skeleton::MODEL_FPS;
    Ok(Clip { skeleton, motion, source: bvh })
}

/// Loads a BVH as motion on `skeleton` (the model's): either a file of one of the known
/// profiles whose model skeleton has the same joints, or a file written by
/// [`Skeleton::to_bvh`] (same joint names). Returns the motion at 30 fps.
pub fn load_clip_on(path: &Path, skeleton: &Skeleton) -> Result<Motion, LoadError> {
    let le = |m: String| LoadError { path: path.display().to_string(), message: m };
    let text = read_text_capped(path, MAX_BVH_BYTES).map_err(le)?;
    clip_text_on(&text, skeleton).map_err(le)
}

/// Which joints two skeletons do not share (or which parent differs), for the refusal of a
/// clip on another skeleton, with what to do about it.
fn skeleton_mismatch(file: &Skeleton, model: &Skeleton) -> String {
    let has = |s: &Skeleton, n: &str| s.joints.iter().any(|j| j.name == n);
    let list = |v: Vec<&str>| {
        let n = v.len();
        let shown: Vec<&str> = v.into_iter().take(8).collect();
        if n > shown.len() {
            format!("{} and {} more", shown.join(", "), n - shown.len())
        } else {
            shown.join(", ")
        }
    };
    let missing: Vec<&str> = model.joints.iter().map(|j| j.name.as_str()).filter(|n| !has(file, n)).collect();
    let extra: Vec<&str> = file.joints.iter().map(|j| j.name.as_str()).filter(|n| !has(model, n)).collect();
    let parent = |s: &Skeleton, n: &str| {
        s.joints.iter().find(|j| j.name == n).and_then(|j| j.parent).map(|p| s.joints[p].name.clone())
    };
    let moved: Vec<&str> = model
        .joints
        .iter()
        .map(|j| j.name.as_str())
        .filter(|n| has(file, n) && parent(file, n) != parent(model, n))
        .collect();
    let mut why = Vec::new();
    if !missing.is_empty() {
        why.push(format!("it lacks the model's {}", list(missing)));
    }
    if !extra.is_empty() {
        why.push(format!("it has {} the model does not", list(extra)));
    }
    if !moved.is_empty() {
        why.push(format!("{} hang from other parents", list(moved)));
    }
    if why.is_empty() {
        why.push("its joints come in another order".into());
    }
    format!(
        "skeleton '{}' with {} joints does not match the model's '{}' ({} joints): {}; put it on the model's skeleton with `tedi-data retarget`",
        file.profile,
        file.num_joints(),
        model.profile,
        model.num_joints(),
        why.join("; ")
    )
}

/// As [`load_clip_on`] for text already in memory.
pub fn clip_text_on(text: &str, skeleton: &Skeleton) -> Result<Motion, String> {
    let bvh = Bvh::parse(text).map_err(|e| e.to_string())?;
    let profile = Profile::detect(&bvh).ok().or_else(|| Profile::by_name(&skeleton.profile));
    let profile = profile.ok_or_else(|| format!("unknown profile '{}'", skeleton.profile))?;
    // A file written on the model skeleton is in metres already.
    let written = bvh.joints.len() == skeleton.num_joints()
        && bvh.joints.iter().zip(&skeleton.joints).all(|(a, b)| a.name == b.name);
    let profile = if written { Profile { unit_m: 1.0, ..profile.clone() } } else { profile.clone() };
    let (skel, motion) = Skeleton::from_bvh(&bvh, &profile).map_err(|e| e.to_string())?;
    let names = |s: &Skeleton| s.joints.iter().map(|j| (j.name.clone(), j.parent)).collect::<Vec<_>>();
    if names(&skel) != names(skeleton) {
        return Err(skeleton_mismatch(&skel, skeleton));
    }
    Ok(skeleton::resample(&motion, skeleton::MODEL_FPS))
}
