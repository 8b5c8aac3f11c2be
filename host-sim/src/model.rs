//! The model the simulator drives: the bundled default blob (embedded in the binary) or a
//! blob file, plus the skeleton needed to write BVH and draw the figure.

use anyhow::{bail, Result};
use std::path::Path;
use tedi_core::blob::{Aligned4, Model};
use tedi_core::blob_write::AlignedBlob;
use tedi_motion::math::Mat3;
use tedi_motion::skeleton::{ContactPoint, Joint, Motion, Skeleton};

/// Flash-like storage: the blob starts on a 4-byte boundary, as the core requires.
static DEFAULT_BLOB: &Aligned4<[u8]> = &Aligned4(*include_bytes!("../../models/default/model.tedi"));
/// The default model's float-side metadata: its skeleton has the End Sites used for drawing.
const DEFAULT_META: &str = include_str!("../../models/default/meta.json");

/// Blob bytes, 4-byte aligned.
pub enum BlobBytes {
    Bundled,
    File(AlignedBlob),
}

/// The largest weight blob read, bytes (the default model's is 780 KB; a part's flash is 1-4 MiB).
pub const MAX_BLOB_BYTES: u64 = 16 << 20;

impl BlobBytes {
    pub fn load(path: Option<&Path>) -> Result<BlobBytes> {
        let Some(path) = path else { return Ok(BlobBytes::Bundled) };
        let bytes = tedi_motion::read_bytes_capped(path, MAX_BLOB_BYTES)
            .map_err(|e| anyhow::anyhow!("reading model blob {}: {e}", path.display()))?;
        Ok(BlobBytes::File(AlignedBlob::new(&bytes)))
    }

    pub fn bytes(&self) -> &[u8] {
        match self {
            BlobBytes::Bundled => &DEFAULT_BLOB.0,
            BlobBytes::File(b) => b.bytes(),
        }
    }

    pub fn parse(&self) -> Result<Model<'_>> {
        Model::parse(self.bytes()).map_err(|e| anyhow::anyhow!("{e}"))
    }
}

/// The skeleton of a blob: the bundled metadata's when the joints match (for its End Sites
/// and profile colours), else one rebuilt from the blob (ZXY Euler order for BVH output).
pub fn skeleton(model: &Model) -> Result<Skeleton> {
    if let Ok(meta) = serde_json::from_str::<serde_json::Value>(DEFAULT_META) {
        if let Ok(s) = serde_json::from_value::<Skeleton>(meta["skeleton"].clone()) {
            let same = s.joints.len() == model.joints.len()
                && s.joints.iter().zip(model.joints.iter()).all(|(a, b)| a.name == b.name());
            if same {
                return Ok(s);
            }
        }
    }
    let q16 = |v: i32| v as f64 / 65536.0;
    let joints: Vec<Joint> = model
        .joints
        .iter()
        .map(|j| Joint {
            name: j.name().to_string(),
            parent: (j.parent >= 0).then_some(j.parent as usize),
            offset: j.offset.map(q16),
            euler_order: [2, 0, 1],
            end_sites: Vec::new(),
        })
        .collect();
    if joints.is_empty() {
        bail!("the blob has no joints");
    }
    let n = joints.len();
    let contacts = model
        .contact_joints
        .iter()
        .enumerate()
        .map(|(i, &j)| ContactPoint { name: format!("contact{i}"), joint: j as usize, offset: [0.0; 3] })
        .collect::<Vec<_>>();
    Ok(Skeleton {
        profile: "blob".into(),
        contact_pair: (0..contacts.len()).collect(),
        contacts,
        mirror_pair: (0..n).collect(),
        mirror_signs: vec![[1.0; 3]; n],
        forward_local: [0.0, 0.0, 1.0],
        joints,
    })
}

/// A decoded pose in the float types of `tedi-motion` (for BVH and pictures).
pub fn to_motion_frame(pose: &tedi_core::decode::Pose, motion: &mut Motion) {
    let r = pose.root.map(|v| v.to_num::<f64>());
    motion.root_pos.push(tedi_motion::math::Vec3::new(r[0], r[1], r[2]));
    for m in &pose.rotations {
        let v = m.map(|x| x.to_num::<f64>());
        motion.rotations.push(Mat3 { m: [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]] });
    }
}

/// A raw (denormalised) value of channel `ch` in the blob's buffer format: normalised with
/// the blob's statistics, then i16 with its fraction bits.
pub fn to_buffer(model: &Model, ch: usize, raw: f64) -> i16 {
    let mean = model.mean.get(ch) as f64 / 65536.0;
    let std = model.std.get(ch) as f64 / 65536.0;
    let x = if std > 0.0 { (raw - mean) / std } else { 0.0 };
    tedi_core::fixed::real_to_i16(x, model.dims.buffer_frac_bits)
}

/// Raw feature frames (a primer, a guide; frame-major) in the blob's buffer format.
pub fn quantize_frames(model: &Model, raw: &[f32]) -> Vec<i16> {
    let c = model.dims.channels;
    raw.iter().enumerate().map(|(i, &v)| to_buffer(model, i % c, v as f64)).collect()
}
