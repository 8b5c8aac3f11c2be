//! Quantisation accuracy: the committed blob against the float model it came from.
//!
//! - the blob is exactly what `tedi-weights quantize` writes (reproducible artifact);
//! - one integer pass against the burn pass on real streaming buffers;
//! - integer streaming against float streaming on the same primer and the same noise draws;
//! - a 1,000-frame integer stream: no saturation storm, moving, plausible poses.

use std::path::Path;
use tedi_core::blob::Model;
use tedi_core::blob_write::AlignedBlob;
use tedi_core::decode::Decoder;
use tedi_core::noise::Gaussian;
use tedi_core::stream::{Primer, Streamer};
use tedi_weights::bundle::Bundle;
use tedi_weights::quantize::{quantize, QuantizeOptions};
use tedi_weights::sampler::{Noise, Sampler};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap()
}

/// The blob in 4-byte aligned storage, as it would sit in flash.
fn blob_words() -> AlignedBlob {
    AlignedBlob::new(&std::fs::read(root().join("models/default/model.tedi")).unwrap())
}

fn bundle() -> Bundle {
    Bundle::load(&root().join("models/default")).unwrap()
}

/// The options the committed blob was written with (models/default/README.md).
fn committed_options() -> QuantizeOptions {
    QuantizeOptions { schedules: vec![1, 4], ..Default::default() }
}

#[test]
fn committed_blob_is_what_quantize_writes() {
    let q = quantize(&bundle(), &committed_options()).unwrap();
    let words = blob_words();
    let committed: &[u8] = words.bytes();
    assert_eq!(
        q.blob.len(),
        committed.len(),
        "blob size changed: re-run the quantize command in models/default/README.md"
    );
    assert!(q.blob == committed, "blob bytes differ from a fresh quantize run");
}

#[test]
fn a_margin_below_one_or_not_finite_is_refused() {
    let b = bundle();
    for margin in [0.9, 0.0, -1.0, f64::NAN, f64::INFINITY] {
        let err = quantize(&b, &QuantizeOptions { margin, ..committed_options() }).err().expect("accepted");
        assert!(err.to_string().contains("margin"), "{err}");
    }
}

#[test]
fn integer_pass_matches_the_float_pass() {
    let b = bundle();
    let q = quantize(&b, &committed_options()).unwrap();
    // A primer and seed the calibration did not use.
    let errs = tedi_weights::quant_report::pass_errors(&b, &q, "salsa_09", 6, 4242).unwrap();
    for (s, e) in q.schedules.iter().zip(&errs) {
        println!("{s:?}: {e:?}");
        assert!(e.graph_max_abs < 1e-4, "the f64 mirror of the graph is not the burn model: {e:?}");
        assert!(e.relative_rms < 0.04, "integer x0 too far from float: {e:?}");
        assert!(e.max_abs < 0.5, "{e:?}");
        assert_eq!(e.saturations, 0, "{e:?}");
    }
}

/// Per-frame RMS difference (normalised units) between two streams.
fn frame_rms(a: &[f32], b: &[f32], c: usize) -> Vec<f64> {
    a.chunks(c)
        .zip(b.chunks(c))
        .map(|(x, y)| (x.iter().zip(y).map(|(p, q)| (*p as f64 - *q as f64).powi(2)).sum::<f64>() / c as f64).sqrt())
        .collect()
}

