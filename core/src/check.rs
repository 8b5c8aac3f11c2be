//! The kernel self-test: every conv and group-norm layer of a blob, and the sampler's posterior
//! step, run by the scalar reference and by the fast path on the same pseudo-random input,
//! every output and the clamp count compared. It runs wherever the core runs, so the firmware
//! runs it on the part (the assembly kernels) and the tests on the host (the portable ones);
//! [`check_layer`] and [`check_posterior`] also time both paths with the caller's clock, which
//! is how the firmware measures instructions per MAC and per value.

use crate::arena::View;
use crate::blob::{Layer, Model, ScheduleView};
use crate::conv::{conv, conv_reference, Scratch, Skip, Span};
use crate::error::Error;
use crate::graph::{Expected, Plan};
use crate::noise::Gaussian;
use crate::norm::{group_norm_silu, group_norm_silu_reference};
use crate::stream::{posterior_row, posterior_row_reference};

/// What a layer check ran.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayerKind {
    Conv,
    /// A residual block's second conv with its skip path (rescale or 1x1 conv) fused, as the
    /// forward pass runs it.
    ConvWithSkip,
    /// Group norm, affine or FiLM, and SiLU (FiLM ones in place, as the forward pass runs them).
    Norm,
    /// The sampler's posterior step with its noise draws ([`check_posterior`]).
    Posterior,
}

/// One layer's check: the fast path against the reference on the same input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayerCheck {
    pub layer: usize,
    pub kind: LayerKind,
    /// Multiply-accumulates (convs, a fused skip conv's included) or values (norms).
    pub work: u64,
    /// Outputs compared, and how many differ.
    pub values: usize,
    pub mismatches: usize,
    /// Clamps counted by the reference and by the fast path (for a norm, over both its runs:
    /// an input made to clamp, then the timed one).
    pub saturations: [u32; 2],
    /// The caller's clock around the reference and around the fast path.
    pub ticks: [u64; 2],
    /// CRC-32 of the fast path's outputs (little-endian i16), for comparing machines.
    pub crc: u32,
}

/// Deterministic activations: a xorshift stream, mostly within +-4096 with one value in 16 at
/// full i16 range, so the clamps are exercised too.
fn fill(dst: &mut [i16], seed: u32) {
    let mut s = seed | 1;
    for v in dst.iter_mut() {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        *v = if s & 15 == 0 { (s >> 16) as i16 } else { ((s >> 16) as i16) >> 3 };
    }
}

fn view(base: usize, len: usize, ch: usize) -> View {
    View { base, len, ch, stride: ch, rot: 0 }
}

