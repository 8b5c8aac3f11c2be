//! The weight blob: a versioned, checksummed binary image of a quantised TEDi model, read
//! zero-copy from `&[u8]` (flash) and validated once by [`Model::parse`]; afterwards every
//! accessor is total (sizes were checked, so lookups cannot miss).
//!
//! # Format, version 2 (little-endian; every section starts on a 4-byte boundary)
//!
//! Version 1 is version 2 without a style table (the header's style count 0); the writer
//! writes version 1 for such blobs, so they read on cores that predate styles.
//!
//! | bytes | field |
//! |---|---|
//! | 0..8 | magic `TEDIBLOB` |
//! | 8..12 | `u32` format version (1 or 2) |
//! | 12..16 | `u32` total length in bytes, CRC included |
//! | 16..20 | `u32` arena length the streamer needs, in i16 elements |
//! | 20..60 | `u16` x 20: channels, joints, contacts, window, levels, blocks, mid blocks, groups, input kernel, output kernel, schedules, primers, diffusion levels, fps, buffer fraction bits, widths\[4\], layers |
//! | 60..62 | `u16` styles ("any" included; 0 without a style table, always 0 in version 1) |
//! | 62..64 | reserved (0) |
//!
//! Then, in this order:
//! 1. **Skeleton**: per joint `i16` parent (-1 for the root), `u16` reserved, `[u8; 16]` name
//!    (NUL-padded), `3 x i32` rest offset in Q16 metres; then `u16` joint index per contact point.
//! 2. **Normalisation**: `i32` mean and `i32` std per channel, Q16 raw units.
//! 3. **Trajectory coupling**: per joint two [`Requant`] (`i32` multiplier, `i32` shift): the
//!    ratios `std[1] / std[vx_j]` and `std[2] / std[vz_j]`.
//! 4. **Layers** in forward order, each `u8` kind, `u8` kernel, `u8` stride, `u8` flags, `u16` in
//!    channels, `u16` out channels (group norm: channels, groups), then
//!    - conv (kind 1): `i8` weights `[out][kernel][in]` (padded to 4), `i32` bias, multiplier and
//!      shift per output channel; flags bit 0: the input is upsampled x2 (nearest);
//!    - group norm (kind 2): `u32` epsilon per group (Q8, in squared input units); flags bit 0:
//!      per-channel affine follows (`i16` scale, `i16` shift in Q10, one [`Requant`] for the
//!      scale), else the affine is FiLM and lives in each schedule;
//!    - rescale (kind 3, identity residual): one [`Requant`].
//! 5. **Schedules**: `u16` history, slots, block, reserved; `u16` level per buffer position;
//!    `i32` per position: posterior `c0`, `ct`, `sigma` and noising `sqrt(ab)`, `sqrt(1-ab)`
//!    (Q30, scales folded in); then per FiLM group norm `i16` scale and shift per (position,
//!    channel) at its resolution and one [`Requant`].
//! 6. **Primers**: `[u8; 16]` name, then window x channels `i16` frames in the buffer format.
//! 7. **Styles** (version 2): the style table, laid out in [`crate::style`].
//! 8. `u32` CRC-32 (IEEE) of every byte before it.
//!
//! The writer is `crate::blob_write` (feature `alloc`), beside this reader; the named
//! offsets and kinds below are used by both.

pub use crate::dims::{
    Dims, MAX_CHANNELS, MAX_CONTACTS, MAX_FAN_IN, MAX_FILM, MAX_GROUP_VALUES, MAX_JOINTS, MAX_LAYERS, MAX_LEVELS,
    MAX_PRIMERS, MAX_SCHEDULES, MAX_WINDOW,
};
use crate::error::{Error, Section};
use crate::fixed::Requant;
use crate::graph::{ConvShape, Expected, Plan};
use crate::style::StyleTable;
use heapless::Vec;

