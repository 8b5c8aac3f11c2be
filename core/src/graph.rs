//! The network's topology, written once. [`walk`] visits the U-Net's steps in forward order
//! with the blob index of every layer; every consumer is a [`Visitor`] of that one walk:
//! [`Plan::of`] (what the parser expects of each layer), the integer forward pass
//! (`crate::net::forward`), and on the tool side the f64 mirror, the quantiser's layer list and
//! the blob writer.
//!
//! The network: an input conv; per resolution level `blocks` residual blocks, then (except at
//! the lowest resolution) the level's output kept for the decoder's skip and a stride-2 conv
//! down; `mid_blocks` residual blocks at the lowest resolution; per level on the way up a
//! nearest-upsample conv whose output is joined with the kept skip (channels: up conv first,
//! skip second), then `max(blocks, 1)` residual blocks, the first taking both halves; the head
//! (GroupNorm + SiLU with a per-channel affine, then the output conv).
//!
//! A residual block is five blob layers: GroupNorm + SiLU (per-channel affine), conv k = 3,
//! GroupNorm + FiLM + SiLU, conv k = 3, and the skip (a 1x1 conv when the channel count
//! changes, else a rescale), summed into the second conv's output.

use crate::dims::{Dims, MAX_LAYERS};
use heapless::Vec;

/// The shape of a conv layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvShape {
    pub cin: usize,
    pub cout: usize,
    pub kernel: usize,
    pub stride: usize,
    /// The input is upsampled x2 (nearest) first.
    pub upsample: bool,
}

impl ConvShape {
    const fn new(cin: usize, cout: usize, kernel: usize, stride: usize, upsample: bool) -> ConvShape {
        ConvShape { cin, cout, kernel, stride, upsample }
    }
}

/// A residual block: its five layers are blob layers `first..first + 5`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Block {
    pub first: usize,
    /// The block's ordinal, which is also the index of its FiLM table in a schedule.
    pub film: usize,
    pub cin: usize,
    pub cout: usize,
    pub level: usize,
}

impl Block {
    /// Blob layers per residual block.
    pub const LAYERS: usize = 5;
}

/// One consumer of the walk. `T` is whatever stands for a tensor: a place in the arena, an
/// f64 array, or nothing for a visitor that only records.
pub trait Visitor {
    type T;
    /// The input conv (blob layer `index`), at level 0.
    fn input(&mut self, index: usize, shape: ConvShape, x: Self::T) -> Self::T;
    /// A residual block.
    fn block(&mut self, block: Block, x: Self::T) -> Self::T;
    /// The encoder's output at `level`, kept for the skip of the decoder's `level`; returns
    /// the tensor the walk goes on with.
    fn keep_skip(&mut self, level: usize, x: Self::T) -> Self::T;
    /// The stride-2 conv from `level` to `level + 1`.
    fn down(&mut self, index: usize, shape: ConvShape, level: usize, x: Self::T) -> Self::T;
    /// The upsample conv from `level + 1` to `level`, joined with the skip kept at `level`.
    fn up(&mut self, index: usize, shape: ConvShape, level: usize, x: Self::T) -> Self::T;
    /// GroupNorm + SiLU (blob layer `norm`, `channels` wide, per-channel affine), then the
    /// output conv (blob layer `conv`).
    fn head(&mut self, norm: usize, channels: usize, conv: usize, shape: ConvShape, x: Self::T) -> Self::T;
}

