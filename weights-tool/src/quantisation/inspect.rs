//! Parameter and multiply-accumulate counts of a model, walked from the module itself in the
//! order of `Tedi::forward` (layer sizes are read from the weights, not from the config).

use crate::config::Config;
use crate::model::{ResBlock, Tedi};
use burn::module::Module;
use burn::nn::conv::Conv1d;
use burn::nn::Linear;
use std::fmt::Write;

#[derive(Default, Debug, Clone, Copy)]
pub struct Macs {
    /// Convolutions: what the device computes every pass.
    pub conv: u64,
    /// Level embedding MLP and FiLM projections: constant for a fixed inference schedule, so
    /// precomputable on the tool side.
    pub embedding: u64,
}

impl Macs {
    pub fn total(&self) -> u64 {
        self.conv + self.embedding
    }
}

fn conv_macs(c: &Conv1d, len_out: usize) -> u64 {
    let [cout, cin, k] = c.weight.val().dims();
    (cout * cin * k * len_out) as u64
}

fn linear_macs(l: &Linear, rows: usize) -> u64 {
    let [i, o] = l.weight.val().dims();
    (i * o * rows) as u64
}

fn block_macs(b: &ResBlock, len: usize, m: &mut Macs) {
    m.conv += conv_macs(&b.conv1, len) + conv_macs(&b.conv2, len);
    if let Some(s) = &b.skip {
        m.conv += conv_macs(s, len);
    }
    m.embedding += linear_macs(&b.film, len);
}

/// MACs of one pass over a window of `window` frames.
pub fn macs(model: &Tedi, window: usize) -> Macs {
    let mut m = Macs::default();
    m.embedding += linear_macs(&model.embed1, window) + linear_macs(&model.embed2, window);
    m.conv += conv_macs(&model.input, window);
    let mut len = window;
    let mut blocks = model.down_blocks.iter();
    for l in 0..model.levels {
        for _ in 0..model.blocks {
            if let Some(b) = blocks.next() {
                block_macs(b, len, &mut m);
            }
        }
        if l + 1 < model.levels {
            len /= 2;
            m.conv += conv_macs(&model.downs[l], len);
        }
    }
    for b in &model.mid {
        block_macs(b, len, &mut m);
    }
    let mut blocks = model.up_blocks.iter();
    for up in &model.ups {
        len *= 2;
        m.conv += conv_macs(up, len);
        for _ in 0..model.blocks.max(1) {
            if let Some(b) = blocks.next() {
                block_macs(b, len, &mut m);
            }
        }
    }
    m.conv += conv_macs(&model.output, len);
    m
}

pub fn count(model: &Tedi, config: &Config, channels: usize) -> String {
    let params = model.num_params();
    let m = macs(model, config.model.window);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "window        {} frames, {} channels, widths {:?}",
        config.model.window, channels, config.model.widths
    );
    let _ = writeln!(s, "parameters    {params} (budget 600000: {})", if params <= 600_000 { "ok" } else { "OVER" });
    let _ = writeln!(
        s,
        "MACs / pass   {} = {} convolutions + {} level embedding and FiLM (schedule-constant)",
        m.total(),
        m.conv,
        m.embedding
    );
    let _ = writeln!(s, "              budget 20000000: {}", if m.total() <= 20_000_000 { "ok" } else { "OVER" });
    for sch in &config.inference {
        let _ = writeln!(
            s,
            "schedule      history {:2}, {:2} slots x {} frames{}: {:.2} M conv MACs per emitted frame",
            sch.history,
            sch.slots,
            sch.block,
            sch.sampler_label(),
            m.conv as f64 / sch.block as f64 / 1e6
        );
    }
    s
}