pub const MAGIC: &[u8; 8] = b"TEDIBLOB";
/// The newest format version this core reads (it reads every one from 1).
pub const VERSION: u32 = 2;
/// The version of a blob without a style table.
pub const VERSION_UNSTYLED: u32 = 1;
pub const HEADER_BYTES: usize = 64;
/// Header byte offsets: the version, the total length, the arena length, the 20 `u16`
/// dimensions (in [`Dims`] order: channels first, the layer count last).
pub const VERSION_AT: usize = 8;
pub const LENGTH_AT: usize = 12;
pub const ARENA_AT: usize = 16;
pub const DIMS_AT: usize = 20;
pub const STYLES_AT: usize = 60;
/// Bytes of a joint or primer name field (NUL-padded).
pub const NAME_BYTES: usize = 16;
/// Bytes of one joint record: parent, reserved, name, offset.
pub const JOINT_BYTES: usize = 4 + NAME_BYTES + 12;
/// Bytes of a layer header: kind, kernel, stride, flags, two `u16` sizes.
pub const LAYER_HEADER_BYTES: usize = 8;
/// Layer kinds and flags (the first and fourth byte of a layer header).
pub const KIND_CONV: u8 = 1;
pub const KIND_NORM: u8 = 2;
pub const KIND_RESCALE: u8 = 3;
pub const FLAG_UPSAMPLE: u8 = 1;
pub const FLAG_AFFINE: u8 = 1;

/// The largest `|mean|` and `std` of a channel's normalisation, Q16 (256 raw units).
pub const NORMALISATION_LIMIT: i32 = 1 << 24;

/// Storage that starts on a 4-byte boundary, as [`Model::parse`] requires of a blob in flash:
/// `static BLOB: &Aligned4<[u8]> = &Aligned4(*include_bytes!("model.tedi"));`.
#[repr(C, align(4))]
pub struct Aligned4<T: ?Sized>(pub T);

/// Little-endian i16 values in a byte slice.
#[derive(Clone, Copy, Debug, Default)]
pub struct I16s<'a>(&'a [u8]);
/// Little-endian i32 values in a byte slice.
#[derive(Clone, Copy, Debug, Default)]
pub struct I32s<'a>(&'a [u8]);

impl<'a> I16s<'a> {
    pub fn len(&self) -> usize {
        self.0.len() / 2
    }
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
    /// Value `i`; past the end (never reached after validation) a debug assertion, else 0.
    #[inline]
    #[track_caller]
    pub fn get(&self, i: usize) -> i16 {
        match self.0.get(2 * i..2 * i + 2) {
            Some(&[a, b]) => i16::from_le_bytes([a, b]),
            _ => crate::guaranteed(None, 0),
        }
    }
    pub fn bytes(&self) -> &'a [u8] {
        self.0
    }
    /// The values from `n` on (none past the end).
    pub fn skip(&self, n: usize) -> I16s<'a> {
        I16s(self.0.get(2 * n..).unwrap_or(&[]))
    }
}

impl<'a> I32s<'a> {
    pub fn len(&self) -> usize {
        self.0.len() / 4
    }
    /// The little-endian bytes (where in the blob a section lies).
    pub fn bytes(&self) -> &'a [u8] {
        self.0
    }
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
    /// Value `i`; past the end (never reached after validation) a debug assertion, else 0.
    #[inline]
    #[track_caller]
    pub fn get(&self, i: usize) -> i32 {
        match self.0.get(4 * i..4 * i + 4) {
            Some(&[a, b, c, d]) => i32::from_le_bytes([a, b, c, d]),
            _ => crate::guaranteed(None, 0),
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct ConvLayer<'a> {
    pub cin: usize,
    pub cout: usize,
    pub kernel: usize,
    pub stride: usize,
    pub upsample: bool,
    /// `[cout][kernel][cin]` as i8 bytes.
    pub weights: &'a [u8],
    pub bias: I32s<'a>,
    pub multiplier: I32s<'a>,
    pub shift: I32s<'a>,
}

impl ConvLayer<'_> {
    pub fn requant(&self, o: usize) -> Requant {
        Requant { multiplier: self.multiplier.get(o), shift: self.shift.get(o) }
    }
}

