//! `tedi-core`: the `no_std`, heap-free side of TEDi.
//!
//! Status: this crate currently holds the per-frame feature layout (paper §3.1), shared by the
//! std-side encoder (`tedi-motion`) and later the device-side decoder, and the integer
//! requantisation / square-root primitives with their rounding rule ([`fixed`]). The quantised
//! U-Net, the ring-buffer streamer and the weight blob are not written yet.
#![no_std]
#![forbid(unsafe_code)]
// The core must never panic on data: no unwrap, expect, panic or unchecked indexing (tests may).
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::expect_used, clippy::panic, clippy::indexing_slicing))]

pub mod fixed;
pub mod layout;

pub use layout::{ChannelKind, FeatureLayout};
