//! `tedi-kernels`: the inner loops of the TEDi core's integer network and sampler, one kernel
//! per file, each as a portable reference and, on Armv7E-M (Cortex-M4/M7, DSP extension), as
//! Thumb-2 assembly built around `SMLAD` (two 16 x 16 multiplies and a 32-bit accumulate in one
//! instruction).
//!
//! The assembly exists because stable Rust has no `core::arch::arm` DSP intrinsics and LLVM
//! does not block registers across output channels and positions on its own. Every entry
//! point is safe: it checks lengths and alignment, and takes the portable path where the
//! assembly's preconditions do not hold, so both paths return the same bits for every input
//! (tested on the host against naive sums, and on the part by the firmware's kernel
//! self-test against `tedi-core`'s scalar reference convolution).
//!
//! Which path a build uses: [`PATH`]. `TEDI_KERNELS=portable` at build time forces the
//! portable kernels on the part (to measure what the assembly buys).
#![no_std]
#![deny(unsafe_op_in_unsafe_fn)]

pub mod add_sat;
pub mod mac3x1;
pub mod mac3x2;
pub mod norm;
pub mod posterior;
pub mod stats;
pub mod widen;
#[cfg(tedi_x86)]
mod x86;

pub use add_sat::{add_sat_16, add_sat_16_portable};
pub use mac3x1::mac_3x1;
pub use mac3x2::{dot16, mac_3x2, mac_3x2_rows, mac_3x2_rows_store, packed_index, Requant3, Rows, Store, OUTS};
pub use norm::{norm_affine_silu, NormParams, NormRow, Silu, SILU_ENTRIES};
pub use posterior::{gauss_q12, posterior_noise, GaussTail, GAUSS_ENTRIES};
pub use stats::{group_stats, GroupRows};
pub use widen::{add_16, widen_3, widen_3_portable};

/// Whether this build's packed weights are interleaved by input pair ([`packed_index`]): then
/// the weights of the three channels for fan-in `a..b` (`a`, `b` even) are the one block
/// `3 a..3 b`, whatever the fan-in.
pub const PACKED_BY_PAIR: bool = cfg!(tedi_dsp);

/// The kernels this build runs: `"armv7e-m dsp"` or `"portable"` (on x86_64 hosts the portable
/// sums take an AVX2 path where the CPU has it: [`host_simd`]).
pub const PATH: &str = if cfg!(tedi_dsp) { "armv7e-m dsp" } else { "portable" };

/// Whether the portable kernels run their x86_64 AVX2 path on this machine.
pub fn host_simd() -> bool {
    #[cfg(tedi_x86)]
    {
        x86::available()
    }
    #[cfg(not(tedi_x86))]
    {
        false
    }
}

/// A kernel's inputs do not have the lengths it needs (a caller bug; nothing was computed).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LengthMismatch {
    pub x0: usize,
    pub x1: usize,
    pub w: usize,
}

#[cfg(test)]
mod tests {
    /// A xorshift64 stream for the kernels' randomised tests.
    pub(crate) fn xorshift(mut state: u64) -> impl FnMut() -> u64 {
        move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        }
    }
}
