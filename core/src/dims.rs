//! A network's dimensions (a blob header's) and the capacities of this build: every buffer
//! the core sizes ahead is sized from these.

pub const MAX_CHANNELS: usize = 512;
pub const MAX_JOINTS: usize = 32;
pub const MAX_CONTACTS: usize = 8;
pub const MAX_LEVELS: usize = 4;
pub const MAX_WINDOW: usize = 256;
pub const MAX_LAYERS: usize = 64;
pub const MAX_FILM: usize = 24;
pub const MAX_SCHEDULES: usize = 8;
pub const MAX_PRIMERS: usize = 8;
/// Group-norm statistics stay exact in i64 up to this many values per group.
pub const MAX_GROUP_VALUES: usize = 16384;
/// `in channels x kernel` at most this, so `|sum w x| < 127 * 32768 * 512 = 2^31 - 2^21`.
pub const MAX_FAN_IN: usize = 512;

/// Header dimensions of a blob.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims {
    pub channels: usize,
    pub joints: usize,
    pub contacts: usize,
    pub window: usize,
    pub levels: usize,
    pub blocks: usize,
    pub mid_blocks: usize,
    pub groups: usize,
    pub in_kernel: usize,
    pub out_kernel: usize,
    pub schedules: usize,
    pub primers: usize,
    pub diffusion_levels: usize,
    pub fps: usize,
    /// The motion buffer holds normalised values as i16 with this many fraction bits.
    pub buffer_frac_bits: u32,
    pub widths: [usize; MAX_LEVELS],
    pub layers: usize,
    pub arena_len: usize,
}