/// Scale and shift applied after normalisation, per channel or per (position, channel).
#[derive(Clone, Copy, Debug)]
pub struct Affine<'a> {
    pub scale: I16s<'a>,
    /// Q10.
    pub shift: I16s<'a>,
    pub scale_requant: Requant,
}

#[derive(Clone, Copy, Debug)]
pub struct NormLayer<'a> {
    pub channels: usize,
    pub groups: usize,
    pub eps_q8: I32s<'a>,
    /// `None`: FiLM, the affine is in the schedule.
    pub affine: Option<Affine<'a>>,
}

#[derive(Clone, Copy, Debug)]
pub enum Layer<'a> {
    Conv(ConvLayer<'a>),
    Norm(NormLayer<'a>),
    Rescale(Requant),
}

#[derive(Clone, Debug)]
pub struct ScheduleView<'a> {
    pub history: usize,
    pub slots: usize,
    pub block: usize,
    pub level: I16s<'a>,
    pub post_c0: I32s<'a>,
    pub post_ct: I32s<'a>,
    pub post_sigma: I32s<'a>,
    pub noise_a: I32s<'a>,
    pub noise_s: I32s<'a>,
    /// One per FiLM group norm, in layer order.
    pub film: Vec<Affine<'a>, MAX_FILM>,
}

/// A fixed-size NUL-padded name field as text (non-UTF-8 names read as empty).
pub(crate) fn nul_trimmed(field: &[u8]) -> &str {
    let end = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    field.get(..end).and_then(|n| core::str::from_utf8(n).ok()).unwrap_or("")
}

#[derive(Clone, Copy, Debug)]
pub struct PrimerView<'a> {
    pub name: &'a [u8],
    pub frames: I16s<'a>,
}

impl PrimerView<'_> {
    /// The name without NUL padding (non-UTF-8 names read as empty).
    pub fn name(&self) -> &str {
        nul_trimmed(self.name)
    }
}

#[derive(Clone, Copy, Debug)]
pub struct JointView<'a> {
    pub parent: i16,
    pub name: &'a [u8],
    /// Q16 metres.
    pub offset: [i32; 3],
}

impl JointView<'_> {
    pub fn name(&self) -> &str {
        nul_trimmed(self.name)
    }
}

/// A validated blob.
#[derive(Clone, Debug)]
pub struct Model<'a> {
    pub dims: Dims,
    pub joints: Vec<JointView<'a>, MAX_JOINTS>,
    pub contact_joints: Vec<u16, MAX_CONTACTS>,
    /// Q16 raw units per channel.
    pub mean: I32s<'a>,
    pub std: I32s<'a>,
    /// Per joint: (x ratio, z ratio) for trajectory coupling.
    pub coupling: I32s<'a>,
    pub layers: Vec<Layer<'a>, MAX_LAYERS>,
    pub schedules: Vec<ScheduleView<'a>, MAX_SCHEDULES>,
    pub primers: Vec<PrimerView<'a>, MAX_PRIMERS>,
    /// The style table (format version 2), `None` without one.
    pub styles: Option<StyleTable<'a>>,
    pub bytes: usize,
}

/// CRC-32 (IEEE 802.3, reflected, polynomial 0xEDB88320), bitwise: no table in flash.
// `get` is not const; the loop condition bounds the index.
#[allow(clippy::indexing_slicing)]
pub const fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    let mut i = 0;
    while i < data.len() {
        crc ^= data[i] as u32;
        let mut k = 0;
        while k < 8 {
            let mask = (crc & 1).wrapping_neg();
            crc = (crc >> 1) ^ (0xEDB8_8320 & mask);
            k += 1;
        }
        i += 1;
    }
    !crc
}

