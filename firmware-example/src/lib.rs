//! Placeholder for the Cortex-M4F firmware (a later issue): for now it only proves that
//! `tedi-core` links into a `no_std` consumer; CI builds it for `thumbv7em-none-eabihf`.
#![no_std]

pub use tedi_core::FeatureLayout;

/// The feature layout of the cmu-dance skeleton (21 joints, 4 contact points), checked at
/// compile time so a layout change is noticed here first.
pub const CMU_DANCE_LAYOUT: FeatureLayout = FeatureLayout::new(21, 4);
const _: () = assert!(CMU_DANCE_LAYOUT.channels() == 260);
