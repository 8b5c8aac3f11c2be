//! `tedi-core`: the `no_std`, heap-free side of TEDi: the weight blob ([`blob`]), the integer
//! network ([`net`]), the ring-buffer streamer ([`stream`]), the Gaussian noise generator
//! ([`noise`]) and the fixed-point pose decoder ([`decode`]). Integer arithmetic only, so every
//! target produces the same bits; the rounding and saturation rules are in [`fixed`].
#![no_std]
#![forbid(unsafe_code)]
// The core must never panic on data: no unwrap, expect, panic or unchecked indexing (tests may).
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::expect_used, clippy::panic, clippy::indexing_slicing))]

pub mod arena;
pub mod attention;
pub mod blob;
#[cfg(feature = "alloc")]
pub mod blob_write;
pub mod check;
pub mod command;
mod conv;
pub mod decode;
pub mod dims;
pub mod error;
pub mod fixed;
pub mod graph;
pub mod layout;
pub mod limits;
pub mod live;
pub mod net;
pub mod noise;
mod norm;
pub mod osc;
pub mod rig;
mod rig_fields;
pub mod stream;
pub mod style;
pub mod tables;

pub use error::{Error, Section};

/// A value that validation guarantees (a size `Model::parse` checked, a region the arena
/// layout holds): `None` is a bug in the core, loud in debug builds (every test), while the
/// fallback keeps release builds free of panics.
#[inline(always)]
#[track_caller]
pub(crate) fn guaranteed<T>(v: Option<T>, fallback: T) -> T {
    debug_assert!(v.is_some(), "tedi-core: a value that validation guarantees is missing");
    match v {
        Some(v) => v,
        None => fallback,
    }
}
pub use layout::{ChannelKind, FeatureLayout};
