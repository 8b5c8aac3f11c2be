//! The blob writer, beside the reader ([`crate::blob`], whose module documentation is the
//! format): [`Spec`] holds every field of a blob as owned values, [`Spec::write`] lays them out
//! and [`Spec::of`] reads them back from a parsed [`Model`], so that
//! `Spec::of(&Model::parse(&spec.write())?) == spec` for every spec the parser accepts.
//! Behind the `alloc` feature, with [`AlignedBlob`], an owned copy of a blob's bytes in
//! 4-byte aligned storage (a file read at run time); the device never needs either.

extern crate alloc;

use crate::blob::{
    crc32, Affine, Dims, JointView, Layer, Model, ScheduleView, FLAG_AFFINE, FLAG_UPSAMPLE, HEADER_BYTES, KIND_CONV,
    KIND_NORM, KIND_RESCALE, LENGTH_AT, MAGIC, NAME_BYTES, VERSION, VERSION_UNSTYLED,
};
use crate::fixed::Requant;
use alloc::vec::Vec;

/// One joint of the skeleton.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct JointSpec {
    /// -1 for the root.
    pub parent: i16,
    pub name: [u8; NAME_BYTES],
    /// Q16 metres.
    pub offset: [i32; 3],
}

/// A per-channel (or per position and channel) scale and Q10 shift.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AffineSpec {
    pub scale: Vec<i16>,
    pub shift: Vec<i16>,
    pub scale_requant: Requant,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LayerSpec {
    Conv {
        cin: usize,
        cout: usize,
        kernel: usize,
        stride: usize,
        upsample: bool,
        /// `[cout][kernel][cin]`.
        weights: Vec<i8>,
        bias: Vec<i32>,
        requant: Vec<Requant>,
    },
    Norm {
        channels: usize,
        groups: usize,
        /// Q8, in squared input units, per group.
        eps_q8: Vec<i32>,
        /// `None`: FiLM, the affine is in each schedule.
        affine: Option<AffineSpec>,
    },
    Rescale(Requant),
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ScheduleSpec {
    pub history: usize,
    pub slots: usize,
    pub block: usize,
    pub level: Vec<u16>,
    pub post_c0: Vec<i32>,
    pub post_ct: Vec<i32>,
    pub post_sigma: Vec<i32>,
    pub noise_a: Vec<i32>,
    pub noise_s: Vec<i32>,
    /// One per FiLM group norm, in layer order.
    pub film: Vec<AffineSpec>,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PrimerSpec {
    pub name: [u8; NAME_BYTES],
    /// `window x channels` frames in the buffer format.
    pub frames: Vec<i16>,
}

/// A style table ([`crate::style`]): names ("any" first), per FiLM layer the scale and shift
/// exponents, and per style after the first, per FiLM layer, the `i8` scale and shift changes
/// per channel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StyleTableSpec {
    pub names: Vec<[u8; NAME_BYTES]>,
    pub exponents: Vec<(u8, u8)>,
    pub changes: Vec<Vec<(Vec<i8>, Vec<i8>)>>,
}

/// Every field of a blob. `dims` is written as given (its layer count and arena length
/// included: [`crate::graph::Plan::of`] and [`crate::blob::arena_len`] give them).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Spec {
    pub dims: Dims,
    pub joints: Vec<JointSpec>,
    pub contact_joints: Vec<u16>,
    pub mean: Vec<i32>,
    pub std: Vec<i32>,
    /// Per joint: the x and z trajectory coupling ratios.
    pub coupling: Vec<Requant>,
    pub layers: Vec<LayerSpec>,
    pub schedules: Vec<ScheduleSpec>,
    pub primers: Vec<PrimerSpec>,
    /// Written as format version 2 when present, else version 1.
    pub styles: Option<StyleTableSpec>,
}

/// An owned copy of a blob's bytes starting on a 4-byte boundary, as [`Model::parse`] requires
/// (a `Vec<u8>` of the bytes alone may start anywhere). Storage never reallocates after
/// `new`, so the alignment holds for the value's life.
pub struct AlignedBlob {
    storage: Vec<u8>,
    start: usize,
    len: usize,
}

impl AlignedBlob {
    pub fn new(bytes: &[u8]) -> AlignedBlob {
        let len = bytes.len();
        let mut storage = alloc::vec![0u8; len + 3];
        let start = (4 - storage.as_ptr() as usize % 4) % 4;
        if let Some(dst) = storage.get_mut(start..start + len) {
            dst.copy_from_slice(bytes);
        }
        AlignedBlob { storage, start, len }
    }

    /// The bytes, 4-byte aligned.
    pub fn bytes(&self) -> &[u8] {
        self.storage.get(self.start..self.start + self.len).unwrap_or(&[])
    }
}

