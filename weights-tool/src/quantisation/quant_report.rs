//! What a quantised blob is and how far it is from the float model: `inspect --blob`'s sizes,
//! the integer pass against the float pass on streaming buffers, and the accuracy lines
//! `quantize` prints.

use crate::bundle::Bundle;
use crate::mirror::{FloatNet, Walk};
use crate::quantize::{sat_i16, Quantized};
use crate::sampler::Sampler;
use anyhow::{Context, Result};
use tedi_core::graph::Plan;

/// Runs the core's integer forward pass on one float buffer (quantised to the buffer format);
/// returns x0 in normalised float units.
pub fn core_predict(model: &tedi_core::blob::Model, schedule: usize, buffer: &[f64]) -> Result<Vec<f64>> {
    Ok(core_predict_stats(model, schedule, None, buffer)?.0)
}

/// Sizes and costs of a blob, as `tedi-weights inspect --blob` prints them.
pub fn describe_blob(bytes: &[u8]) -> Result<String> {
    use std::fmt::Write;
    let m = tedi_core::blob::Model::parse(bytes).map_err(|e| anyhow::anyhow!("{e}"))?;
    let d = m.dims;
    let plan = Plan::of(&d);
    let (mut weights, mut biases, mut macs) = (0usize, 0usize, 0usize);
    let mut gn_values = 0usize;
    let mut per_layer = Vec::new();
    for (i, (layer, (_, level))) in m.layers.iter().zip(plan.layers.iter()).enumerate() {
        let len = d.window >> level;
        match layer {
            tedi_core::blob::Layer::Conv(c) => {
                weights += c.weights.len();
                biases += c.cout;
                let n = c.cout * c.cin * c.kernel * len;
                macs += n;
                per_layer.push((n, i, c.cin, c.cout, c.kernel, len));
            }
            tedi_core::blob::Layer::Norm(n) => gn_values += n.channels * len,
            tedi_core::blob::Layer::Rescale(_) => {}
        }
    }
    let film_values: usize = m.schedules.first().map(|s| s.film.iter().map(|f| f.scale.len()).sum()).unwrap_or(0);
    let mut o = String::new();
    let version = if m.styles.is_some() { tedi_core::blob::VERSION } else { tedi_core::blob::VERSION_UNSTYLED };
    writeln!(o, "blob: {} bytes (flash), format version {version}", m.bytes)?;
    writeln!(
        o,
        "model: window {}, channels {}, joints {}, widths {:?}, blocks {}, mid {}, groups {}, {} layers",
        d.window,
        d.channels,
        d.joints,
        &d.widths[..d.levels],
        d.blocks,
        d.mid_blocks,
        d.groups,
        d.layers
    )?;
    writeln!(
        o,
        "buffer format: i16 with {} fraction bits (range +-{})",
        d.buffer_frac_bits,
        1 << (15 - d.buffer_frac_bits)
    )?;
    writeln!(
        o,
        "parameters: {weights} int8 conv weights + {biases} i32 biases (embedding MLP and FiLM folded into tables)"
    )?;
    writeln!(o, "per-schedule FiLM tables: {film_values} (scale, shift) pairs = {} bytes each", 4 * film_values)?;
    writeln!(
        o,
        "multiply-accumulates per pass: {macs} ({:.2} M) in convolutions, plus {gn_values} group-norm/SiLU values",
        macs as f64 / 1e6
    )?;
    for (i, s) in m.schedules.iter().enumerate() {
        // Staggered: the frames of a block do not share one level.
        let staggered = (0..s.slots).any(|j| {
            let first = s.history + j * s.block;
            (first..first + s.block).any(|p| s.level.get(p) != s.level.get(first))
        });
        writeln!(
            o,
            "schedule {i}: history {}, {} slots x {} frames{}: {:.2} M MACs per emitted frame",
            s.history,
            s.slots,
            s.block,
            if staggered { " (levels staggered)" } else { "" },
            macs as f64 / s.block as f64 / 1e6
        )?;
    }
    per_layer.sort_by_key(|p| std::cmp::Reverse(p.0));
    writeln!(o, "costliest layers (MACs per pass):")?;
    for (n, i, cin, cout, k, len) in per_layer.iter().take(6) {
        writeln!(
            o,
            "  layer {i:2}: conv {cin} -> {cout}, kernel {k}, {len} positions: {:.2} M ({:.0}%)",
            *n as f64 / 1e6,
            100.0 * *n as f64 / macs as f64
        )?;
    }
    if let Some(t) = &m.styles {
        let names: Vec<&str> = t.names().collect();
        let bytes = (t.len() - 1) * t.row_bytes();
        writeln!(o, "styles: {names:?} ({bytes} bytes of per-channel FiLM changes)")?;
    }
    let names: Vec<&str> = m.primers.iter().map(|p| p.name()).collect();
    writeln!(o, "primers: {names:?} ({} bytes each)", 2 * d.window * d.channels)?;
    writeln!(o, "arena: {} i16 elements = {} bytes (RAM)", d.arena_len, 2 * d.arena_len)?;
    Ok(o)
}

/// Error of the integer pass against the float (burn) pass on one buffer.
#[derive(Clone, Copy, Debug, Default)]
pub struct PassError {
    /// RMS(core - float) / RMS(float) over all x0 values.
    pub relative_rms: f64,
    /// Largest |core - float| (normalised units).
    pub max_abs: f64,
    /// Largest |f64 graph - burn|: checks that the mirrored graph is the model.
    pub graph_max_abs: f64,
    pub saturations: u64,
    /// Least-squares slope of core on float x0 (through the origin): below 1 the integer
    /// network predicts calmer frames than the float one, which compounds over a stream.
    pub gain: f64,
}