/// Checks layer `layer` of `model` (FiLM norms take their affine from `sched`). Returns `None`
/// for layers that are checked as part of another (a rescale skip) or have no work. The arena
/// holds the input, the skip input and both outputs.
///
/// # Errors
/// [`Error::ArenaTooSmall`] when the arena cannot hold them; [`Error::Inconsistent`] when the
/// blob's layers do not follow its header's plan (a blob that `Model::parse` accepted always
/// does).
pub fn check_layer(
    model: &Model,
    sched: &ScheduleView,
    layer: usize,
    arena: &mut [i16],
    seed: u32,
    clock: &mut impl FnMut() -> u64,
) -> Result<Option<LayerCheck>, Error> {
    let d = &model.dims;
    let plan = Plan::of(d);
    let bad = |what| Error::Inconsistent { section: crate::Section::Layer(layer as u16), what, found: 0, expected: 1 };
    let Some(&(expected, level)) = plan.layers.get(layer) else { return Ok(None) };
    let len = d.window >> level;
    let films = plan.layers.iter().take(layer).filter(|(e, _)| matches!(e, Expected::Norm { film: true, .. })).count();
    let mut scratch = Scratch::new();
    let mut sats = [0u32; 2];
    let ticks: [u64; 2];
    // A norm layer's first, clamping run (see below): its mismatches and the CRC state after it.
    let (mut pre_mismatches, mut pre_crc) = (0, !0u32);
    let (kind, work, values, out) = match (expected, model.layers.get(layer)) {
        (Expected::Conv(_) | Expected::Skip { .. }, Some(Layer::Conv(c))) => {
            let (cin, cout, stride, upsample, kernel) = (c.cin, c.cout, c.stride, c.upsample, c.kernel);
            let len_in = if upsample { len / 2 } else { len * stride };
            // The residual path when the next layer is this conv's skip: its input channels and
            // its layer.
            let skip_of = match (expected, plan.layers.get(layer + 1), model.layers.get(layer + 1)) {
                (
                    Expected::Conv(_),
                    Some((Expected::Skip { cin, .. }, _)),
                    Some(l @ (Layer::Rescale(_) | Layer::Conv(_))),
                ) => Some((*cin, l)),
                _ => None,
            };
            let skip_ch = skip_of.map_or(0, |(sc, _)| sc);
            let (xn, sn, yn) = (len_in * cin, len * skip_ch, len * cout);
            let need = xn + sn + 2 * yn;
            if arena.len() < need {
                return Err(Error::ArenaTooSmall { needed: need, provided: arena.len() });
            }
            fill(arena.get_mut(..xn + sn).unwrap_or(&mut []), seed);
            // The first layer reads the ring: check it through a rotated view.
            let x = View { rot: if layer == 0 { 7 % len_in.max(1) } else { 0 }, ..view(0, len_in, cin) };
            let sx = view(xn, len, skip_ch);
            let skip = match skip_of {
                Some((_, Layer::Rescale(q))) => Skip::Rescale(*q, sx),
                Some((_, Layer::Conv(s))) => Skip::Conv(s, sx),
                _ => Skip::None,
            };
            let kind = if matches!(skip, Skip::None) { LayerKind::Conv } else { LayerKind::ConvWithSkip };
            let (y0, y1) = (xn + sn, xn + sn + yn);
            let span = Span { begin: 0, end: len };
            let t0 = clock();
            conv_reference(arena, x, view(y0, len, cout), c, skip, span, &mut sats[0]);
            let t1 = clock();
            conv(arena, x, view(y1, len, cout), c, skip, span, &mut sats[1], &mut scratch);
            let t2 = clock();
            ticks = [t1.wrapping_sub(t0), t2.wrapping_sub(t1)];
            let taps = if upsample { 3 } else { kernel };
            let skip_macs = if let Skip::Conv(s, _) = skip { (len * s.cin * s.cout) as u64 } else { 0 };
            (kind, (len * cout * taps * cin) as u64 + skip_macs, yn, (y0, y1))
        }
        (Expected::Norm { channels, film }, Some(Layer::Norm(n))) => {
            let affine = if film { sched.film.get(films).copied() } else { n.affine };
            let affine = affine.ok_or(bad("norm affine"))?;
            // A styled blob's FiLM norms run with a style's offsets: half "any", half the last
            // style.
            let mut offset = crate::style::FilmOffset::new();
            let styled = match (&model.styles, film) {
                (Some(t), true) => {
                    let mut mix = crate::style::StyleMix::pure(0);
                    if let (Some(a), Some(z)) = (mix.weights.first_mut(), t.len().checked_sub(1)) {
                        *a = 1 << 14;
                        if let Some(w) = mix.weights.get_mut(z) {
                            *w = 1 << 14;
                        }
                    }
                    t.offsets(films, &mix, &mut offset)
                }
                _ => false,
            };
            let style = styled.then_some(&offset);
            let vn = len * channels;
            if arena.len() < 3 * vn {
                return Err(Error::ArenaTooSmall { needed: 3 * vn, provided: arena.len() });
            }
            let (y0, y1) = (vn, 2 * vn);
            // FiLM norms run in place in the forward pass: copy the input to both outputs.
            let x = |y: usize| if film { view(y, len, channels) } else { view(0, len, channels) };
            let run = |arena: &mut [i16], sats: &mut [u32; 2], clock: &mut dyn FnMut() -> u64| {
                if film {
                    arena.copy_within(0..vn, y0);
                    arena.copy_within(0..vn, y1);
                }
                let t0 = clock();
                group_norm_silu_reference(arena, x(y0), view(y0, len, channels), n, &affine, film, style, &mut sats[0]);
                let t1 = clock();
                group_norm_silu(arena, x(y1), view(y1, len, channels), n, &affine, film, style, &mut sats[1]);
                let t2 = clock();
                [t1.wrapping_sub(t0), t2.wrapping_sub(t1)]
            };
            // First an input whose rows clamp (not timed): small values with one outlier at each
            // end of the window, so those rows normalise far past the i16 range and the fast
            // path redoes them with counting (the assembly learns of a clamp from the Q flag).
            let inp = arena.get_mut(..vn).unwrap_or(&mut []);
            fill(inp, seed ^ 0x5EED);
            inp.iter_mut().for_each(|v| *v >>= 5);
            if let Some(first) = inp.first_mut() {
                *first = i16::MAX;
            }
            if let Some(last) = inp.last_mut() {
                *last = i16::MIN;
            }
            let mut spiky = [0u32; 2];
            run(arena, &mut spiky, &mut || 0);
            let (a, b) = (arena.get(y0..y0 + vn).unwrap_or(&[]), arena.get(y1..y1 + vn).unwrap_or(&[]));
            pre_mismatches = a.iter().zip(b).filter(|(p, q)| p != q).count();
            pre_crc = crc32(!0, b);
            fill(arena.get_mut(..vn).unwrap_or(&mut []), seed);
            ticks = run(arena, &mut sats, clock);
            sats = [sats[0].saturating_add(spiky[0]), sats[1].saturating_add(spiky[1])];
            (LayerKind::Norm, vn as u64, vn, (y0, y1))
        }
        (Expected::Skip { .. }, Some(Layer::Rescale(_))) => return Ok(None),
        _ => return Err(bad("layer kind against the plan")),
    };
    let (a, b) = (arena.get(out.0..out.0 + values).unwrap_or(&[]), arena.get(out.1..out.1 + values).unwrap_or(&[]));
    let mismatches =
        pre_mismatches + a.iter().zip(b).filter(|(p, q)| p != q).count() + values.abs_diff(a.len().min(b.len()));
    let crc = !crc32(pre_crc, b);
    Ok(Some(LayerCheck { layer, kind, work, values, mismatches, saturations: sats, ticks, crc }))
}