/// The arena length (i16 elements) stored in a blob header, for sizing a `static` arena at
/// compile time: `static ARENA: [i16; arena_len_of(BLOB)]`. Returns 0 for anything that is not
/// a blob header of a version this core reads (the streamer then refuses the arena with a
/// clear error).
// `get` is not const; every index is below HEADER_BYTES, checked first.
#[allow(clippy::indexing_slicing)]
pub const fn arena_len_of(blob: &[u8]) -> usize {
    if blob.len() < HEADER_BYTES {
        return 0;
    }
    let mut i = 0;
    while i < 8 {
        if blob[i] != MAGIC[i] {
            return 0;
        }
        i += 1;
    }
    let version = u32::from_le_bytes([blob[8], blob[9], blob[10], blob[11]]);
    if version < VERSION_UNSTYLED || version > VERSION {
        return 0;
    }
    u32::from_le_bytes([blob[16], blob[17], blob[18], blob[19]]) as usize
}

/// Arena elements needed for these dimensions (the regions are laid out by
/// [`crate::arena::Regions::of`]).
pub fn arena_len(d: &Dims, max_block: usize) -> usize {
    crate::arena::Regions::of(d, max_block).total
}

pub(crate) struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
    pub(crate) section: Section,
}

impl<'a> Reader<'a> {
    pub(crate) fn take(&mut self, n: usize) -> Result<&'a [u8], Error> {
        let available = self.bytes.len().saturating_sub(self.pos);
        let end = self.pos.checked_add(n).ok_or(Error::Truncated { section: self.section, needed: n, available })?;
        let s =
            self.bytes.get(self.pos..end).ok_or(Error::Truncated { section: self.section, needed: n, available })?;
        self.pos = end;
        Ok(s)
    }
    /// Takes `n` bytes and skips the padding to the next 4-byte boundary.
    fn take_padded(&mut self, n: usize) -> Result<&'a [u8], Error> {
        let s = self.take(n)?;
        let pad = (4 - n % 4) % 4;
        self.take(pad)?;
        Ok(s)
    }
    pub(crate) fn u8(&mut self) -> Result<u8, Error> {
        Ok(self.take(1)?.first().copied().unwrap_or(0))
    }
    pub(crate) fn u16(&mut self) -> Result<u16, Error> {
        match self.take(2)? {
            &[a, b] => Ok(u16::from_le_bytes([a, b])),
            _ => Ok(0),
        }
    }
    fn i32(&mut self) -> Result<i32, Error> {
        match self.take(4)? {
            &[a, b, c, d] => Ok(i32::from_le_bytes([a, b, c, d])),
            _ => Ok(0),
        }
    }
    fn u32(&mut self) -> Result<u32, Error> {
        Ok(self.i32()? as u32)
    }
    fn i16s(&mut self, n: usize) -> Result<I16s<'a>, Error> {
        Ok(I16s(self.take_padded(2 * n)?))
    }
    fn i32s(&mut self, n: usize) -> Result<I32s<'a>, Error> {
        Ok(I32s(self.take(4 * n)?))
    }
    fn requant(&mut self) -> Result<Requant, Error> {
        Ok(Requant { multiplier: self.i32()?, shift: self.i32()? })
    }
    fn affine(&mut self, n: usize) -> Result<Affine<'a>, Error> {
        Ok(Affine { scale: self.i16s(n)?, shift: self.i16s(n)?, scale_requant: self.requant()? })
    }
}

fn expect(section: Section, what: &'static str, found: usize, expected: usize) -> Result<(), Error> {
    if found == expected {
        Ok(())
    } else {
        Err(Error::Inconsistent { section, what, found: found as u32, expected: expected as u32 })
    }
}