/// Compares the blob's integer pass with the float model on streaming buffers met by the
/// float sampler (seeds not used for calibration), per schedule of the blob.
pub fn pass_errors(b: &Bundle, q: &Quantized, primer: &str, buffers: usize, seed: u64) -> Result<Vec<PassError>> {
    pass_errors_styled(b, q, primer, buffers, seed, 0)
}

/// [`pass_errors`] with every pass, float and integer, asking for style `style` (an index of
/// the blob's style table; 0 is "any").
pub fn pass_errors_styled(
    b: &Bundle,
    q: &Quantized,
    primer: &str,
    buffers: usize,
    seed: u64,
    style: usize,
) -> Result<Vec<PassError>> {
    let model = tedi_core::blob::Model::parse(&q.blob).map_err(|e| anyhow::anyhow!("{e}"))?;
    let net = FloatNet::from_model(&b.model, model.dims, b.config.model.level_features)?;
    let p = b.primer(primer)?;
    let n = net.style.len();
    if style > 0 && style >= n {
        anyhow::bail!("style {style} asked for; the model has {n} (\"any\" included)");
    }
    let mix = (n > 0).then(|| crate::quantize_styles::one_hot(style, n));
    let core_mix = tedi_core::style::StyleMix::pure(style);
    let mut out = Vec::new();
    for (si, s) in q.schedules.iter().enumerate() {
        let film = net.film_tables_styled(&s.levels(b.config.diffusion.levels), mix.as_deref().unwrap_or(&[]));
        let mut sampler = Sampler::new(&b.model, &b.config, *s, b.meta.channels, &p, seed)?;
        sampler.style = mix.as_ref().map(|m| m.iter().map(|&v| v as f32).collect());
        let mut e = PassError::default();
        let (mut num, mut den, mut cross) = (0f64, 0f64, 0f64);
        for _ in 0..buffers {
            for _ in 0..7 {
                sampler.step();
            }
            let buf: Vec<f64> = sampler.buffer.iter().map(|&v| v as f64).collect();
            let float: Vec<f64> = sampler.predict().into_iter().map(f64::from).collect();
            let graph = net.forward(&buf, &film, 1.0, &mut Walk::default());
            let (core, sat) = core_predict_stats(&model, si, Some(&core_mix), &buf)?;
            e.saturations += sat;
            for ((c, f), g) in core.iter().zip(&float).zip(&graph) {
                num += (c - f).powi(2);
                den += f * f;
                cross += c * f;
                e.max_abs = e.max_abs.max((c - f).abs());
                e.graph_max_abs = e.graph_max_abs.max((g - f).abs());
            }
        }
        e.relative_rms = (num / den.max(1e-30)).sqrt();
        e.gain = cross / den.max(1e-30);
        out.push(e);
    }
    Ok(out)
}

fn core_predict_stats(
    model: &tedi_core::blob::Model,
    schedule: usize,
    style: Option<&tedi_core::style::StyleMix>,
    buffer: &[f64],
) -> Result<(Vec<f64>, u64)> {
    let d = model.dims;
    let s_buf = 2f64.powi(d.buffer_frac_bits as i32);
    let regions = tedi_core::arena::Regions::of(&d, model.schedules.iter().map(|s| s.block).max().unwrap_or(1));
    let mut arena = vec![0i16; regions.total];
    for (dst, &v) in arena[regions.ring..].iter_mut().zip(buffer) {
        *dst = sat_i16(v * s_buf);
    }
    let sched = model.schedule(schedule).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut out = vec![0f64; d.window * d.channels];
    let mut stats = tedi_core::net::Stats::default();
    tedi_core::net::forward(model, sched, style, &regions, &mut arena, 0, &mut stats, |t, row, _| {
        for (c, &v) in row.iter().enumerate() {
            out[t * d.channels + c] = v as f64 / s_buf;
        }
    });
    Ok((out, stats.total_saturations()))
}

/// The accuracy lines `quantize` prints.
pub fn accuracy_report(b: &Bundle, q: &Quantized) -> Result<String> {
    use std::fmt::Write;
    let mut o = String::new();
    let primer = b.primer_names().first().cloned().context("no primer")?;
    let errs = pass_errors(b, q, &primer, 4, 9999)?;
    for (s, e) in q.schedules.iter().zip(&errs) {
        writeln!(
            o,
            "schedule H={} {}x{}{}: integer vs float x0 on 4 streaming buffers: relative RMS {:.4}, gain {:.4}, max |err| {:.4}, {} saturations; f64 graph vs burn max |diff| {:.1e}",
            s.history, s.slots, s.block, s.sampler_label(), e.relative_rms, e.gain, e.max_abs, e.saturations, e.graph_max_abs
        )?;
    }
    for (k, name) in b.meta.styles.iter().enumerate().filter(|_| b.config.model.styles > 0) {
        let errs = pass_errors_styled(b, q, &primer, 4, 9999, k + 1)?;
        for (s, e) in q.schedules.iter().zip(&errs) {
            writeln!(
                o,
                "  style {name}: schedule H={} {}x{}{}: relative RMS {:.4}, gain {:.4}, max |err| {:.4}, {} saturations; f64 graph vs burn {:.1e}",
                s.history, s.slots, s.block, s.sampler_label(), e.relative_rms, e.gain, e.max_abs, e.saturations, e.graph_max_abs
            )?;
        }
    }
    Ok(o)
}
