//! The lossless-enough check: BVH -> 30 fps features (f32, as stored) -> decoded pose -> BVH text
//! -> parsed again, compared with the source file's own forward kinematics.

use crate::bvh::Bvh;
use crate::features;
use crate::skeleton::{bvh_frame_globals, Profile, MODEL_FPS};
use crate::Clip;

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RoundTrip {
    pub frames: usize,
    pub joints: usize,
    /// Mean and max joint-position error over all model joints and 30 fps frames, metres.
    pub mean_m: f64,
    pub max_m: f64,
    /// Whether the reference is the source file itself (integer rate ratio) or its resampling.
    pub reference_is_source: bool,
}

/// Runs the round trip of a loaded clip. Returns the written BVH text too.
pub fn round_trip(clip: &Clip) -> Result<(RoundTrip, String), String> {
    let skel = &clip.skeleton;
    let (feat, start) = features::encode(skel, &clip.motion);
    let decoded = features::decode(skel, &feat, MODEL_FPS, start);
    let text = skel.to_bvh(&decoded).write();
    let back = Bvh::parse(&text).map_err(|e| format!("re-reading the written BVH: {e}"))?;

    let profile = Profile::by_name(&skel.profile).ok_or("unknown profile")?;
    // The file's own unit: metres for the project's own BVH files (stream, retargeted clips).
    let unit = profile.file_unit_m(&clip.source);
    let src_fps = crate::skeleton::snap_fps(1.0 / clip.source.frame_time);
    let ratio = src_fps / MODEL_FPS;
    let integer_ratio = (ratio - ratio.round()).abs() < 1e-9 && ratio >= 1.0;
    // Model joint -> index in the source file and in the written file.
    let src_index: Vec<usize> = skel
        .joints
        .iter()
        .map(|j| clip.source.joint_index(&j.name).ok_or(format!("joint {} missing in source", j.name)))
        .collect::<Result<_, _>>()?;
    let back_index: Vec<usize> = skel
        .joints
        .iter()
        .map(|j| back.joint_index(&j.name).ok_or(format!("joint {} missing in written file", j.name)))
        .collect::<Result<_, _>>()?;
    let n = clip.motion.num_frames();
    if back.num_frames != n {
        return Err(format!("written file has {} frames, expected {n}", back.num_frames));
    }
    let (mut sum, mut max, mut count) = (0.0f64, 0.0f64, 0usize);
    for t in 0..n {
        let reference: Vec<crate::math::Vec3> = if integer_ratio {
            let g = bvh_frame_globals(&clip.source, t * ratio.round() as usize);
            src_index.iter().map(|&i| g.positions[i].scale(unit)).collect()
        } else {
            skel.forward_kinematics(&clip.motion, t).positions
        };
        let g = bvh_frame_globals(&back, t);
        for (j, &bi) in back_index.iter().enumerate() {
            let e = g.positions[bi].distance(reference[j]);
            sum += e;
            max = max.max(e);
            count += 1;
        }
    }
    Ok((
        RoundTrip {
            frames: n,
            joints: skel.num_joints(),
            mean_m: sum / count.max(1) as f64,
            max_m: max,
            reference_is_source: integer_ratio,
        },
        text,
    ))
}

/// Mean heading-frame root displacement per frame (x, z), a sanity figure: forward walking has
/// z > 0 and |x| small.
pub fn mean_root_displacement(clip: &Clip) -> (f64, f64) {
    let (f, _) = features::encode(&clip.skeleton, &clip.motion);
    let c = features::layout(&clip.skeleton).channels();
    let n = (f.len() / c).max(1) as f64;
    let (mut x, mut z) = (0.0, 0.0);
    for row in f.chunks(c) {
        x += row[1] as f64;
        z += row[2] as f64;
    }
    (x / n, z / n)
}
