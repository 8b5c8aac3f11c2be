//! Quantisation: the float (burn) model -> the core's weight blob.
//!
//! 1. The f64 mirror (`crate::mirror`) runs the core's walk in f64 on the burn weights.
//! 2. Calibration runs it on real primers noised by each schedule's ramp and on buffers met
//!    along float streaming rollouts; every layer output keeps its largest magnitude. Noise
//!    levels differ per buffer position, so all positions of real streaming buffers are
//!    covered (not only clean or only noisy frames).
//! 3. Each tensor gets a scale `max * margin / 32767`; GroupNorm+SiLU outputs are Q10; conv
//!    input scales are folded into int8 weights per output channel; everything constant for a
//!    schedule (level embeddings, FiLM, posterior coefficients) is precomputed here.

use crate::bundle::Bundle;
use crate::config::InferenceSchedule;
use crate::diffusion::Schedule;
use crate::mirror::{FConv, FLayer, FloatNet, Walk, Q10};
use crate::quantize_styles;
use crate::sampler::Sampler;
use anyhow::{bail, Context, Result};
use tedi_core::blob::{self, Dims};
use tedi_core::blob_write::{name_field, AffineSpec, JointSpec, LayerSpec, PrimerSpec, ScheduleSpec, Spec};
use tedi_core::fixed::Requant;
use tedi_core::graph::{Expected, Plan};
use tedi_motion::features;

/// Settings of `tedi-weights quantize`.
#[derive(Clone, Debug)]
pub struct QuantizeOptions {
    /// Indices into the config's inference schedules to include.
    pub schedules: Vec<usize>,
    /// Bundled primer names to include (all when empty).
    pub primers: Vec<String>,
    /// Float streaming steps per (primer, schedule) for calibration.
    pub calibration_steps: usize,
    /// Headroom on each calibrated range.
    pub margin: f64,
    pub seed: u64,
}

impl Default for QuantizeOptions {
    fn default() -> Self {
        QuantizeOptions { schedules: Vec::new(), primers: Vec::new(), calibration_steps: 96, margin: 1.5, seed: 1 }
    }
}

/// A quantised model: the blob and what the calibration saw.
pub struct Quantized {
    pub blob: Vec<u8>,
    pub buffer_frac_bits: u32,
    pub calibration_passes: usize,
    pub walk: Walk,
    pub schedules: Vec<InferenceSchedule>,
}

/// A blob's dimensions for a network config and a skeleton of `joints` joints and `contacts`
/// contact points (`channels` = 4 + 12 joints + contacts), with the layer count and the arena
/// length of `schedules` schedules emitting at most `max_block` frames per pass.
#[allow(clippy::too_many_arguments)]
pub fn network_dims(
    config: &crate::config::Config,
    channels: usize,
    joints: usize,
    contacts: usize,
    fps: usize,
    schedules: usize,
    primers: usize,
    max_block: usize,
) -> Dims {
    let m = &config.model;
    let mut widths = [0; blob::MAX_LEVELS];
    for (w, &v) in widths.iter_mut().zip(&m.widths) {
        *w = v;
    }
    let mut d = Dims {
        channels,
        joints,
        contacts,
        window: m.window,
        levels: m.widths.len(),
        blocks: m.blocks,
        mid_blocks: m.mid_blocks,
        groups: m.groups,
        in_kernel: m.in_kernel,
        out_kernel: m.out_kernel,
        schedules,
        primers,
        diffusion_levels: config.diffusion.levels,
        fps,
        buffer_frac_bits: 0,
        widths,
        layers: 0,
        arena_len: 0,
    };
    d.layers = Plan::of(&d).count;
    d.arena_len = blob::arena_len(&d, max_block);
    d
}

