//! `tedi-weights bench`: performance side by side in one run: time per pass and emitted
//! frames per second of the integer core and of the burn float network (one host thread for
//! the core; burn's flex backend as configured), multiply-accumulates per emitted frame for
//! TEDi, for the outpainting baseline and for the paper's reference configuration (computed by
//! the same counter from its hyper-parameters), and how the cost grows with the window.

use crate::bundle::Bundle;
use crate::config::ModelConfig;
use crate::inspect::macs;
use crate::model::Tedi;
use crate::sampler::Sampler;
use anyhow::{Context, Result};
use burn::prelude::*;
use std::fmt::Write;
use std::time::Instant;
use tedi_core::blob::Model;
use tedi_core::stream::{Primer, Streamer};

fn time_core(model: &Model, schedule: usize, passes: usize) -> Result<f64> {
    let mut arena = vec![0i16; Streamer::arena_len(model)];
    let mut st =
        Streamer::new(model, schedule, &mut arena, Primer::Bundled(0), 1).map_err(|e| anyhow::anyhow!("{e}"))?;
    let b = model.schedule(schedule).map_err(|e| anyhow::anyhow!("{e}"))?.block;
    let mut out = vec![0i16; b * model.dims.channels];
    st.step(&mut out).map_err(|e| anyhow::anyhow!("{e}"))?; // warm-up
    let t0 = Instant::now();
    for _ in 0..passes {
        st.step(&mut out).map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(t0.elapsed().as_secs_f64() / passes as f64)
}

fn time_float(b: &Bundle, schedule: usize, passes: usize) -> Result<f64> {
    let layout = b.config.inference[schedule];
    let primer = b.primer(&b.primer_names()[0])?;
    let mut s = Sampler::new(&b.model, &b.config, layout, b.meta.channels, &primer, 1)?;
    s.step();
    let t0 = Instant::now();
    for _ in 0..passes {
        s.step();
    }
    Ok(t0.elapsed().as_secs_f64() / passes as f64)
}

/// Conv MACs per pass of a network built from `cfg` for `channels` feature channels.
pub fn conv_macs_of(cfg: &ModelConfig, channels: usize) -> u64 {
    let model = Tedi::new(cfg, channels, &Device::flex());
    macs(&model, cfg.window).conv
}

pub fn run(model_dir: &std::path::Path, blob_path: &std::path::Path, passes: usize) -> Result<String> {
    let b = Bundle::load(model_dir)?;
    let bytes = std::fs::read(blob_path).with_context(|| format!("reading {}", blob_path.display()))?;
    // Large heap blocks are 16-byte aligned; the parser reports it if not.
    let model = Model::parse(&bytes).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut o = String::new();
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    writeln!(
        o,
        "host: {cpu}, {} logical CPUs; {passes} passes per figure after one warm-up pass",
        std::thread::available_parallelism().map_or(1, |n| n.get())
    )?;
    writeln!(o)?;
    writeln!(o, "| schedule | core (i16/int8), ms per pass | core frames/s | burn f32, ms per pass | burn frames/s | float / core time |")?;
    writeln!(o, "|---|---|---|---|---|---|")?;
    let sch = crate::diffusion::Schedule::cosine(b.config.diffusion.levels, b.config.diffusion.cosine_s);
    for (bi, s) in model.schedules.iter().enumerate() {
        let ci = b
            .config
            .inference
            .iter()
            .position(|l| crate::quantize::blob_schedule_is(s, l, &sch))
            .context("blob schedule not in the model config")?;
        let core = time_core(&model, bi, passes)?;
        let float = time_float(&b, ci, passes)?;
        writeln!(
            o,
            "| H={} {}x{}{} | {:.2} | {:.0} | {:.2} | {:.0} | {:.2} |",
            s.history,
            s.slots,
            s.block,
            b.config.inference[ci].sampler_label(),
            core * 1e3,
            s.block as f64 / core,
            float * 1e3,
            s.block as f64 / float,
            float / core
        )?;
    }
    let c = b.meta.channels;
    let pass = conv_macs_of(&b.config.model, c);
    writeln!(o)?;
    writeln!(o, "| method | conv MACs per emitted frame |")?;
    writeln!(o, "|---|---|")?;
    for l in &b.config.inference {
        let macs = pass as f64 / l.block as f64 / 1e6;
        writeln!(o, "| TEDi {} | {macs:.2} M |", l.label())?;
    }
    // Outpainting baseline (the same network as a fixed-window model): each window of K
    // frames in-paints its first K/2 from the previous window and runs all T levels to emit
    // the other K/2 frames.
    let (k, t) = (b.config.model.window, b.config.diffusion.levels);
    writeln!(
        o,
        "| outpainting baseline (window {k}, {t} levels, {} new frames per window) | {:.2} M |",
        k / 2,
        (pass * t as u64) as f64 / (k / 2) as f64 / 1e6
    )?;
    // The paper's public configuration: 283 channels, base width 256 with multipliers (2, 4),
    // window 500 (levels 500 in the paper's buffer: one pass per frame).
    let paper = ModelConfig { window: 500, widths: vec![256, 512, 1024], ..b.config.model.clone() };
    let paper_pass = conv_macs_of(&paper, 283);
    writeln!(
        o,
        "| paper reference network (283 ch, widths 256/512/1024, window 500), one frame per pass | {:.0} M |",
        paper_pass as f64 / 1e6
    )?;
    writeln!(o)?;
    writeln!(
        o,
        "| window | conv MACs per pass = per emitted frame with B = 1 (default widths) | ratio to window {k} |"
    )?;
    writeln!(o, "|---|---|---|")?;
    for w in [32usize, 64, 128, 256, 512] {
        let cfg = ModelConfig { window: w, ..b.config.model.clone() };
        let m = conv_macs_of(&cfg, c);
        writeln!(o, "| {w} | {:.2} M | {:.2} |", m as f64 / 1e6, m as f64 / pass as f64)?;
    }
    Ok(o)
}
