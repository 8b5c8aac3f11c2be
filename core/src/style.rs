//! Styles: the blob's style table and the stream's style mix.
//!
//! The network's style input is a row of a learnt table added to the level embedding after
//! its MLP; every FiLM layer maps that embedding linearly, so a style moves each FiLM
//! layer's scale and shift by one constant per channel, whatever the position and level. The
//! blob folds the "any" row into the schedules' FiLM tables (an unstyled stream is the
//! unconditioned network) and stores, per other style and FiLM layer, the change from "any":
//! `i8` per channel times a power of two per layer, in the layer's FiLM units (the same scale
//! requantisation in every schedule, which the parser checks). A mix of styles (Q15 weights
//! summing to 1) moves the FiLM values by the weighted sum of the styles' changes: linear, as
//! in the float network, so a blend between two styles is exact up to rounding.
//!
//! # Section (format version 2; the header's `u16` at byte 60 is the style count)
//! 1. per style `[u8; 16]` name (NUL-padded; the first is "any", whose changes are zero and
//!    not stored);
//! 2. per FiLM layer `u8` scale exponent, `u8` shift exponent, `u16` reserved;
//! 3. per style after the first, per FiLM layer: `i8` scale change per channel, then `i8`
//!    shift change per channel; each style's record padded to 4 bytes.

use crate::blob::{Reader, ScheduleView, NAME_BYTES};
use crate::error::{Error, Section};
use heapless::Vec;

/// Styles a blob may carry, "any" included.
pub const MAX_STYLES: usize = 16;
/// Channels of a FiLM layer that a style table may move (the per-layer offsets live on the
/// stack during a pass: two `i16` each).
pub const MAX_STYLED_CHANNELS: usize = 128;
/// The largest exponent of a style change (`127 << 15` stays far inside an i32 scale sum).
pub const MAX_STYLE_EXPONENT: u8 = 15;
/// Q15 one: a mix's weights sum to this.
pub const STYLE_ONE: u32 = 1 << 15;

/// One FiLM layer's record within a style's row.
#[derive(Clone, Copy, Debug, Default)]
struct FilmSlot {
    /// Byte offset of the layer's scale changes in a style's row.
    at: usize,
    channels: usize,
    scale_exp: u8,
    shift_exp: u8,
}

/// A validated style table (zero-copy over the blob).
#[derive(Clone, Debug)]
pub struct StyleTable<'a> {
    names: &'a [u8],
    rows: &'a [u8],
    row_bytes: usize,
    films: Vec<FilmSlot, { crate::dims::MAX_FILM }>,
    count: usize,
}