/// The dimensions of a model folder's blob.
pub fn dims_of(b: &Bundle, schedules: usize, primers: usize, max_block: usize) -> Dims {
    let (skel, fps) = (&b.meta.skeleton, b.meta.fps.round() as usize);
    network_dims(&b.config, b.meta.channels, skel.num_joints(), skel.contacts.len(), fps, schedules, primers, max_block)
}

/// Primer frames noised by a schedule's ramp (the float sampler's rule, own noise).
fn calibration_buffers(
    b: &Bundle,
    layout: InferenceSchedule,
    primer: &[f32],
    steps: usize,
    seed: u64,
) -> Result<Vec<Vec<f64>>> {
    let mut s = Sampler::new(&b.model, &b.config, layout, b.meta.channels, primer, seed)?;
    let mut out = vec![s.buffer.iter().map(|&v| v as f64).collect()];
    for step in 0..steps {
        s.step();
        // Every 4th buffer: positions move by one block per step, so this still visits each
        // frame at every level of the ramp.
        if step % 4 == 3 {
            out.push(s.buffer.iter().map(|&v| v as f64).collect());
        }
    }
    Ok(out)
}

fn q16(v: f64) -> i32 {
    (v * 65536.0).round().clamp(i32::MIN as f64, i32::MAX as f64) as i32
}

pub(crate) fn sat_i16(v: f64) -> i16 {
    tedi_core::fixed::real_to_i16(v, 0)
}

fn requant(r: f64) -> Result<Requant> {
    Requant::from_real(r).with_context(|| format!("scale {r} has no fixed-point representation"))
}

/// A schedule coefficient in Q30, as the blob stores it.
pub fn q30(v: f64) -> i32 {
    (v * 2f64.powi(30)).round() as i32
}

/// Whether a blob schedule holds the posterior of `layout` (same layout and levels, `ct` at every noisy
/// position, so the same eta, and the same fresh noise against each level's: the same noise
/// scale): schedules that differ only in their sampler share a layout.
pub fn blob_schedule_is(view: &tedi_core::blob::ScheduleView<'_>, layout: &InferenceSchedule, sch: &Schedule) -> bool {
    let same = view.history == layout.history && view.slots == layout.slots && view.block == layout.block;
    let level = layout.levels(sch.levels());
    // The levels too: a staggered schedule shares its history, slots and block with one that is not.
    let same = same && level.iter().enumerate().all(|(p, &l)| view.level.get(p) as usize == l);
    same && sch.buffer_posteriors(layout).iter().enumerate().skip(layout.history).all(|(p, &(_, ct, sigma))| {
        // Sigma and the level's noise share the blob's fold, so their ratio is the float's.
        let ratio = view.post_sigma.get(p) as f64 / view.noise_s.get(p).max(1) as f64;
        let want = sigma / (1.0 - sch.alpha_bar[level[p]]).sqrt();
        p < view.post_ct.len() && view.post_ct.get(p) == q30(ct) && (ratio - want).abs() < 1e-4
    })
}

