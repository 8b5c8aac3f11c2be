//! The fused loss loops (`fused_loss`, what training runs) against the tensor reference
//! (`losses::losses_with`, burn autodiff in f64): every term and the gradient of the weighted
//! total, for each loss option, on a branching skeleton with contact points on two limbs.

use burn::prelude::*;
use burn::tensor::DType;
use tedi_weights::config::{ContactLabels, ErrorNorm};
use tedi_weights::fused_loss::{fused_losses, supports, FusedInput, FusedOptions, TermWeights};
use tedi_weights::losses::{losses_with, LossContext, LossOptions};

fn context() -> LossContext {
    let layout = tedi_core::FeatureLayout::new(5, 3);
    let c = layout.channels();
    let mean: Vec<f32> = (0..c).map(|i| ((i * 37) % 11) as f32 * 0.01).collect();
    let std: Vec<f32> = (0..c).map(|i| 0.5 + ((i * 13) % 7) as f32 * 0.1).collect();
    LossContext {
        layout,
        parents: vec![None, Some(0), Some(1), Some(0), Some(3)],
        offsets: vec![[0.0; 3], [0.1, -0.4, 0.0], [0.0, -0.4, 0.05], [-0.1, -0.4, 0.0], [0.02, -0.38, 0.0]],
        contacts: vec![(2, [0.0; 3]), (2, [0.0, -0.05, 0.12]), (4, [0.01, -0.04, 0.1])],
        fps: 30.0,
        mean,
        std,
    }
}

fn pseudo_random(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0) as f32
        })
        .collect()
}

struct Case {
    opts: FusedOptions,
    weights: TermWeights,
    level: bool,
    frame: bool,
}

/// Worst relative difference of the terms, and of the gradient (relative to its largest entry).
fn compare(case: &Case, seed: u64) -> (f64, f64) {
    let ctx = context();
    let (b, k, c) = (2, 12, ctx.layout.channels());
    let target = pseudo_random(b * c * k, seed);
    let noise = pseudo_random(b * c * k, seed + 1);
    let pred: Vec<f32> = target.iter().zip(&noise).map(|(t, n)| t + 0.3 * n).collect();
    let level: Vec<f64> = (0..b * k).map(|i| 0.3 + (i % 5) as f64 * 0.2).collect();
    let frame: Vec<f64> = (0..b * k).map(|i| 1.0 - (i % 7) as f64 * 0.1).collect();
    let input = FusedInput {
        pred: &pred,
        target: &target,
        batch: b,
        window: k,
        level_weights: case.level.then_some(level.as_slice()),
        frame_weights: case.frame.then_some(frame.as_slice()),
    };
    let fused = fused_losses(&ctx, &case.opts, &case.weights, &input);

    let device = Device::flex().autodiff();
    let t64 = |v: &[f32], shape: [usize; 3]| {
        Tensor::<3>::from_data(
            TensorData::new(v.iter().map(|&x| x as f64).collect::<Vec<_>>(), shape),
            (&device, DType::F64),
        )
    };
    let x = t64(&pred, [b, c, k]).require_grad();
    let y = t64(&target, [b, c, k]);
    let per_frame = |v: &[f64]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [b, k]), (&device, DType::F64));
    let (lw, fw) = (per_frame(&level), per_frame(&frame));
    let o = &case.opts;
    let options = LossOptions {
        labels: o.labels,
        frame_weights: case.frame.then_some(&fw),
        slide_frames: o.slide_frames,
        norm: o.norm,
        vel_norm: o.vel_norm,
        root_weight: o.root_weight,
        label_weight: o.label_weight,
        level_weights: case.level.then_some(&lw),
    };
    let l = losses_with(&ctx, &x, &y, &options);
    let w = &case.weights;
    let total = l.diff.clone().mul_scalar(w.diff)
        + l.pos.clone().mul_scalar(w.pos)
        + l.contact.clone().mul_scalar(w.contact)
        + l.vel.clone().mul_scalar(w.vel)
        + l.slide.clone().mul_scalar(w.slide);
    let value = |t: Tensor<1>| t.into_data().try_to_vec::<f64>().unwrap()[0];
    let terms = [value(l.diff), value(l.pos), value(l.contact), value(l.vel), value(l.slide)];
    let grads = total.backward();
    let g: Vec<f64> = x.grad(&grads).unwrap().into_data().try_to_vec::<f64>().unwrap();
    let term_err =
        terms.iter().zip(&fused.terms).map(|(r, f)| (r - f).abs() / r.abs().max(1e-9)).fold(0.0f64, f64::max);
    let gmax = g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let grad_err = g.iter().zip(&fused.grad).map(|(r, &f)| (r - f as f64).abs()).fold(0.0f64, f64::max) / gmax;
    (term_err, grad_err)
}

#[test]
fn fused_loops_equal_the_tensor_losses_and_their_gradients() {
    assert!(supports(&context()));
    let base = FusedOptions {
        labels: ContactLabels::Predicted,
        slide_frames: 4,
        norm: ErrorNorm::L2,
        vel_norm: ErrorNorm::L2,
        root_weight: 1.0,
        label_weight: 1.0,
    };
    let all = TermWeights { diff: 1.0, pos: 1.0, contact: 0.1, vel: 0.3, slide: 0.5 };
    let cases = [
        ("defaults, min-SNR weights", Case { opts: base, weights: all, level: true, frame: false }),
        ("no weights", Case { opts: base, weights: all, level: false, frame: false }),
        ("alpha-bar contact weights", Case { opts: base, weights: all, level: true, frame: true }),
        ("frame weights alone", Case { opts: base, weights: all, level: false, frame: true }),
        (
            "L1 norms, target labels",
            Case {
                opts: FusedOptions {
                    labels: ContactLabels::Target,
                    norm: ErrorNorm::L1,
                    vel_norm: ErrorNorm::L1,
                    ..base
                },
                weights: all,
                level: true,
                frame: false,
            },
        ),
        (
            "root and label weights, long slide window",
            Case {
                opts: FusedOptions { root_weight: 3.0, label_weight: 0.5, slide_frames: 40, ..base },
                weights: all,
                level: false,
                frame: false,
            },
        ),
    ];
    for (name, case) in &cases {
        for seed in [1, 7] {
            let (terms, grad) = compare(case, seed);
            println!("{name}, seed {seed}: terms {terms:.2e}, gradient {grad:.2e}");
            assert!(terms < 1e-6, "{name}, seed {seed}: a term differs by {terms:.2e} (relative)");
            assert!(grad < 1e-5, "{name}, seed {seed}: the gradient differs by {grad:.2e} of its largest entry");
        }
    }
}