impl<'a> StyleTable<'a> {
    /// Styles, "any" included.
    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Style `i`'s name (empty past the end or where it is not UTF-8).
    pub fn name(&self, i: usize) -> &'a str {
        crate::blob::nul_trimmed(self.names.get(i * NAME_BYTES..(i + 1) * NAME_BYTES).unwrap_or(&[]))
    }

    /// The styles' names in table order, "any" first.
    pub fn names(&self) -> impl Iterator<Item = &'a str> + '_ {
        (0..self.count).map(|i| self.name(i))
    }

    /// The index of the style named `name`.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.names().position(|n| n == name)
    }

    /// Bytes of one style's record (its changes of every FiLM layer, padded).
    pub fn row_bytes(&self) -> usize {
        self.row_bytes
    }

    /// FiLM layers the table moves (every one of the network's).
    pub fn film_layers(&self) -> usize {
        self.films.len()
    }

    /// FiLM layer `f`'s scale and shift exponents.
    pub fn exponents(&self, f: usize) -> Option<(u8, u8)> {
        self.films.get(f).map(|s| (s.scale_exp, s.shift_exp))
    }

    /// Style `s`'s (`1..len()`) changes of FiLM layer `f` as `i8` bytes: scale, then shift.
    pub fn changes(&self, s: usize, f: usize) -> Option<(&'a [u8], &'a [u8])> {
        let slot = *self.films.get(f)?;
        let row = self.rows.get(s.checked_sub(1)? * self.row_bytes..s * self.row_bytes)?;
        let scale = row.get(slot.at..slot.at + slot.channels)?;
        let shift = row.get(slot.at + slot.channels..slot.at + 2 * slot.channels)?;
        Some((scale, shift))
    }

    /// The offsets `mix` adds to FiLM layer `f`'s scale and shift, per channel, into `out`:
    /// `round(sum_s w_s d_s 2^e / 2^15)`, saturated to i16. `false` when the mix moves
    /// nothing (all weight on "any"), `out` then untouched.
    pub fn offsets(&self, f: usize, mix: &StyleMix, out: &mut FilmOffset) -> bool {
        if mix.is_any() {
            return false;
        }
        let Some(slot) = self.films.get(f) else { return false };
        let ch = slot.channels.min(MAX_STYLED_CHANNELS);
        // |sum w d| <= 16 x 65535 x 127 < 2^31; the shift by the exponent in i64, saturated
        // to i16 (not counted, as the styled rows are not: [`FilmOffset::styled_row`]).
        let round = |v: i32, e: u8| {
            crate::fixed::round_shift((v as i64) << e, 15).clamp(i16::MIN as i64, i16::MAX as i64) as i16
        };
        let byte = |b: &[u8], c: usize| b.get(c).copied().unwrap_or(0) as i8 as i32;
        for c in 0..ch {
            let (mut a, mut b) = (0i32, 0i32);
            for (s, &w) in mix.weights.iter().enumerate().take(self.count).skip(1).filter(|(_, w)| **w != 0) {
                let Some((scale, shift)) = self.changes(s, f) else { continue };
                a += w as i32 * byte(scale, c);
                b += w as i32 * byte(shift, c);
            }
            if let (Some(da), Some(db)) = (out.scale.get_mut(c), out.shift.get_mut(c)) {
                *da = round(a, slot.scale_exp);
                *db = round(b, slot.shift_exp);
            }
        }
        out.channels = ch;
        true
    }

    /// Reads the section (the reader at its start) for `count` styles over FiLM layers of
    /// `films` channels each, and checks that every schedule's FiLM layer shares the first
    /// schedule's scale requantisation (a change is in those units).
    pub(crate) fn parse(
        r: &mut Reader<'a>,
        count: usize,
        films: &[(usize, usize)],
        schedules: &[ScheduleView],
    ) -> Result<StyleTable<'a>, Error> {
        r.section = Section::Styles;
        let bad = |what, found: usize, expected: usize| Error::Inconsistent {
            section: Section::Styles,
            what,
            found: found as u32,
            expected: expected as u32,
        };
        if !(2..=MAX_STYLES).contains(&count) {
            return Err(bad("style count (\"any\" and 1 to 15 more)", count, MAX_STYLES));
        }
        let names = r.take(count * NAME_BYTES)?;
        let mut slots: Vec<FilmSlot, { crate::dims::MAX_FILM }> = Vec::new();
        let mut at = 0;
        for (f, &(_, channels)) in films.iter().enumerate() {
            let scale_exp = r.u8()?;
            let shift_exp = r.u8()?;
            r.u16()?;
            if channels > MAX_STYLED_CHANNELS {
                return Err(bad("channels of a styled FiLM layer", channels, MAX_STYLED_CHANNELS));
            }
            if scale_exp.max(shift_exp) > MAX_STYLE_EXPONENT {
                return Err(bad(
                    "style change exponent",
                    scale_exp.max(shift_exp) as usize,
                    MAX_STYLE_EXPONENT as usize,
                ));
            }
            let requant = |s: &ScheduleView| s.film.get(f).map(|a| a.scale_requant);
            if schedules.iter().any(|s| requant(s) != schedules.first().and_then(requant)) {
                return Err(bad("FiLM layer whose scale requantisation differs between schedules (index)", f, 0));
            }
            let _ = slots.push(FilmSlot { at, channels, scale_exp, shift_exp });
            at += 2 * channels;
        }
        let row_bytes = at.div_ceil(4) * 4;
        let rows = r.take((count - 1) * row_bytes)?;
        let table = StyleTable { names, rows, row_bytes, films: slots, count };
        for (i, name) in table.names().enumerate() {
            if name.is_empty() || table.index(name) != Some(i) {
                return Err(bad("style name (empty, not UTF-8 or repeated) at index", i, 0));
            }
        }
        Ok(table)
    }
}

/// Weights of the styles (Q15, indexed like the table, "any" first). A style's change is its
/// weight times its change from "any", so "any"'s own weight does not count: weights summing
/// to [`STYLE_ONE`] blend styles; a style alone above one pushes further from "any" (its
/// strength, up to 2).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StyleMix {
    pub weights: [u16; MAX_STYLES],
}

impl StyleMix {
    /// All weight on one style.
    pub const fn pure(style: usize) -> StyleMix {
        let mut weights = [0u16; MAX_STYLES];
        let i = if style < MAX_STYLES { style } else { 0 };
        // 2^15 fits a u16; `i` is in range (const: no `get_mut`).
        #[allow(clippy::indexing_slicing)]
        {
            weights[i] = STYLE_ONE as u16;
        }
        StyleMix { weights }
    }

    /// One style at `strength` (Q15: [`STYLE_ONE`] is the style as trained; at most 2^16 - 1).
    pub fn strong(style: usize, strength: u16) -> StyleMix {
        let mut m = StyleMix::pure(style);
        if let Some(w) = m.weights.get_mut(style).filter(|_| style > 0) {
            *w = strength;
        }
        m
    }

    /// Unstyled: all weight on "any".
    pub fn is_any(&self) -> bool {
        self.weights.iter().skip(1).all(|&w| w == 0)
    }

    /// The style with the largest weight (the first on a tie).
    pub fn dominant(&self) -> usize {
        let mut best = 0;
        for (i, &w) in self.weights.iter().enumerate() {
            if w > self.weights.get(best).copied().unwrap_or(0) {
                best = i;
            }
        }
        best
    }
}