fn at_most(what: &'static str, found: usize, max: usize) -> Result<(), Error> {
    if found <= max {
        Ok(())
    } else {
        Err(Error::TooLarge { what, found: found as u32, max: max as u32 })
    }
}

impl<'a> Model<'a> {
    /// Validates a whole blob. Every size is checked here, so the forward pass and the
    /// streamer never meet a short table.
    ///
    /// # Errors
    /// Each kind of bad blob has its own variant: [`Error::Truncated`] (with the section),
    /// [`Error::BadMagic`], [`Error::Misaligned`] (the bytes must start on a 4-byte boundary),
    /// [`Error::UnsupportedVersion`], [`Error::LengthMismatch`], [`Error::BadCrc`],
    /// [`Error::TooLarge`] (a dimension past this build's capacities), [`Error::Inconsistent`]
    /// (a section that does not match the header's network), [`Error::Normalisation`] and
    /// [`Error::TrailingBytes`].
    pub fn parse(bytes: &'a [u8]) -> Result<Model<'a>, Error> {
        if bytes.len() < HEADER_BYTES {
            return Err(Error::Truncated { section: Section::Header, needed: HEADER_BYTES, available: bytes.len() });
        }
        if bytes.get(..8) != Some(&MAGIC[..]) {
            return Err(Error::BadMagic);
        }
        let address = bytes.as_ptr() as usize;
        if address % 4 != 0 {
            return Err(Error::Misaligned { address });
        }
        let mut r = Reader { bytes, pos: VERSION_AT, section: Section::Header };
        let version = r.u32()?;
        if !(VERSION_UNSTYLED..=VERSION).contains(&version) {
            return Err(Error::UnsupportedVersion { found: version, supported: VERSION });
        }
        let total = r.u32()? as usize;
        if total != bytes.len() {
            return Err(Error::LengthMismatch { header: total, actual: bytes.len() });
        }
        let body = bytes.get(..total - 4).unwrap_or(&[]);
        let stored = match bytes.get(total - 4..) {
            Some(&[a, b, c, d]) => u32::from_le_bytes([a, b, c, d]),
            _ => 0,
        };
        let computed = crc32(body);
        if stored != computed {
            return Err(Error::BadCrc { stored, computed });
        }
        // From here on the bytes are the ones the tool wrote; the checks below catch a tool
        // bug or a blob for a different build, never random corruption alone.
        let mut r = Reader { bytes: body, pos: ARENA_AT, section: Section::Header };
        let arena_words = r.u32()? as usize;
        let mut h = [0usize; 20];
        for v in h.iter_mut() {
            *v = r.u16()? as usize;
        }
        let d = Dims {
            channels: h[0],
            joints: h[1],
            contacts: h[2],
            window: h[3],
            levels: h[4],
            blocks: h[5],
            mid_blocks: h[6],
            groups: h[7],
            in_kernel: h[8],
            out_kernel: h[9],
            schedules: h[10],
            primers: h[11],
            diffusion_levels: h[12],
            fps: h[13],
            buffer_frac_bits: h[14] as u32,
            widths: [h[15], h[16], h[17], h[18]],
            layers: h[19],
            arena_len: arena_words,
        };
        Self::check_dims(&d)?;
        let style_count = r.u16()? as usize;
        r.u16()?;
        if (version == VERSION_UNSTYLED) != (style_count == 0) {
            return Err(Error::Inconsistent {
                section: Section::Header,
                what: "style count (0 exactly in a version-1 blob)",
                found: style_count as u32,
                expected: if version == VERSION_UNSTYLED { 0 } else { 2 },
            });
        }
        let (mut joints, mut contact_joints) = (Vec::new(), Vec::new());
        r.section = Section::Skeleton;
        for j in 0..d.joints {
            let parent = r.u16()? as i16;
            r.u16()?;
            let name = r.take(NAME_BYTES)?;
            let offset = [r.i32()?, r.i32()?, r.i32()?];
            if parent >= j as i16 || (j == 0) != (parent < 0) {
                return Err(Error::Inconsistent {
                    section: Section::Skeleton,
                    what: "joint parent (must precede the joint; only joint 0 has none)",
                    found: parent as u32,
                    expected: j.saturating_sub(1) as u32,
                });
            }
            // Capacity was checked in check_dims.
            let _ = joints.push(JointView { parent, name, offset });
        }
        for _ in 0..d.contacts {
            let j = r.u16()?;
            if j as usize >= d.joints {
                return Err(Error::Inconsistent {
                    section: Section::Skeleton,
                    what: "contact joint index",
                    found: j as u32,
                    expected: d.joints as u32 - 1,
                });
            }
            let _ = contact_joints.push(j);
        }
        r.take((4 - (2 * d.contacts) % 4) % 4)?;
        r.section = Section::Normalization;
        let mean = r.i32s(d.channels)?;
        let std = r.i32s(d.channels)?;
        // Bounded so that a denormalised value (mean + std x, |x| < 2^(15 - frac bits)) is far
        // from the decoder's i64 limits; real data are within a few units.
        for c in 0..d.channels {
            let (m, s) = (mean.get(c), std.get(c));
            if m.unsigned_abs() > NORMALISATION_LIMIT as u32 {
                return Err(Error::Normalisation { channel: c, what: "mean", found: m });
            }
            if !(0..=NORMALISATION_LIMIT).contains(&s) {
                return Err(Error::Normalisation { channel: c, what: "std", found: s });
            }
        }
        r.section = Section::Coupling;
        let coupling = r.i32s(4 * d.joints)?;

        let plan = Plan::of(&d);
        at_most("layers", plan.count, MAX_LAYERS)?;
        expect(Section::Header, "layer count", d.layers, plan.count)?;
        let mut layers = Vec::new();
        let mut films: Vec<(usize, usize), MAX_FILM> = Vec::new();
        for (i, &(e, level)) in plan.layers.iter().enumerate() {
            let section = Section::Layer(i as u16);
            r.section = section;
            let kind = r.u8()?;
            let kernel = r.u8()? as usize;
            let stride = r.u8()? as usize;
            let flags = r.u8()?;
            let a = r.u16()? as usize;
            let b = r.u16()? as usize;
            let layer = match e {
                Expected::Conv(ConvShape { cin, cout, kernel: k, stride: s, upsample }) => {
                    expect(section, "layer kind", kind as usize, KIND_CONV as usize)?;
                    expect(section, "input channels", a, cin)?;
                    expect(section, "output channels", b, cout)?;
                    expect(section, "kernel", kernel, k)?;
                    expect(section, "stride", stride, s)?;
                    expect(section, "upsample flag", (flags & FLAG_UPSAMPLE) as usize, upsample as usize)?;
                    Self::conv(&mut r, cin, cout, k, s, upsample)?
                }
                Expected::Skip { cin, cout } if cin != cout => {
                    expect(section, "layer kind (1x1 skip conv)", kind as usize, KIND_CONV as usize)?;
                    expect(section, "input channels", a, cin)?;
                    expect(section, "output channels", b, cout)?;
                    expect(section, "kernel", kernel, 1)?;
                    Self::conv(&mut r, cin, cout, 1, 1, false)?
                }
                Expected::Skip { .. } => {
                    expect(section, "layer kind (rescale)", kind as usize, KIND_RESCALE as usize)?;
                    Layer::Rescale(r.requant()?)
                }
                Expected::Norm { channels, film } => {
                    expect(section, "layer kind", kind as usize, KIND_NORM as usize)?;
                    expect(section, "channels", a, channels)?;
                    expect(section, "groups", b, d.groups)?;
                    expect(section, "per-channel affine flag", (flags & FLAG_AFFINE) as usize, (!film) as usize)?;
                    let len = d.window >> level;
                    at_most("values per group-norm group", channels / d.groups * len, MAX_GROUP_VALUES)?;
                    let eps_q8 = r.i32s(d.groups)?;
                    let affine = if film {
                        films.push((len, channels)).map_err(|_| Error::TooLarge {
                            what: "FiLM layers",
                            found: MAX_FILM as u32 + 1,
                            max: MAX_FILM as u32,
                        })?;
                        None
                    } else {
                        Some(r.affine(channels)?)
                    };
                    Layer::Norm(NormLayer { channels, groups: d.groups, eps_q8, affine })
                }
            };
            let _ = layers.push(layer);
        }
        let mut schedules = Vec::new();
        let mut max_block = 0;
        for s in 0..d.schedules {
            let section = Section::Schedule(s as u16);
            r.section = section;
            let history = r.u16()? as usize;
            let slots = r.u16()? as usize;
            let block = r.u16()? as usize;
            r.u16()?;
            expect(section, "history + slots x block (frames)", history + slots * block, d.window)?;
            if block == 0 || block > d.window {
                return Err(Error::Inconsistent { section, what: "block", found: block as u32, expected: 1 });
            }
            max_block = max_block.max(block);
            let k = d.window;
            let level = r.i16s(k)?;
            for p in 0..k {
                let l = level.get(p);
                if l < 0 || l as usize > d.diffusion_levels || (p < history) != (l == 0) {
                    return Err(Error::Inconsistent {
                        section,
                        what: "buffer position level",
                        found: l as u32,
                        expected: d.diffusion_levels as u32,
                    });
                }
            }
            let post_c0 = r.i32s(k)?;
            let post_ct = r.i32s(k)?;
            let post_sigma = r.i32s(k)?;
            let noise_a = r.i32s(k)?;
            let noise_s = r.i32s(k)?;
            let mut film = Vec::new();
            for &(len, ch) in films.iter() {
                let _ = film.push(r.affine(len * ch)?);
            }
            let _ = schedules.push(ScheduleView {
                history,
                slots,
                block,
                level,
                post_c0,
                post_ct,
                post_sigma,
                noise_a,
                noise_s,
                film,
            });
        }
        let mut primers = Vec::new();
        for p in 0..d.primers {
            r.section = Section::Primer(p as u16);
            let name = r.take(NAME_BYTES)?;
            let frames = r.i16s(d.window * d.channels)?;
            let _ = primers.push(PrimerView { name, frames });
        }
        let styles = match style_count {
            0 => None,
            n => Some(StyleTable::parse(&mut r, n, &films, &schedules)?),
        };
        if r.pos != body.len() {
            return Err(Error::TrailingBytes { count: body.len() - r.pos });
        }
        expect(Section::Header, "arena length", d.arena_len, arena_len(&d, max_block))?;
        Ok(Model {
            dims: d,
            joints,
            contact_joints,
            mean,
            std,
            coupling,
            layers,
            schedules,
            primers,
            styles,
            bytes: total,
        })
    }

    fn check_dims(d: &Dims) -> Result<(), Error> {
        at_most("channels", d.channels, MAX_CHANNELS)?;
        at_most("joints", d.joints, MAX_JOINTS)?;
        at_most("contacts", d.contacts, MAX_CONTACTS)?;
        at_most("window", d.window, MAX_WINDOW)?;
        at_most("resolution levels", d.levels, MAX_LEVELS)?;
        at_most("schedules", d.schedules, MAX_SCHEDULES)?;
        at_most("primers", d.primers, MAX_PRIMERS)?;
        at_most("buffer fraction bits", d.buffer_frac_bits as usize, 14)?;
        let s = Section::Header;
        expect(s, "channels (4 + 12 x joints + contacts)", d.channels, 4 + 12 * d.joints + d.contacts)?;
        if d.joints == 0 || d.levels == 0 || d.groups == 0 || d.schedules == 0 || d.blocks == 0 {
            return Err(Error::Inconsistent {
                section: s,
                what: "joints, levels, groups, schedules or blocks",
                found: 0,
                expected: 1,
            });
        }
        if d.window % (1 << (d.levels - 1)) != 0 {
            return Err(Error::Inconsistent {
                section: s,
                what: "window (must divide by 2^(levels-1))",
                found: d.window as u32,
                expected: (d.window >> (d.levels - 1) << (d.levels - 1)) as u32,
            });
        }
        for k in [d.in_kernel, d.out_kernel] {
            if k % 2 == 0 || k > 7 {
                return Err(Error::Inconsistent {
                    section: s,
                    what: "kernel size (odd, at most 7)",
                    found: k as u32,
                    expected: 3,
                });
            }
        }
        for l in 0..MAX_LEVELS {
            let w = d.widths.get(l).copied().unwrap_or(0);
            if l < d.levels {
                // Groups must not straddle the two halves of a concatenated skip.
                if w == 0 || w % d.groups != 0 || (l + 1 < d.levels && d.groups % 2 != 0) {
                    return Err(Error::Inconsistent {
                        section: s,
                        what: "width (a positive multiple of groups; groups even for skips)",
                        found: w as u32,
                        expected: d.groups as u32,
                    });
                }
                at_most("width", 2 * w, MAX_CHANNELS)?;
                // Levels with a skip see 2w channels (k = 3) in their first up block.
                let fan_in = if l + 1 < d.levels { 3 * 2 * w } else { 3 * w };
                at_most("fan-in (channels x kernel)", fan_in, MAX_FAN_IN)?;
            } else {
                expect(s, "unused width", w, 0)?;
            }
        }
        at_most("fan-in (channels x kernel)", d.channels * d.in_kernel, MAX_FAN_IN)?;
        at_most("fan-in (channels x kernel)", d.widths[0] * d.out_kernel, MAX_FAN_IN)?;
        Ok(())
    }

    fn conv(
        r: &mut Reader<'a>,
        cin: usize,
        cout: usize,
        kernel: usize,
        stride: usize,
        upsample: bool,
    ) -> Result<Layer<'a>, Error> {
        let weights = r.take_padded(cout * kernel * cin)?;
        let bias = r.i32s(cout)?;
        let multiplier = r.i32s(cout)?;
        let shift = r.i32s(cout)?;
        // |sum w x| <= 127 * 32768 * fan_in; the bias must leave room for it in an i32.
        let bound = 127i64 * 32768 * (cin * kernel) as i64;
        for o in 0..cout {
            let b = bias.get(o) as i64;
            if bound + b.abs() > i32::MAX as i64 {
                return Err(Error::Inconsistent {
                    section: r.section,
                    what: "bias (too large for the accumulator bound)",
                    found: b.unsigned_abs() as u32,
                    expected: (i32::MAX as i64 - bound) as u32,
                });
            }
        }
        Ok(Layer::Conv(ConvLayer { cin, cout, kernel, stride, upsample, weights, bias, multiplier, shift }))
    }

    /// # Errors
    /// [`Error::NoSuchSchedule`] when the blob has no schedule `index`.
    pub fn schedule(&self, index: usize) -> Result<&ScheduleView<'a>, Error> {
        self.schedules.get(index).ok_or(Error::NoSuchSchedule { index, available: self.schedules.len() })
    }

    /// The first schedule emitting `block` frames per pass.
    ///
    /// # Errors
    /// [`Error::UnsupportedBlock`] when no schedule of the blob emits `block` frames per pass.
    pub fn schedule_for_block(&self, block: usize) -> Result<usize, Error> {
        self.schedules.iter().position(|s| s.block == block).ok_or(Error::UnsupportedBlock { block })
    }

    /// Index of a bundled primer by name.
    pub fn primer_index(&self, name: &str) -> Option<usize> {
        self.primers.iter().position(|p| p.name() == name)
    }
}