/// Visits the network of `d` in forward order; returns the output and the number of blob
/// layers walked (the header's layer count).
pub fn walk<V: Visitor>(d: &Dims, v: &mut V, x: V::T) -> (V::T, usize) {
    let w = |l: usize| d.widths.get(l).copied().unwrap_or(0);
    let n = d.levels;
    let mut index = 0;
    let mut film = 0;
    let mut block = |v: &mut V, index: &mut usize, x: V::T, cin: usize, cout: usize, level: usize| {
        let b = Block { first: *index, film, cin, cout, level };
        *index += Block::LAYERS;
        film += 1;
        v.block(b, x)
    };
    let mut h = v.input(index, ConvShape::new(d.channels, w(0), d.in_kernel, 1, false), x);
    index += 1;
    for l in 0..n {
        for _ in 0..d.blocks {
            h = block(v, &mut index, h, w(l), w(l), l);
        }
        if l + 1 < n {
            h = v.keep_skip(l, h);
            h = v.down(index, ConvShape::new(w(l), w(l + 1), 3, 2, false), l, h);
            index += 1;
        }
    }
    for _ in 0..d.mid_blocks {
        h = block(v, &mut index, h, w(n - 1), w(n - 1), n - 1);
    }
    for l in (0..n.saturating_sub(1)).rev() {
        h = v.up(index, ConvShape::new(w(l + 1), w(l), 3, 1, true), l, h);
        index += 1;
        for k in 0..d.blocks.max(1) {
            let cin = if k == 0 { 2 * w(l) } else { w(l) };
            h = block(v, &mut index, h, cin, w(l), l);
        }
    }
    h = v.head(index, w(0), index + 1, ConvShape::new(w(0), d.channels, d.out_kernel, 1, false), h);
    (h, index + 2)
}

/// What the forward pass expects at each blob layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Expected {
    Conv(ConvShape),
    /// `film`: the affine comes from the schedule (FiLM), else per channel.
    Norm {
        channels: usize,
        film: bool,
    },
    /// Residual skip: a 1x1 conv when the channel count changes, else a rescale.
    Skip {
        cin: usize,
        cout: usize,
    },
}

/// The blob layers of a network, in forward order, each with its resolution level; `count`
/// keeps counting past the capacity so an oversized network is reported, not truncated.
#[derive(Clone, Debug, Default)]
pub struct Plan {
    pub layers: Vec<(Expected, usize), MAX_LAYERS>,
    pub count: usize,
}

impl Plan {
    fn push(&mut self, e: Expected, level: usize) {
        let _ = self.layers.push((e, level));
        self.count += 1;
    }

    pub fn of(d: &Dims) -> Plan {
        let mut p = Plan::default();
        let (_, count) = walk(d, &mut p, ());
        debug_assert_eq!(count, p.count, "graph: the walk's layer count disagrees with its layers");
        p
    }

    /// Blob layer `i`, if the network has it.
    pub fn get(&self, i: usize) -> Option<(Expected, usize)> {
        self.layers.get(i).copied()
    }

    /// Multiply-accumulates of the convs of one pass over a `window`-frame buffer, as the
    /// float network computes them (an upsample conv counted at its nominal kernel; the core's
    /// fold into two k = 2 convs does fewer).
    pub fn conv_macs(&self, window: usize) -> u64 {
        let mut macs = 0u64;
        for &(e, level) in self.layers.iter() {
            let len = (window >> level) as u64;
            macs += match e {
                Expected::Conv(c) => len * (c.cout * c.cin * c.kernel) as u64,
                Expected::Skip { cin, cout } if cin != cout => len * (cin * cout) as u64,
                _ => 0,
            };
        }
        macs
    }
}

impl Visitor for Plan {
    type T = ();
    fn input(&mut self, _: usize, shape: ConvShape, _: ()) {
        self.push(Expected::Conv(shape), 0);
    }
    fn block(&mut self, b: Block, _: ()) {
        let (cin, cout, l) = (b.cin, b.cout, b.level);
        self.push(Expected::Norm { channels: cin, film: false }, l);
        self.push(Expected::Conv(ConvShape::new(cin, cout, 3, 1, false)), l);
        self.push(Expected::Norm { channels: cout, film: true }, l);
        self.push(Expected::Conv(ConvShape::new(cout, cout, 3, 1, false)), l);
        self.push(Expected::Skip { cin, cout }, l);
    }
    fn keep_skip(&mut self, _: usize, _: ()) {}
    fn down(&mut self, _: usize, shape: ConvShape, level: usize, _: ()) {
        self.push(Expected::Conv(shape), level + 1);
    }
    fn up(&mut self, _: usize, shape: ConvShape, level: usize, _: ()) {
        self.push(Expected::Conv(shape), level);
    }
    fn head(&mut self, _: usize, channels: usize, _: usize, shape: ConvShape, _: ()) {
        self.push(Expected::Norm { channels, film: false }, 0);
        self.push(Expected::Conv(shape), 0);
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    fn dims(levels: usize, blocks: usize, mid_blocks: usize) -> Dims {
        Dims {
            channels: 260,
            joints: 21,
            contacts: 4,
            window: 64,
            levels,
            blocks,
            mid_blocks,
            groups: 8,
            in_kernel: 1,
            out_kernel: 3,
            schedules: 1,
            primers: 0,
            diffusion_levels: 64,
            fps: 30,
            buffer_frac_bits: 10,
            widths: [64, 80, 112, 0],
            layers: 0,
            arena_len: 0,
        }
    }

    /// Checks that the indices a visitor is given are consecutive and match the plan.
    struct Indices<'p> {
        plan: &'p Plan,
        next: usize,
        films: usize,
    }

