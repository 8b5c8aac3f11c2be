//! Every way the core can refuse: one enum, each variant saying what was wrong.

use core::fmt;

/// Which part of a weight blob an error refers to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Section {
    Header,
    Skeleton,
    Normalization,
    Coupling,
    /// Layer record `n` (0-based, in forward order).
    Layer(u16),
    /// Schedule record `n`.
    Schedule(u16),
    /// Primer record `n`.
    Primer(u16),
    /// The style table.
    Styles,
    Crc,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Error {
    /// The blob ends inside `section`: `needed` bytes from its start, `available` left.
    Truncated { section: Section, needed: usize, available: usize },
    /// The first 8 bytes are not `TEDIBLOB`.
    BadMagic,
    /// The blob's format version is not the one this core reads.
    UnsupportedVersion { found: u32, supported: u32 },
    /// The header's total length does not match the slice.
    LengthMismatch { header: usize, actual: usize },
    /// The blob does not start on a 4-byte boundary (flash placement: use `#[repr(align(4))]`).
    Misaligned { address: usize },
    /// Stored CRC-32 differs from the one computed over the blob.
    BadCrc { stored: u32, computed: u32 },
    /// A dimension or record contradicts the header (what, the value found, the one expected).
    Inconsistent { section: Section, what: &'static str, found: u32, expected: u32 },
    /// A dimension is beyond what this build of the core supports.
    TooLarge { what: &'static str, found: u32, max: u32 },
    /// A channel's normalisation (Q16 raw units) is outside what the decoder takes:
    /// `|mean| <= 2^24`, `0 <= std <= 2^24`.
    Normalisation { channel: usize, what: &'static str, found: i32 },
    /// Bytes left over after the last section and before the CRC.
    TrailingBytes { count: usize },
    /// The caller's arena is smaller than the model needs (both in i16 elements).
    ArenaTooSmall { needed: usize, provided: usize },
    /// No schedule with this index in the blob.
    NoSuchSchedule { index: usize, available: usize },
    /// No schedule in the blob emits this many frames per pass.
    UnsupportedBlock { block: usize },
    /// No style with this index in the blob (`available` 0: the blob has no style table).
    NoSuchStyle { index: usize, available: usize },
    /// No primer with this index in the blob.
    NoSuchPrimer { index: usize, available: usize },
    /// A caller-supplied primer has the wrong number of values.
    PrimerLength { found: usize, expected: usize },
    /// A guide's values are not whole frames of the model's channel count.
    GuideLength { values: usize, channels: usize },
    /// A guide would start at a frame the stream has already emitted, or its end overflows.
    GuideOutOfRange { at: u64, frames: usize, next_frame: u64 },
    /// More guides than the streamer holds at once.
    TooManyGuides { max: usize },
    /// A trajectory is not three values (angular velocity, x, z displacement) per frame.
    TrajectoryLength { values: usize },
    /// An output slice is too short for what the call writes.
    OutputTooShort { needed: usize, provided: usize },
    /// The rig JSON could not be read.
    RigJson { problem: &'static str },
    /// Servo `servo` (0-based; `usize::MAX` for the rig itself) has a bad value.
    RigValue { servo: usize, what: &'static str },
    /// Servo `servo` names a joint the model's skeleton does not have.
    RigUnknownJoint { servo: usize },
    /// A rig field that is not one, appears twice, or is missing: the servo (`usize::MAX` for
    /// the rig object itself) and the field's name.
    RigField { servo: usize, field: FieldName, problem: &'static str },
}

impl fmt::Display for Section {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Section::Header => write!(f, "header"),
            Section::Skeleton => write!(f, "skeleton"),
            Section::Normalization => write!(f, "normalisation"),
            Section::Coupling => write!(f, "trajectory coupling"),
            Section::Layer(n) => write!(f, "layer {n}"),
            Section::Schedule(n) => write!(f, "schedule {n}"),
            Section::Primer(n) => write!(f, "primer {n}"),
            Section::Styles => write!(f, "style table"),
            Section::Crc => write!(f, "CRC"),
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Error::Truncated { section, needed, available } => {
                write!(f, "weight blob truncated in the {section}: needs {needed} more bytes, {available} left")
            }
            Error::BadMagic => write!(f, "not a TEDi weight blob (magic is not TEDIBLOB)"),
            Error::UnsupportedVersion { found, supported } => {
                write!(f, "weight blob format version {found}; this core reads versions 1 to {supported}")
            }
            Error::LengthMismatch { header, actual } => {
                write!(f, "weight blob header says {header} bytes, the blob has {actual}")
            }
            Error::Misaligned { address } => {
                write!(f, "weight blob at address {address:#x} is not 4-byte aligned")
            }
            Error::BadCrc { stored, computed } => {
                write!(f, "weight blob CRC-32 mismatch: stored {stored:#010x}, computed {computed:#010x} (corrupted)")
            }
            Error::Inconsistent { section, what, found, expected } => {
                write!(f, "weight blob {section}: {what} is {found}, expected {expected}")
            }
            Error::Normalisation { channel, what, found } => write!(
                f,
                "weight blob normalisation: channel {channel}'s {what} is {found} (Q16), outside {}",
                if what.starts_with("mean") { "+-2^24" } else { "0..=2^24" }
            ),
            Error::TooLarge { what, found, max } => {
                write!(f, "weight blob: {what} is {found}, this core supports at most {max}")
            }
            Error::TrailingBytes { count } => write!(f, "weight blob has {count} unexpected bytes before its CRC"),
            Error::ArenaTooSmall { needed, provided } => {
                write!(f, "arena too small: the model needs {needed} i16 elements, {provided} given")
            }
            Error::NoSuchSchedule { index, available } => {
                write!(f, "schedule {index} requested, the blob has {available}")
            }
            Error::UnsupportedBlock { block } => {
                write!(f, "no schedule in the blob emits {block} frames per pass (the model was not built for it)")
            }
            Error::NoSuchStyle { index, available: 0 } => {
                write!(f, "style {index} requested, the blob has no style table")
            }
            Error::NoSuchStyle { index, available } => {
                write!(f, "style {index} requested, the blob has {available} (\"any\" included)")
            }
            Error::NoSuchPrimer { index, available } => write!(f, "primer {index} requested, the blob has {available}"),
            Error::PrimerLength { found, expected } => {
                write!(f, "primer has {found} values, expected {expected} (window x channels)")
            }
            Error::GuideLength { values, channels } => {
                write!(f, "guide has {values} values, not a whole number of {channels}-channel frames")
            }
            Error::GuideOutOfRange { at, frames, next_frame } => {
                write!(f, "guide of {frames} frames at frame {at} is out of range (next frame to emit is {next_frame})")
            }
            Error::TooManyGuides { max } => write!(f, "too many guides (at most {max} at once)"),
            Error::TrajectoryLength { values } => {
                write!(f, "trajectory has {values} values, not 3 (angular velocity, x, z) per frame")
            }
            Error::OutputTooShort { needed, provided } => {
                write!(f, "output slice holds {provided} values, {needed} needed")
            }
            Error::RigJson { problem } => write!(f, "rig JSON: {problem}"),
            Error::RigValue { servo: usize::MAX, what } => write!(f, "rig: bad {what}"),
            Error::RigValue { servo, what } => write!(f, "rig servo {servo}: bad {what}"),
            Error::RigField { servo: usize::MAX, field, problem } => write!(f, "rig: field \"{field}\" {problem}"),
            Error::RigField { servo, field, problem } => write!(f, "rig servo {servo}: field \"{field}\" {problem}"),
            Error::RigUnknownJoint { servo } => {
                write!(f, "rig servo {servo}: its joint is not in the model's skeleton")
            }
        }
    }
}

impl core::error::Error for Error {}

/// A field name quoted in an error, up to 24 bytes (longer names are cut, marked by `...`).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct FieldName {
    bytes: [u8; 24],
    len: u8,
    cut: bool,
}

impl FieldName {
    pub fn of(name: &[u8]) -> FieldName {
        let mut bytes = [0u8; 24];
        let n = name.len().min(24);
        if let (Some(d), Some(s)) = (bytes.get_mut(..n), name.get(..n)) {
            d.copy_from_slice(s);
        }
        FieldName { bytes, len: n as u8, cut: name.len() > 24 }
    }

    pub fn as_str(&self) -> &str {
        let b = self.bytes.get(..self.len as usize).unwrap_or(&[]);
        // A cut inside a character keeps the valid prefix.
        match core::str::from_utf8(b) {
            Ok(s) => s,
            Err(e) => core::str::from_utf8(b.get(..e.valid_up_to()).unwrap_or(&[])).unwrap_or(""),
        }
    }
}

impl fmt::Display for FieldName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}{}", self.as_str(), if self.cut { "..." } else { "" })
    }
}

impl fmt::Debug for FieldName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}