/// The float sampler is the streamer's specification. Pass by pass, with the float sampler
/// handed the integer streamer's buffer before each pass (so differences cannot accumulate),
/// the same noise draws, a guide and a trajectory: after every pass the two buffers, and the
/// emitted frames, agree within what one integer pass costs. A difference in the sampler's
/// semantics (a coefficient, the order of noise draws, where a guide or the trajectory is
/// written) shows as differences of the noise's size; the control run with the noise one draw
/// late shows how large.
#[test]
fn integer_streamer_agrees_with_the_float_sampler_pass_by_pass() {
    let b = bundle();
    let words = blob_words();
    let model = Model::parse(words.bytes()).unwrap();
    let (k, c, frac) = (model.dims.window, model.dims.channels, model.dims.buffer_frac_bits);
    let scale = (1u32 << frac) as f32;
    let sch = tedi_weights::diffusion::Schedule::cosine(b.config.diffusion.levels, b.config.diffusion.cosine_s);
    let layout_of_skel = tedi_motion::features::layout(&b.meta.skeleton);
    let deq = |v: &[i16]| v.iter().map(|&x| x as f32 / scale).collect::<Vec<f32>>();
    let primer = deq(&(0..k * c).map(|i| model.primers[0].frames.get(i)).collect::<Vec<_>>());
    // A guide: 24 frames of another primer, due at frame 40; a trajectory from frame 8 on:
    // a straight walk of 1 cm per frame with no turning (root channels 0..3, normalised).
    let guide_q: Vec<i16> = (0..24 * c).map(|i| model.primers[2].frames.get(10 * c + i)).collect();
    let norm = &b.meta.normalization;
    let root_frame =
        [(0.0 - norm.mean[0]) / norm.std[0], (0.0 - norm.mean[1]) / norm.std[1], (0.01 - norm.mean[2]) / norm.std[2]];
    let traj: Vec<f32> = (0..200).flat_map(|_| root_frame).collect();
    let traj_q = tedi_weights::quantize::buffer_frames(&traj, frac);
    for blob_schedule in 0..model.dims.schedules {
        let view = model.schedule(blob_schedule).unwrap();
        let layout =
            *b.config.inference.iter().find(|l| tedi_weights::quantize::blob_schedule_is(view, l, &sch)).unwrap();
        let (h, blk) = (layout.history, layout.block);
        let passes = 48 / blk + 8;
        let run = |late_noise: bool, float_controls: bool| {
            let seed = 11;
            let mut arena = vec![0i16; Streamer::arena_len(&model)];
            let mut st = Streamer::new(&model, blob_schedule, &mut arena, Primer::Bundled(0), seed).unwrap();
            st.add_guide(tedi_core::stream::Guide { at: 40, frames: &guide_q }).unwrap();
            st.set_trajectory(Some(tedi_core::stream::Trajectory { at: 8, root: &traj_q })).unwrap();
            let mut g = Gaussian::new(seed);
            if late_noise {
                g.next_q12();
            }
            let mut fl = Sampler::with_noise(&b.model, &b.config, layout, c, &primer, Noise::Core(g)).unwrap();
            fl.coupling = Some((norm.clone(), layout_of_skel));
            if float_controls {
                fl.guides.push(tedi_weights::sampler::Guide { at: 40, frames: deq(&guide_q) });
                fl.trajectory = Some(tedi_weights::sampler::Trajectory { at: 8, root: deq(&traj_q) });
            }
            fl.apply_controls();
            let (mut worst_rms, mut worst_max, mut worst_emit) = (0f64, 0f64, 0f64);
            let mut out = vec![0i16; blk * c];
            let mut buf = vec![0i16; k * c];
            for pass in 0..passes {
                if pass > 0 {
                    st.buffer(&mut buf).unwrap();
                    fl.buffer = deq(&buf);
                }
                let emitted_f = fl.step();
                st.step(&mut out).unwrap();
                st.buffer(&mut buf).unwrap();
                let int_buf = deq(&buf);
                // The noisy positions (the fresh noise at the back is the same draws in both).
                let d: Vec<f64> = (h * c..k * c).map(|i| (int_buf[i] - fl.buffer[i]) as f64).collect();
                let rms = (d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt();
                worst_rms = worst_rms.max(rms);
                worst_max = worst_max.max(d.iter().fold(0f64, |m, v| m.max(v.abs())));
                let e = deq(&out);
                worst_emit =
                    worst_emit.max(e.iter().zip(&emitted_f).fold(0f64, |m, (a, b)| m.max((a - b).abs() as f64)));
            }
            assert_eq!(st.stats.total_saturations(), 0);
            (worst_rms, worst_max, worst_emit)
        };
        let (rms, max, emit) = run(false, true);
        let (late_rms, _, _) = run(true, true);
        let (_, free_max, _) = run(false, false);
        println!(
            "schedule {layout:?}: {passes} passes, worst per-pass buffer RMS {rms:.4}, max {max:.3}, emitted max {emit:.3}; \
             noise one draw late: RMS {late_rms:.3}; float sampler without the guide and trajectory: max {free_max:.3}"
        );
        assert!(rms < 0.02, "per-pass buffer RMS {rms}");
        assert!(max < 0.25, "per-pass buffer max {max}");
        assert!(emit < 0.3, "emitted frames differ by {emit}");
        assert!(late_rms > 20.0 * rms, "the control run should be far off: {late_rms} against {rms}");
        assert!(free_max > 4.0 * max, "the guide and trajectory should be visible: {free_max} against {max}");
    }
}

#[test]
fn integer_stream_follows_the_float_stream_on_the_same_noise() {
    let b = bundle();
    let words = blob_words();
    let model = Model::parse(words.bytes()).unwrap();
    let (c, scale) = (model.dims.channels, (1 << model.dims.buffer_frac_bits) as f32);
    let frames = 120;
    let sch = tedi_weights::diffusion::Schedule::cosine(b.config.diffusion.levels, b.config.diffusion.cosine_s);
    for blob_schedule in 0..model.dims.schedules {
        // The config schedule the blob's was written from (same layout and eta).
        let view = model.schedule(blob_schedule).unwrap();
        let config_schedule = b
            .config
            .inference
            .iter()
            .position(|l| tedi_weights::quantize::blob_schedule_is(view, l, &sch))
            .expect("every blob schedule is one of the config's");
        assert_eq!(config_schedule, committed_options().schedules[blob_schedule]);
        let layout = b.config.inference[config_schedule];
        let primer: Vec<f32> =
            (0..model.dims.window * c).map(|i| model.primers[0].frames.get(i) as f32 / scale).collect();
        let float_run = |seed: u64| {
            let mut s =
                Sampler::with_noise(&b.model, &b.config, layout, c, &primer, Noise::Core(Gaussian::new(seed))).unwrap();
            s.run(frames)
        };
        let float = float_run(5);
        let other_seed = float_run(6);
        let mut arena = vec![0i16; Streamer::arena_len(&model)];
        let mut st = Streamer::new(&model, blob_schedule, &mut arena, Primer::Bundled(0), 5).unwrap();
        let mut fixed = Vec::new();
        let mut frame = vec![0i16; c];
        for i in 0..frames as u64 {
            assert_eq!(st.next_frame(&mut frame).unwrap(), i);
            fixed.extend(frame.iter().map(|&v| v as f32 / scale));
        }
        let same = frame_rms(&fixed, &float, c);
        let diff = frame_rms(&other_seed, &float, c);
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let (early, late) = (mean(&same[..30]), mean(&same[30..]));
        let (d_early, d_late) = (mean(&diff[..30]), mean(&diff[30..]));
        println!(
            "schedule {config_schedule}: per-frame RMS, integer vs float on the same noise: frames 0-29 {early:.4}, \
             30-{frames} {late:.4}; float vs float on other noise: {d_early:.4}, {d_late:.4}"
        );
        // Shared noise keeps the integer stream on the float stream's path, far closer than
        // the float model is to itself under other noise (the figures: BENCHMARKS.md, *Float
        // versus quantised*, printed above by this test).
        assert!(early < 0.35 * d_early, "early divergence {early} (other noise {d_early})");
        assert!(late < 0.25 * d_late, "late divergence {late} (other noise {d_late})");
        assert_eq!(st.stats.total_saturations(), 0);
    }
}

#[test]
fn integer_stream_of_1000_frames_moves_and_stays_in_range() {
    let words = blob_words();
    let model = Model::parse(words.bytes()).unwrap();
    let c = model.dims.channels;
    let mut arena = vec![0i16; Streamer::arena_len(&model)];
    let mut st = Streamer::new(&model, 0, &mut arena, Primer::Bundled(1), 11).unwrap();
    let mut dec = Decoder::new();
    let mut frame = vec![0i16; c];
    let (mut heights, mut rot) = (Vec::new(), Vec::new());
    for _ in 0..1000 {
        st.next_frame(&mut frame).unwrap();
        let pose = dec.decode(&model, &frame);
        heights.push(pose.root[1].to_num::<f64>());
        // A forearm-ish joint's rotation entry, to see the figure move.
        rot.push(pose.rotations[10][1].to_num::<f64>());
    }
    let values = 1000.0 * c as f64;
    let sat = st.stats.total_saturations() + st.sampler_saturations as u64;
    assert!((sat as f64) < values * 1e-4, "{sat} saturations in 1000 frames");
    let (lo, hi) = heights.iter().fold((f64::MAX, f64::MIN), |(a, b), &h| (a.min(h), b.max(h)));
    assert!(lo > 0.3 && hi < 1.5, "root height {lo}..{hi} m");
    let mean = rot.iter().sum::<f64>() / rot.len() as f64;
    let sd = (rot.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / rot.len() as f64).sqrt();
    assert!(sd > 0.02, "joint rotation barely moves (sd {sd})");
}

#[test]
fn fixed_point_decoder_matches_the_float_decoder() {
    let b = bundle();
    let words = blob_words();
    let model = Model::parse(words.bytes()).unwrap();
    let (c, scale) = (model.dims.channels, (1 << model.dims.buffer_frac_bits) as f32);
    let mut arena = vec![0i16; Streamer::arena_len(&model)];
    let mut st = Streamer::new(&model, 0, &mut arena, Primer::Bundled(3), 2).unwrap();
    let mut dec = Decoder::new();
    let (mut poses, mut raw) = (Vec::new(), Vec::new());
    let mut frame = vec![0i16; c];
    for _ in 0..300 {
        st.next_frame(&mut frame).unwrap();
        poses.push(dec.decode(&model, &frame));
        raw.extend(frame.iter().map(|&v| v as f32 / scale));
    }
    b.meta.normalization.denormalize(&mut raw);
    let skel = &b.meta.skeleton;
    let motion = tedi_motion::features::decode(skel, &raw, 30.0, Default::default());
    let nj = skel.num_joints();
    let (mut rot_err, mut pos_err) = (0f64, 0f64);
    for (t, pose) in poses.iter().enumerate() {
        let p = motion.root_pos[t];
        for (k, v) in [p.x, p.y, p.z].into_iter().enumerate() {
            pos_err = pos_err.max((pose.root[k].to_num::<f64>() - v).abs());
        }
        for j in 0..nj {
            let m = motion.rotations[t * nj + j];
            for r in 0..3 {
                for col in 0..3 {
                    rot_err = rot_err.max((pose.rotations[j][3 * r + col].to_num::<f64>() - m.m[r][col]).abs());
                }
            }
        }
    }
    println!("300 frames: max rotation-matrix entry error {rot_err:.2e}, max root position error {pos_err:.2e} m");
    // Measured 8.6e-4 (0.05 degrees): mean and std are stored in Q16.
    assert!(rot_err < 2e-3, "rotation error {rot_err}");
    assert!(pos_err < 5e-3, "root position error {pos_err} m after 300 frames");
}

/// Rig-aware sampling on both sides: with the `full-body-16` rig's limits, the integer
/// streamer's projection of its clean frames follows the float sampler's (f64) one pass by pass
/// (buffers re-synchronised before each pass, as above), the projection visibly changes the
/// stream (the float sampler without it is far off), and every emitted frame's servo targets
/// are inside the soft limits.
#[test]
fn integer_and_float_rig_limits_agree_pass_by_pass() {
    use tedi_core::limits::{JointLimits, DEFAULT_MARGIN};
    use tedi_core::rig::{targets, Rig, DEGREE};
    let b = bundle();
    let words = blob_words();
    let model = Model::parse(words.bytes()).unwrap();
    let rig_text = std::fs::read_to_string(root().join("rigs/full-body-16.json")).unwrap();
    let rig = Rig::parse(rig_text.as_bytes(), &model).unwrap();
    let limits = JointLimits::from_rig(&rig, &model, DEFAULT_MARGIN);
    assert_eq!(limits.iter().count(), 16, "one twist range per servo of full-body-16");
    let (k, c, frac) = (model.dims.window, model.dims.channels, model.dims.buffer_frac_bits);
    let scale = (1u32 << frac) as f32;
    let sch = tedi_weights::diffusion::Schedule::cosine(b.config.diffusion.levels, b.config.diffusion.cosine_s);
    let layout_of_skel = tedi_motion::features::layout(&b.meta.skeleton);
    let float_limits = tedi_weights::sampler::FloatLimits::new(&limits, b.meta.normalization.clone(), layout_of_skel);
    let deq = |v: &[i16]| v.iter().map(|&x| x as f32 / scale).collect::<Vec<f32>>();
    // Primer 1 (martial_04) reaches past the shoulder limits within a few passes.
    let primer = deq(&(0..k * c).map(|i| model.primers[1].frames.get(i)).collect::<Vec<_>>());
    for blob_schedule in 0..model.dims.schedules {
        let view = model.schedule(blob_schedule).unwrap();
        let layout =
            *b.config.inference.iter().find(|l| tedi_weights::quantize::blob_schedule_is(view, l, &sch)).unwrap();
        let (h, blk) = (layout.history, layout.block);
        let passes = 240 / blk;
        let run = |float_limited: bool| {
            let seed = 3;
            let mut arena = vec![0i16; Streamer::arena_len(&model)];
            let mut st = Streamer::new(&model, blob_schedule, &mut arena, Primer::Bundled(1), seed).unwrap();
            st.set_limits(limits.clone());
            let mut fl =
                Sampler::with_noise(&b.model, &b.config, layout, c, &primer, Noise::Core(Gaussian::new(seed))).unwrap();
            if float_limited {
                fl.limits = Some(float_limits.clone());
            }
            let (mut worst_rms, mut worst_max, mut worst_target) = (0f64, 0f64, i64::MIN);
            let (mut far, mut values) = (0usize, 0usize);
            let mut out = vec![0i16; blk * c];
            let mut buf = vec![0i16; k * c];
            let mut dec = Decoder::new();
            let mut tgt = [0i64; 32];
            for pass in 0..passes {
                if pass > 0 {
                    st.buffer(&mut buf).unwrap();
                    fl.buffer = deq(&buf);
                }
                fl.step();
                st.step(&mut out).unwrap();
                st.buffer(&mut buf).unwrap();
                let int_buf = deq(&buf);
                let d: Vec<f64> = (h * c..k * c).map(|i| (int_buf[i] - fl.buffer[i]) as f64).collect();
                worst_rms = worst_rms.max((d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt());
                worst_max = worst_max.max(d.iter().fold(0f64, |m, v| m.max(v.abs())));
                far += d.iter().filter(|v| v.abs() > 0.25).count();
                values += d.len();
                for f in out.chunks_exact(c) {
                    let pose = dec.decode(&model, f);
                    targets(&rig, &pose, &mut tgt);
                    for (s, &t) in rig.servos.iter().zip(&tgt) {
                        worst_target = worst_target.max(t - s.max).max(s.min - t);
                    }
                }
            }
            assert_eq!(st.stats.total_saturations(), 0);
            (worst_rms, worst_max, far as f64 / values as f64, worst_target)
        };
        let (rms, max, far, beyond) = run(true);
        let (free_rms, free_max, free_far, _) = run(false);
        println!(
            "schedule {layout:?}: {passes} passes with limits, worst per-pass buffer RMS {rms:.4}, max {max:.3}; \
             {far:.1e} of values off by more than 0.25; float sampler without limits: RMS {free_rms:.4}, max {free_max:.3}, \
             {free_far:.1e} off by 0.25; emitted targets at most {:.3} degrees past a limit",
            beyond as f64 / DEGREE as f64
        );
        // Near a twist's singularity (a swing near half a turn) the two sides' small
        // differences in x0 can project differently: a few values in a million, not the
        // stream.
        assert!(rms < 0.02, "per-pass buffer RMS {rms}");
        assert!(far < 2e-5, "{far} of the values off by more than 0.25");
        assert!(free_far > 5.0 * far.max(1e-7), "the projection should be visible: {free_far} against {far}");
        // Inside by the margin less the rounding of the channels.
        assert!(beyond <= 0, "an emitted target {beyond} (Q16 degrees) past a soft limit");
    }
}

/// The styled model (`models/styles`): its committed blob is what `quantize` writes (the
/// command in its model card), and every style's integer pass stays near the float pass of
/// that style (the FiLM tables fold "any"; the style table's `i8` changes add the rest).
#[test]
fn the_styles_blob_is_what_quantize_writes_and_every_style_passes_near_the_float() {
    let b = Bundle::load(&root().join("models/styles")).unwrap();
    let q = quantize(&b, &committed_options()).unwrap();
    let committed = std::fs::read(root().join("models/styles/model.tedi")).unwrap();
    assert!(q.blob == committed, "models/styles/model.tedi differs from a fresh quantize run");
    let m = Model::parse(AlignedBlob::new(&q.blob).bytes()).unwrap().styles.unwrap().len();
    assert_eq!(m, 1 + b.meta.styles.len());
    for style in 0..m {
        let errs = tedi_weights::quant_report::pass_errors_styled(&b, &q, "salsa_09", 2, 4242, style).unwrap();
        for (s, e) in q.schedules.iter().zip(&errs) {
            assert!(e.graph_max_abs < 1e-4, "style {style}: the f64 mirror is not the burn model: {e:?}");
            assert!(e.relative_rms < 0.04, "style {style}, {s:?}: integer x0 too far from float: {e:?}");
        }
    }
    assert!(tedi_weights::quant_report::pass_errors_styled(&b, &q, "salsa_09", 1, 1, m).is_err());
}