pub fn quantize(b: &Bundle, opts: &QuantizeOptions) -> Result<Quantized> {
    if !(opts.margin.is_finite() && opts.margin >= 1.0) {
        bail!("calibration margin {} must be a finite number of at least 1", opts.margin);
    }
    let all: Vec<usize> = (0..b.config.inference.len()).collect();
    let sched_idx = if opts.schedules.is_empty() { all } else { opts.schedules.clone() };
    let mut schedules = Vec::new();
    for &i in &sched_idx {
        schedules.push(
            *b.config
                .inference
                .get(i)
                .with_context(|| format!("schedule {i} does not exist; the model has {}", b.config.inference.len()))?,
        );
    }
    let primer_names = if opts.primers.is_empty() { b.primer_names() } else { opts.primers.clone() };
    if primer_names.is_empty() {
        bail!("the model has no primers to calibrate on");
    }
    if primer_names.len() > blob::MAX_PRIMERS {
        bail!("{} primers given, a blob holds at most {}", primer_names.len(), blob::MAX_PRIMERS);
    }
    let primers: Vec<Vec<f32>> = primer_names.iter().map(|n| b.primer(n)).collect::<Result<_>>()?;
    let max_block = schedules.iter().map(|s| s.block).max().unwrap_or(1);
    let mut dims = dims_of(b, schedules.len(), primers.len(), max_block);
    let net = FloatNet::from_model(&b.model, dims, b.config.model.level_features)?;
    let t = b.config.diffusion.levels;
    let films: Vec<_> = schedules.iter().map(|s| net.film_tables(&s.levels(t))).collect();
    let changes = if net.style.is_empty() { None } else { Some(quantize_styles::style_changes(&net, &b.meta.styles)?) };
    // Calibration visits every style: buffer k of a schedule runs with style k mod styles.
    let n_styles = net.style.len().max(1);
    let styled_films: Vec<Vec<_>> = schedules
        .iter()
        .enumerate()
        .map(|(si, s)| match changes {
            Some(_) => (0..n_styles)
                .map(|k| net.film_tables_styled(&s.levels(t), &quantize_styles::one_hot(k, n_styles)))
                .collect(),
            None => vec![films[si].clone()],
        })
        .collect();

    // Calibration: float passes over real streaming buffers of every schedule and primer.
    let mut walk = Walk::default();
    let mut buffer_max = 0f64;
    let mut passes = 0;
    for (si, s) in schedules.iter().enumerate() {
        for (pi, p) in primers.iter().enumerate() {
            let seed = opts.seed.wrapping_add((si * 100 + pi) as u64);
            for (k, buf) in calibration_buffers(b, *s, p, opts.calibration_steps, seed)?.into_iter().enumerate() {
                let film = &styled_films[si][(k + pi) % styled_films[si].len()];
                let x0 = net.forward(&buf, film, 1.0, &mut walk);
                buffer_max = buf.iter().chain(&x0).fold(buffer_max, |m, v| m.max(v.abs()));
                passes += 1;
            }
        }
    }
    let frac = ((32767.0 / (buffer_max * opts.margin)).log2().floor() as i32).clamp(6, 12) as u32;
    dims.buffer_frac_bits = frac;
    let s_buf = 2f64.powi(-(frac as i32));
    let scales: Vec<f64> = walk.max.iter().map(|&m| (m * opts.margin).max(1e-6) / 32767.0).collect();
    // One more walk with the scales assigned, to learn each layer's input scales.
    let mut qwalk = Walk { scales: Some(scales.clone()), ..Default::default() };
    let probe = primers[0].iter().map(|&v| v as f64).collect::<Vec<_>>();
    net.forward(&probe, &films[0], s_buf, &mut qwalk);

    // Skeleton.
    let skel = &b.meta.skeleton;
    let joints = skel
        .joints
        .iter()
        .map(|joint| JointSpec {
            parent: joint.parent.map_or(-1, |p| p as i16),
            name: name_field(&joint.name),
            offset: [0, 1, 2].map(|k| q16(joint.offset[k])),
        })
        .collect();
    let norm = &b.meta.normalization;
    let layout = features::layout(skel);
    let mut coupling = Vec::new();
    for j in 0..layout.joints {
        let vx = layout.velocities() + 3 * j;
        for (root, v) in [(1, vx), (2, vx + 2)] {
            coupling.push(requant(norm.std[root] as f64 / norm.std[v] as f64)?);
        }
    }
    // Layers, in the walk's order.
    let plan = Plan::of(&dims);
    let mut layers = Vec::with_capacity(plan.count);
    for (i, (e, _)) in plan.layers.iter().enumerate() {
        let ins = &qwalk.in_scales[i];
        layers.push(match (&net.layers[i], e) {
            (FLayer::Conv(c), Expected::Conv(_)) => {
                // Output scale: the layer's own (for a block's second conv that is the block
                // sum's, recorded at its index), or the buffer format for the last layer.
                let s_out = if i + 1 == plan.count { s_buf } else { scales[i] };
                conv_spec(i, c, ins, &walk.input_mean(i), s_out)?
            }
            (FLayer::Conv(c), Expected::Skip { .. }) => conv_spec(i, c, ins, &walk.input_mean(i), scales[i - 1])?,
            (FLayer::Identity, Expected::Skip { .. }) => LayerSpec::Rescale(requant(ins[0] / scales[i - 1])?),
            (FLayer::Norm(n), Expected::Norm { film, .. }) => {
                let cg = n.channels / n.groups;
                let eps_q8 = (0..n.groups)
                    .map(|g| {
                        let s = ins[g * cg];
                        (n.eps / (s * s) * 256.0).round().min(i32::MAX as f64) as i32
                    })
                    .collect();
                let affine = if *film { None } else { Some(affine_spec(&n.gamma, &n.beta)?) };
                LayerSpec::Norm { channels: n.channels, groups: n.groups, eps_q8, affine }
            }
            (l, e) => bail!("layer {i}: float layer {l:?} does not match the plan's {e:?}"),
        });
    }
    // Schedules.
    let sch = Schedule::cosine(t, b.config.diffusion.cosine_s);
    let noise_fold = 2f64.powi(frac as i32 - tedi_core::noise::NOISE_FRAC_BITS as i32);
    // A styled blob's FiLM layers share one scale across schedules, wide enough for every style.
    let film_units: Option<Vec<f64>> =
        changes.as_ref().map(|c| quantize_styles::shared_scale_max(&films, c).iter().map(|m| m / 32767.0).collect());
    let mut blob_schedules = Vec::new();
    for (si, s) in schedules.iter().enumerate() {
        let level = s.levels(t);
        let k = level.len();
        let (mut c0, mut ct, mut sg, mut na, mut ns) = (vec![0; k], vec![0; k], vec![0; k], vec![0; k], vec![0; k]);
        let posteriors = sch.buffer_posteriors(s);
        for p in 0..k {
            let ab = sch.alpha_bar[level[p]];
            na[p] = q30(ab.sqrt());
            ns[p] = q30((1.0 - ab).sqrt() * noise_fold);
            if p >= s.history {
                let (a, c, sigma) = posteriors[p];
                c0[p] = q30(a);
                ct[p] = q30(c);
                // A positive sigma must stay positive: it decides whether noise is drawn.
                sg[p] = if sigma > 0.0 { q30(sigma * noise_fold).max(1) } else { 0 };
            }
        }
        blob_schedules.push(ScheduleSpec {
            history: s.history,
            slots: s.slots,
            block: s.block,
            level: level.iter().map(|&l| l as u16).collect(),
            post_c0: c0,
            post_ct: ct,
            post_sigma: sg,
            noise_a: na,
            noise_s: ns,
            film: films[si]
                .iter()
                .enumerate()
                .map(|(f, (a, bb))| match &film_units {
                    Some(u) => affine_spec_in(a, bb, u[f]),
                    None => affine_spec(a, bb),
                })
                .collect::<Result<_>>()?,
        });
    }
    let primer_specs = primer_names
        .iter()
        .zip(&primers)
        .map(|(name, p)| PrimerSpec { name: name_field(name), frames: buffer_frames(p, frac) })
        .collect();
    let spec = Spec {
        dims,
        joints,
        contact_joints: skel.contacts.iter().map(|c| c.joint as u16).collect(),
        mean: norm.mean.iter().map(|&m| q16(m as f64)).collect(),
        std: norm.std.iter().map(|&s| q16(s as f64)).collect(),
        coupling,
        layers,
        schedules: blob_schedules,
        primers: primer_specs,
        styles: match (&changes, &film_units) {
            (Some(c), Some(u)) => Some(quantize_styles::table_spec(&b.meta.styles, c, u)?),
            _ => None,
        },
    };
    let blob = spec.write();
    tedi_core::blob::Model::parse(&blob).map_err(|e| anyhow::anyhow!("the written blob does not parse: {e}"))?;
    Ok(Quantized { blob, buffer_frac_bits: frac, calibration_passes: passes, walk, schedules })
}

