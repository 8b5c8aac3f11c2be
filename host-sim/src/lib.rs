//! Library side of `tedi-sim`, so integration tests drive the same code as the binary.

pub mod bottango;
pub mod bus;
pub mod commands;
pub mod dmx;
pub mod drive;
pub mod inbox;
pub mod model;
pub mod osc_out;
pub mod outdir;
pub mod picture;
pub mod produce;
pub mod rig_check;
pub mod rigtool;
pub mod servo;
pub mod soak;
pub mod stream;