    impl Indices<'_> {
        fn at(&mut self, i: usize, e: Expected) {
            assert_eq!(i, self.next, "layer index out of order");
            assert_eq!(self.plan.get(i).map(|p| p.0), Some(e), "layer {i}");
            self.next += 1;
        }
    }

    impl Visitor for Indices<'_> {
        type T = usize;
        fn input(&mut self, i: usize, s: ConvShape, x: usize) -> usize {
            self.at(i, Expected::Conv(s));
            x
        }
        fn block(&mut self, b: Block, x: usize) -> usize {
            assert_eq!(b.film, self.films);
            self.films += 1;
            assert_eq!(self.plan.get(b.first + 2).map(|p| p.0), Some(Expected::Norm { channels: b.cout, film: true }));
            assert_eq!(self.plan.get(b.first + 4).map(|p| p.1), Some(b.level));
            self.next += Block::LAYERS;
            x
        }
        fn keep_skip(&mut self, _: usize, x: usize) -> usize {
            x + 1
        }
        fn down(&mut self, i: usize, s: ConvShape, _: usize, x: usize) -> usize {
            self.at(i, Expected::Conv(s));
            x
        }
        fn up(&mut self, i: usize, s: ConvShape, _: usize, x: usize) -> usize {
            self.at(i, Expected::Conv(s));
            x - 1
        }
        fn head(&mut self, n: usize, ch: usize, c: usize, s: ConvShape, x: usize) -> usize {
            self.at(n, Expected::Norm { channels: ch, film: false });
            self.at(c, Expected::Conv(s));
            x
        }
    }

    #[test]
    fn the_default_network_has_37_layers_and_every_skip_is_consumed() {
        let d = dims(3, 1, 1);
        let plan = Plan::of(&d);
        assert_eq!(plan.count, 37);
        let films = plan.layers.iter().filter(|(e, _)| matches!(e, Expected::Norm { film: true, .. })).count();
        assert_eq!(films, 6);
        let mut v = Indices { plan: &plan, next: 0, films: 0 };
        let (open_skips, count) = walk(&d, &mut v, 0);
        assert_eq!((open_skips, count, v.next, v.films), (0, 37, 37, 6));
        // The first up block takes the conv's output and the skip: twice the level's width.
        assert_eq!(plan.get(24).map(|p| p.0), Some(Expected::Norm { channels: 160, film: false }));
    }

    #[test]
    fn other_depths_walk_consistently() {
        for (levels, blocks, mid) in [(1, 1, 0), (2, 2, 1), (4, 1, 2), (3, 2, 0)] {
            let mut d = dims(levels, blocks, mid);
            d.widths = [32, 48, 64, 80];
            for l in levels..4 {
                d.widths[l] = 0;
            }
            let plan = Plan::of(&d);
            let mut v = Indices { plan: &plan, next: 0, films: 0 };
            let (open, count) = walk(&d, &mut v, 0);
            assert_eq!((open, count), (0, plan.count), "levels {levels} blocks {blocks} mid {mid}");
            let blocks_walked = levels * blocks + mid + (levels - 1) * blocks.max(1);
            assert_eq!(plan.count, 1 + 5 * blocks_walked + 2 * (levels - 1) + 2);
        }
    }
}