/// Frames (normalised f32, frame-major) in the buffer format of `frac_bits` fraction bits,
/// saturated to i16: how primers go into a blob and guides and clips into a stream.
pub fn buffer_frames(frames: &[f32], frac_bits: u32) -> Vec<i16> {
    frames.iter().map(|&v| tedi_core::fixed::real_to_i16(v as f64, frac_bits)).collect()
}

/// An affine table: i16 scales with one requant (scale = largest magnitude / 32767), i16 Q10
/// shifts.
fn affine_spec(a: &[f64], b: &[f64]) -> Result<AffineSpec> {
    let amax = a.iter().fold(0f64, |m, v| m.max(v.abs())).max(1e-9);
    affine_spec_in(a, b, amax / 32767.0)
}

/// An affine table with scales in units of `sa`.
fn affine_spec_in(a: &[f64], b: &[f64], sa: f64) -> Result<AffineSpec> {
    Ok(AffineSpec {
        scale: a.iter().map(|&v| sat_i16(v / sa)).collect(),
        shift: b.iter().map(|&v| sat_i16(v / Q10)).collect(),
        scale_requant: requant(sa)?,
    })
}

/// A conv layer: int8 weights per output channel (input scales folded in), i32 biases,
/// requantisation to `s_out`. Bias correction: rounding the weights changes each output's
/// mean by `sum (w_q - w) E[x]`, which no later layer undoes and which the streaming buffer
/// accumulates over its passes (seen as a calmer integer stream); the bias takes it back,
/// from the calibration walks' input means `in_mean` (empty: no correction).
fn conv_spec(i: usize, c: &FConv, in_scales: &[f64], in_mean: &[f64], s_out: f64) -> Result<LayerSpec> {
    if in_scales.len() != c.cin {
        bail!("layer {i}: {} input scales for {} input channels", in_scales.len(), c.cin);
    }
    let mut sw = vec![0f64; c.cout];
    let mut bias_shift = Vec::with_capacity(c.cout);
    let mut q = Vec::with_capacity(c.cout * c.k * c.cin);
    for o in 0..c.cout {
        let folded = |j: usize, ci: usize| c.w[(o * c.cin + ci) * c.k + j] * in_scales[ci];
        let m = (0..c.k)
            .flat_map(|j| (0..c.cin).map(move |ci| (j, ci)))
            .fold(0f64, |m, (j, ci)| m.max(folded(j, ci).abs()));
        sw[o] = if m > 0.0 { m / 127.0 } else { 1.0 };
        let mut shift = 0f64;
        for j in 0..c.k {
            for ci in 0..c.cin {
                let qv = (folded(j, ci) / sw[o]).round().clamp(-127.0, 127.0);
                q.push(qv as i8);
                if let Some(mean) = in_mean.get(ci) {
                    // In accumulator units of this output: (q - w / sw) x_int, x_int = x / s_in.
                    shift += (qv - folded(j, ci) / sw[o]) * mean / in_scales[ci];
                }
            }
        }
        bias_shift.push(shift);
    }
    let room = (i32::MAX as i64 - 127 * 32768 * (c.cin * c.k) as i64) as f64;
    let bias = (0..c.cout).map(|o| (c.b[o] / sw[o] - bias_shift[o]).round().clamp(-room, room) as i32).collect();
    let requant = sw.iter().map(|&s| requant(s / s_out)).collect::<Result<_>>()?;
    Ok(LayerSpec::Conv {
        cin: c.cin,
        cout: c.cout,
        kernel: c.k,
        stride: c.stride,
        upsample: c.upsample,
        weights: q,
        bias,
        requant,
    })
}