/// The sampler's posterior step with fresh noise over every noisy slot of `sched` (its own
/// coefficients), on rows of the model's channels: the definition against the fast path the
/// streamer runs, the same draws for both, outputs and clamp counts compared, on
/// [`check_layer`]'s inputs; then one row at the largest coefficients the fast path takes
/// (`c0 = ct = 2^30`, the noisiest slot's sigma) on full-range inputs, where about a quarter of
/// the values clamp. `layer` is the blob's layer count (the step follows the network); `work`
/// and `values` are the values stepped.
///
/// # Errors
/// [`Error::ArenaTooSmall`] for fewer than three rows of the model's channels.
pub fn check_posterior(
    model: &Model,
    sched: &ScheduleView,
    arena: &mut [i16],
    seed: u32,
    clock: &mut impl FnMut() -> u64,
) -> Result<LayerCheck, Error> {
    let c = model.dims.channels;
    if arena.len() < 3 * c {
        return Err(Error::ArenaTooSmall { needed: 3 * c, provided: arena.len() });
    }
    let (x0, rest) = arena.split_at_mut(c);
    let (want, rest) = rest.split_at_mut(c);
    let got = rest.get_mut(..c).unwrap_or(&mut []);
    let (mut g_ref, mut g_fast) = (Gaussian::new(seed as u64), Gaussian::new(seed as u64));
    let (mut sats, mut ticks, mut mismatches, mut values, mut crc) = ([0u32; 2], [0u64; 2], 0, 0, !0u32);
    let (first, end) = (sched.history, model.dims.window);
    for t in first..=end {
        let coef = if t < end {
            [sched.post_c0.get(t), sched.post_ct.get(t), sched.post_sigma.get(t)]
        } else {
            [1 << 30, 1 << 30, sched.post_sigma.get(end.saturating_sub(1))]
        };
        fill(x0, seed ^ (t as u32).wrapping_mul(0x9E37_79B9));
        fill(want, seed ^ (t as u32).wrapping_mul(0x85EB_CA6B));
        if t == end {
            x0.iter_mut().chain(want.iter_mut()).for_each(|v| *v = v.wrapping_mul(8));
        }
        got.copy_from_slice(want);
        let t0 = clock();
        posterior_row_reference(want, x0, coef, &mut g_ref, &mut sats[0]);
        let t1 = clock();
        posterior_row(got, x0, coef, &mut g_fast, &mut sats[1]);
        let t2 = clock();
        ticks = [ticks[0].wrapping_add(t1.wrapping_sub(t0)), ticks[1].wrapping_add(t2.wrapping_sub(t1))];
        mismatches += want.iter().zip(got.iter()).filter(|(a, b)| a != b).count();
        crc = crc32(crc, got);
        values += c;
    }
    let kind = LayerKind::Posterior;
    let layer = model.layers.len();
    Ok(LayerCheck { layer, kind, work: values as u64, values, mismatches, saturations: sats, ticks, crc: !crc })
}

/// The running CRC-32 state over `vals` as little-endian bytes.
fn crc32(state: u32, vals: &[i16]) -> u32 {
    vals.iter().fold(state, |c, v| v.to_le_bytes().iter().fold(c, |c, &byte| crc32_step(c, byte)))
}

/// One byte of the blob's CRC-32 (IEEE, reflected), for checksumming outputs without a buffer.
fn crc32_step(mut crc: u32, byte: u8) -> u32 {
    crc ^= byte as u32;
    for _ in 0..8 {
        crc = (crc >> 1) ^ (0xEDB8_8320 & (crc & 1).wrapping_neg());
    }
    crc
}
