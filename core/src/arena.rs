//! The arena's layout: where the motion ring, the pending frames, the concat buffers of the
//! skips and the three work buffers lie, in i16 elements, fixed for a model.

use crate::dims::{Dims, MAX_LEVELS};

/// Arena regions (offsets in i16 elements), fixed for a model; see [`Regions::of`].
#[derive(Clone, Copy, Debug)]
pub struct Regions {
    pub ring: usize,
    pub x0_root: usize,
    pub pending: usize,
    pub concat: [usize; MAX_LEVELS],
    pub work: [usize; 3],
    pub total: usize,
}

impl Regions {
    pub fn of(d: &Dims, max_block: usize) -> Regions {
        let (k, c) = (d.window, d.channels);
        let mut at = 0;
        let mut take = |n: usize| {
            let s = at;
            at += n;
            s
        };
        let ring = take(k * c);
        let x0_root = take(3 * k);
        let pending = take(max_block * c);
        let mut concat = [0; MAX_LEVELS];
        let mut work_len = 0;
        for l in 0..d.levels {
            let w = d.widths.get(l).copied().unwrap_or(0);
            if l + 1 < d.levels {
                if let Some(slot) = concat.get_mut(l) {
                    *slot = take((k >> l) * 2 * w);
                }
                work_len = work_len.max((k >> l) * 2 * w);
            } else {
                work_len = work_len.max((k >> l) * w);
            }
        }
        let work = [take(work_len), take(work_len), take(work_len)];
        Regions { ring, x0_root, pending, concat, work, total: at }
    }
}

/// Where a tensor lives in the arena: position `t`, channel `c` is at
/// `base + ((t + rot) % len) * stride + c` (`rot` is the ring offset of the motion buffer).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct View {
    pub base: usize,
    pub len: usize,
    pub ch: usize,
    pub stride: usize,
    pub rot: usize,
}

impl View {
    #[inline]
    pub(crate) fn row(&self, t: usize) -> usize {
        if self.rot == 0 && t < self.len {
            return self.base + t * self.stride;
        }
        let p = if self.len == 0 { 0 } else { (t + self.rot) % self.len };
        self.base + p * self.stride
    }
}