impl Default for StyleMix {
    fn default() -> Self {
        StyleMix::pure(0)
    }
}

/// A style switch in progress: from the mix at the switch to another, linearly over `fade`
/// frames from frame `start`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct StyleBlend {
    pub from: StyleMix,
    pub to: StyleMix,
    pub start: u64,
    pub fade: u32,
}

impl StyleBlend {
    /// The mix at output frame `frame`: per style `(from (fade - done) + to done) / fade`
    /// (rounded down), `done` the frames of the fade gone by.
    pub fn mix_at(&self, frame: u64) -> StyleMix {
        if self.fade == 0 || frame >= self.start.saturating_add(self.fade as u64) {
            return self.to;
        }
        // `fade` below 2^16 (the streamer clamps it): the products fit a u32.
        let fade = self.fade.min(u16::MAX as u32);
        let done = frame.saturating_sub(self.start).min(fade as u64) as u32;
        let mut weights = [0u16; MAX_STYLES];
        for (w, (&f, &t)) in weights.iter_mut().zip(self.from.weights.iter().zip(&self.to.weights)) {
            *w = ((f as u32 * (fade - done) + t as u32 * done) / fade) as u16;
        }
        StyleMix { weights }
    }

    /// Whether the blend has reached its target at `frame`.
    pub fn done_at(&self, frame: u64) -> bool {
        frame >= self.start.saturating_add(self.fade as u64)
    }
}

/// One FiLM layer's offsets for a pass: per channel, added to every position's scale and
/// shift (word-aligned for the kernel's `LDM`).
#[derive(Clone, Debug)]
#[repr(C, align(4))]
pub struct FilmOffset {
    pub scale: [i16; MAX_STYLED_CHANNELS],
    pub shift: [i16; MAX_STYLED_CHANNELS],
    pub channels: usize,
}

impl FilmOffset {
    pub const fn new() -> FilmOffset {
        FilmOffset { scale: [0; MAX_STYLED_CHANNELS], shift: [0; MAX_STYLED_CHANNELS], channels: 0 }
    }

    /// Channel `c`'s scale and shift offsets (zero past the layer's channels).
    #[inline]
    pub fn at(&self, c: usize) -> (i16, i16) {
        (self.scale.get(c).copied().unwrap_or(0), self.shift.get(c).copied().unwrap_or(0))
    }

    /// One row of a FiLM table (`i16` little-endian scale and shift bytes) with the offsets
    /// added, saturated to i16 (not counted: the quantiser sizes each FiLM layer's scale for
    /// every style's values, so only a strength above one can reach the limits), into the
    /// `scale` and `shift` byte buffers (`tedi_kernels::add_sat_16`).
    pub(crate) fn styled_row(&self, sc: &[u8], sh: &[u8], scale: &mut [u8], shift: &mut [u8]) {
        let ch = sc.len() / 2;
        let ok = tedi_kernels::add_sat_16(scale, sc, self.scale.get(..ch).unwrap_or(&[])).is_ok()
            && tedi_kernels::add_sat_16(shift, sh, self.shift.get(..ch).unwrap_or(&[])).is_ok();
        debug_assert!(ok, "style: a FiLM row and its offsets differ in length (validation bug)");
    }
}

impl Default for FilmOffset {
    fn default() -> Self {
        FilmOffset::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_blend_moves_linearly_between_its_mixes() {
        let b = StyleBlend { from: StyleMix::pure(2), to: StyleMix::pure(5), start: 100, fade: 30 };
        assert_eq!(b.mix_at(90), StyleMix::pure(2));
        assert_eq!(b.mix_at(130), StyleMix::pure(5));
        let half = b.mix_at(115);
        assert_eq!((half.weights[2], half.weights[5]), (16384, 16384));
        for f in 95..140 {
            let m = b.mix_at(f);
            let sum: u32 = m.weights.iter().map(|&w| w as u32).sum();
            assert!((STYLE_ONE - 1..=STYLE_ONE).contains(&sum), "frame {f}: {sum}");
        }
        // A switch mid-blend starts from the mix as it stands.
        let c = StyleBlend { from: half, to: StyleMix::pure(1), start: 115, fade: 10 };
        let m = c.mix_at(120);
        assert_eq!((m.weights[2], m.weights[5], m.weights[1]), (8192, 8192, 16384));
        let now = StyleBlend { from: half, to: StyleMix::pure(3), start: 0, fade: 0 };
        assert_eq!(now.mix_at(0), StyleMix::pure(3));
        // Strength: the style's weight alone grows; "any" keeps its own.
        let strong = StyleMix::strong(4, 49152);
        assert_eq!((strong.weights[0], strong.weights[4], strong.dominant()), (0, 49152, 4));
        assert_eq!(StyleMix::strong(0, 49152), StyleMix::pure(0));
    }
}