impl Clone for AlignedBlob {
    /// A fresh aligned copy (a plain clone of the storage could start elsewhere).
    fn clone(&self) -> AlignedBlob {
        AlignedBlob::new(self.bytes())
    }
}

/// A fixed-size name field: the bytes of `name`, NUL-padded (longer names are cut).
pub fn name_field(name: &str) -> [u8; NAME_BYTES] {
    let mut out = [0u8; NAME_BYTES];
    for (d, s) in out.iter_mut().zip(name.bytes()) {
        *d = s;
    }
    out
}

#[derive(Default)]
struct Out {
    b: Vec<u8>,
}

impl Out {
    fn bytes(&mut self, v: &[u8]) {
        self.b.extend_from_slice(v);
    }
    fn u16(&mut self, v: usize) {
        self.bytes(&(v as u16).to_le_bytes());
    }
    fn i16s(&mut self, v: &[i16]) {
        for x in v {
            self.bytes(&x.to_le_bytes());
        }
        self.pad4();
    }
    fn i32(&mut self, v: i32) {
        self.bytes(&v.to_le_bytes());
    }
    fn i32s(&mut self, v: &[i32]) {
        v.iter().for_each(|&x| self.i32(x));
    }
    fn requant(&mut self, r: Requant) {
        self.i32(r.multiplier);
        self.i32(r.shift);
    }
    fn pad4(&mut self) {
        while self.b.len() % 4 != 0 {
            self.b.push(0);
        }
    }
    fn layer_header(&mut self, kind: u8, kernel: usize, stride: usize, flags: u8, a: usize, b: usize) {
        self.bytes(&[kind, kernel as u8, stride as u8, flags]);
        self.u16(a);
        self.u16(b);
    }
    fn affine(&mut self, a: &AffineSpec) {
        self.i16s(&a.scale);
        self.i16s(&a.shift);
        self.requant(a.scale_requant);
    }
}

impl Spec {
    /// The blob's bytes: header, sections in the format's order, CRC-32.
    pub fn write(&self) -> Vec<u8> {
        let d = &self.dims;
        let mut w = Out::default();
        w.bytes(MAGIC);
        w.i32(if self.styles.is_some() { VERSION } else { VERSION_UNSTYLED } as i32);
        w.i32(0); // the total length, filled in at the end
        w.i32(d.arena_len as i32);
        for v in [
            d.channels,
            d.joints,
            d.contacts,
            d.window,
            d.levels,
            d.blocks,
            d.mid_blocks,
            d.groups,
            d.in_kernel,
            d.out_kernel,
            d.schedules,
            d.primers,
            d.diffusion_levels,
            d.fps,
            d.buffer_frac_bits as usize,
            d.widths[0],
            d.widths[1],
            d.widths[2],
            d.widths[3],
            d.layers,
        ] {
            w.u16(v);
        }
        w.u16(self.styles.as_ref().map_or(0, |t| t.names.len()));
        w.u16(0);
        debug_assert_eq!(w.b.len(), HEADER_BYTES);
        for j in &self.joints {
            w.u16(j.parent as u16 as usize);
            w.u16(0);
            w.bytes(&j.name);
            w.i32s(&j.offset);
        }
        self.contact_joints.iter().for_each(|&c| w.u16(c as usize));
        w.pad4();
        w.i32s(&self.mean);
        w.i32s(&self.std);
        self.coupling.iter().for_each(|&r| w.requant(r));
        for layer in &self.layers {
            match layer {
                LayerSpec::Conv { cin, cout, kernel, stride, upsample, weights, bias, requant } => {
                    let flags = if *upsample { FLAG_UPSAMPLE } else { 0 };
                    w.layer_header(KIND_CONV, *kernel, *stride, flags, *cin, *cout);
                    weights.iter().for_each(|&v| w.b.push(v as u8));
                    w.pad4();
                    w.i32s(bias);
                    requant.iter().for_each(|r| w.i32(r.multiplier));
                    requant.iter().for_each(|r| w.i32(r.shift));
                }
                LayerSpec::Norm { channels, groups, eps_q8, affine } => {
                    let flags = if affine.is_some() { FLAG_AFFINE } else { 0 };
                    w.layer_header(KIND_NORM, 0, 0, flags, *channels, *groups);
                    w.i32s(eps_q8);
                    if let Some(a) = affine {
                        w.affine(a);
                    }
                }
                LayerSpec::Rescale(r) => {
                    w.layer_header(KIND_RESCALE, 0, 0, 0, 0, 0);
                    w.requant(*r);
                }
            }
        }
        for s in &self.schedules {
            [s.history, s.slots, s.block, 0].iter().for_each(|&v| w.u16(v));
            s.level.iter().for_each(|&l| w.u16(l as usize));
            w.pad4();
            for v in [&s.post_c0, &s.post_ct, &s.post_sigma, &s.noise_a, &s.noise_s] {
                w.i32s(v);
            }
            s.film.iter().for_each(|a| w.affine(a));
        }
        for p in &self.primers {
            w.bytes(&p.name);
            w.i16s(&p.frames);
        }
        if let Some(t) = &self.styles {
            t.names.iter().for_each(|n| w.bytes(n));
            for &(a, b) in &t.exponents {
                w.bytes(&[a, b, 0, 0]);
            }
            for style in &t.changes {
                for (scale, shift) in style {
                    scale.iter().chain(shift).for_each(|&v| w.b.push(v as u8));
                }
                w.pad4();
            }
        }
        w.pad4();
        let total = (w.b.len() + 4) as u32;
        if let Some(field) = w.b.get_mut(LENGTH_AT..LENGTH_AT + 4) {
            field.copy_from_slice(&total.to_le_bytes());
        }
        let crc = crc32(&w.b);
        w.bytes(&crc.to_le_bytes());
        w.b
    }

    /// Every field of a parsed blob.
    pub fn of(m: &Model) -> Spec {
        let joint = |j: &JointView| {
            let mut name = [0u8; NAME_BYTES];
            name.iter_mut().zip(j.name).for_each(|(d, s)| *d = *s);
            JointSpec { parent: j.parent, name, offset: j.offset }
        };
        let i32s = |v: crate::blob::I32s| (0..v.len()).map(|i| v.get(i)).collect::<Vec<_>>();
        let i16s = |v: crate::blob::I16s| (0..v.len()).map(|i| v.get(i)).collect::<Vec<_>>();
        let affine =
            |a: &Affine| AffineSpec { scale: i16s(a.scale), shift: i16s(a.shift), scale_requant: a.scale_requant };
        let layers = m
            .layers
            .iter()
            .map(|l| match l {
                Layer::Conv(c) => LayerSpec::Conv {
                    cin: c.cin,
                    cout: c.cout,
                    kernel: c.kernel,
                    stride: c.stride,
                    upsample: c.upsample,
                    weights: c.weights.iter().map(|&b| b as i8).collect(),
                    bias: i32s(c.bias),
                    requant: (0..c.cout).map(|o| c.requant(o)).collect(),
                },
                Layer::Norm(n) => LayerSpec::Norm {
                    channels: n.channels,
                    groups: n.groups,
                    eps_q8: i32s(n.eps_q8),
                    affine: n.affine.as_ref().map(affine),
                },
                Layer::Rescale(r) => LayerSpec::Rescale(*r),
            })
            .collect();
        let schedule = |s: &ScheduleView| ScheduleSpec {
            history: s.history,
            slots: s.slots,
            block: s.block,
            level: i16s(s.level).into_iter().map(|l| l as u16).collect(),
            post_c0: i32s(s.post_c0),
            post_ct: i32s(s.post_ct),
            post_sigma: i32s(s.post_sigma),
            noise_a: i32s(s.noise_a),
            noise_s: i32s(s.noise_s),
            film: s.film.iter().map(affine).collect(),
        };
        let coupling = i32s(m.coupling);
        Spec {
            dims: m.dims,
            joints: m.joints.iter().map(joint).collect(),
            contact_joints: m.contact_joints.iter().copied().collect(),
            mean: i32s(m.mean),
            std: i32s(m.std),
            coupling: coupling
                .chunks_exact(2)
                .filter_map(|p| match p {
                    &[multiplier, shift] => Some(Requant { multiplier, shift }),
                    _ => None,
                })
                .collect(),
            layers,
            schedules: m.schedules.iter().map(schedule).collect(),
            primers: m
                .primers
                .iter()
                .map(|p| {
                    let mut name = [0u8; NAME_BYTES];
                    name.iter_mut().zip(p.name).for_each(|(d, s)| *d = *s);
                    PrimerSpec { name, frames: i16s(p.frames) }
                })
                .collect(),
            styles: m.styles.as_ref().map(|t| {
                let bytes = |b: &[u8]| b.iter().map(|&v| v as i8).collect::<Vec<_>>();
                let films = t.film_layers();
                StyleTableSpec {
                    names: t.names().map(name_field).collect(),
                    exponents: (0..films).filter_map(|f| t.exponents(f)).collect(),
                    changes: (1..t.len())
                        .map(|s| {
                            (0..films).filter_map(|f| t.changes(s, f)).map(|(a, b)| (bytes(a), bytes(b))).collect()
                        })
                        .collect(),
                }
            }),
        }
    }
}
