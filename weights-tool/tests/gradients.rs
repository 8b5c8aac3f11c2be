//! Finite-difference gradient checks, in f64, of the custom parts of training: the
//! forward-kinematics position loss, the contact loss, and FiLM.

use burn::prelude::*;
use burn::tensor::DType;
use tedi_weights::config::{ContactLabels, ErrorNorm};
use tedi_weights::losses::{
    heading_velocities, losses, losses_with, root_space_positions, slide_loss, LossContext, LossOptions,
};
use tedi_weights::model::film_apply;

fn device() -> Device {
    Device::flex().autodiff()
}

fn f64_tensor<const D: usize>(values: Vec<f64>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values, shape), (device, DType::F64))
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_data().try_to_vec::<f64>().expect("f64 scalar")[0]
}

/// A 4-joint chain with one contact point on an end site, and made-up statistics.
fn context() -> LossContext {
    let layout = tedi_core::FeatureLayout::new(4, 2);
    let c = layout.channels();
    let mean: Vec<f32> = (0..c).map(|i| ((i * 37) % 11) as f32 * 0.01).collect();
    let std: Vec<f32> = (0..c).map(|i| 0.5 + ((i * 13) % 7) as f32 * 0.1).collect();
    LossContext {
        layout,
        parents: vec![None, Some(0), Some(1), Some(1)],
        offsets: vec![[0.0; 3], [0.1, -0.4, 0.0], [0.0, -0.4, 0.05], [-0.1, -0.4, 0.0]],
        contacts: vec![(2, [0.0; 3]), (3, [0.0, -0.05, 0.12])],
        fps: 30.0,
        mean,
        std,
    }
}

fn pseudo_random(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        })
        .collect()
}

/// Worst relative error between the gradient `g` and central differences of `loss_of` at
/// `base`, over every channel of frame `frame` (batch 0, layout [B, C, K]). Entries where both
/// are below 1e-9 count as agreeing. eps = 1e-5: large enough that the loss's rounding (the loss
/// is ~1e2 here, some derivatives ~1e-4) stays below the truncation error, which is O(eps^2).
fn worst_fd_error(
    loss_of: impl Fn(&[f64]) -> f64,
    base: &[f64],
    g: &[f64],
    channels: usize,
    k: usize,
    frame: usize,
) -> f64 {
    let eps = 1e-5;
    let mut worst: f64 = 0.0;
    for ch in 0..channels {
        let i = ch * k + frame;
        let (mut up, mut down) = (base.to_vec(), base.to_vec());
        up[i] += eps;
        down[i] -= eps;
        let fd = (loss_of(&up) - loss_of(&down)) / (2.0 * eps);
        let scale = fd.abs().max(g[i].abs());
        if scale >= 1e-9 {
            let e = (fd - g[i]).abs() / (1e-6 + scale);
            if e > 1e-6 {
                println!("channel {ch}: fd {fd:.9e} autodiff {:.9e}", g[i]);
            }
            worst = worst.max(e);
        }
    }
    worst
}

#[test]
fn fk_and_contact_losses_match_finite_differences() {
    let (ctx, k) = (context(), 5);
    let c = ctx.layout.channels();
    let x = f64_tensor(pseudo_random(2 * c * k, 1), [2, c, k], &device());
    assert_eq!(losses(&ctx, &x, &x).pos.dtype(), DType::F64);
    // Every channel of one frame: root, positions (no gradient), rotations, contacts.
    let g = checked_gradient(k, (1, 2), |ctx, p, t| {
        let l = losses(ctx, p, t);
        l.pos + l.contact
    });
    // The rotations and contact labels actually receive gradient.
    let rot = ctx.layout.rotations() * k + 2;
    assert!(g[rot].abs() > 1e-9);
    assert!(g[ctx.layout.contact_labels() * k + 2].abs() > 1e-12);
}

#[test]
fn film_matches_finite_differences() {
    let dev = device();
    let shape = [2, 3, 4];
    let n = 24;
    let (h, sc, sh) = (pseudo_random(n, 3), pseudo_random(n, 4), pseudo_random(n, 5));
    let f = |h: &[f64], sc: &[f64], sh: &[f64]| {
        let out = film_apply(
            f64_tensor(h.to_vec(), shape, &dev),
            f64_tensor(sc.to_vec(), shape, &dev),
            f64_tensor(sh.to_vec(), shape, &dev),
        );
        scalar(out.powi_scalar(2).sum())
    };
    let ht = f64_tensor(h.clone(), shape, &dev).require_grad();
    let st = f64_tensor(sc.clone(), shape, &dev).require_grad();
    let bt = f64_tensor(sh.clone(), shape, &dev).require_grad();
    let grads = film_apply(ht.clone(), st.clone(), bt.clone()).powi_scalar(2).sum().backward();
    let gh = ht.grad(&grads).unwrap().into_data().try_to_vec::<f64>().unwrap();
    let gs = st.grad(&grads).unwrap().into_data().try_to_vec::<f64>().unwrap();
    let gb = bt.grad(&grads).unwrap().into_data().try_to_vec::<f64>().unwrap();
    let eps = 1e-6;
    for i in 0..n {
        let bump = |v: &[f64], d: f64| {
            let mut w = v.to_vec();
            w[i] += d;
            w
        };
        let fd_h = (f(&bump(&h, eps), &sc, &sh) - f(&bump(&h, -eps), &sc, &sh)) / (2.0 * eps);
        let fd_s = (f(&h, &bump(&sc, eps), &sh) - f(&h, &bump(&sc, -eps), &sh)) / (2.0 * eps);
        let fd_b = (f(&h, &sc, &bump(&sh, eps)) - f(&h, &sc, &bump(&sh, -eps))) / (2.0 * eps);
        for (fd, g) in [(fd_h, gh[i]), (fd_s, gs[i]), (fd_b, gb[i])] {
            assert!((fd - g).abs() < 1e-6 * (1.0 + fd.abs()), "element {i}: fd {fd} vs autodiff {g}");
        }
    }
}

#[test]
fn contact_loss_with_target_labels_and_frame_weights_matches_finite_differences() {
    let dev = device();
    let ctx = context();
    let (b, c, k) = (1, ctx.layout.channels(), 4);
    let pred_v = pseudo_random(b * c * k, 8);
    let target = f64_tensor(pseudo_random(b * c * k, 9), [b, c, k], &dev);
    // Per-frame weights as alpha-bar of a level ramp gives them (config loss.contact_levels).
    let frame_weights = f64_tensor(vec![1.0, 0.9, 0.5, 0.1], [b, k], &dev);
    let unweighted = {
        let p = f64_tensor(pred_v.clone(), [b, c, k], &dev);
        scalar(
            losses_with(&ctx, &p, &target, &LossOptions { labels: ContactLabels::Target, ..Default::default() })
                .contact,
        )
    };
    let loss_of = |v: &[f64]| {
        let p = f64_tensor(v.to_vec(), [b, c, k], &dev);
        scalar(
            losses_with(
                &ctx,
                &p,
                &target,
                &LossOptions {
                    labels: ContactLabels::Target,
                    frame_weights: Some(&frame_weights),
                    ..Default::default()
                },
            )
            .contact,
        )
    };
    let pred = f64_tensor(pred_v.clone(), [b, c, k], &dev).require_grad();
    let grads = losses_with(
        &ctx,
        &pred,
        &target,
        &LossOptions { labels: ContactLabels::Target, frame_weights: Some(&frame_weights), ..Default::default() },
    )
    .contact
    .backward();
    let g = pred.grad(&grads).expect("gradient").into_data().try_to_vec::<f64>().unwrap();
    let weighted = loss_of(&pred_v);
    assert!(weighted < unweighted && weighted > 0.0, "weighted {weighted} vs unweighted {unweighted}");
    let worst = worst_fd_error(loss_of, &pred_v, &g, c, k, 1);
    assert!(worst < 1e-4, "worst relative error {worst}");
    // With target labels the predicted label channels get no gradient from this term.
    assert_eq!(g[ctx.layout.contact_labels() * k + 1], 0.0);
}

/// Central differences against autodiff for the loss `term(pred, target)` over every channel
/// of frame 2 of a `k`-frame window, batch 2 (pseudo-random prediction and target from the
/// seeds); asserts agreement and returns the gradient ([B, C, K]).
fn checked_gradient(
    k: usize,
    seeds: (u64, u64),
    term: impl Fn(&LossContext, &Tensor<3>, &Tensor<3>) -> Tensor<1>,
) -> Vec<f64> {
    let dev = device();
    let ctx = context();
    let (b, c) = (2, ctx.layout.channels());
    let pred_v = pseudo_random(b * c * k, seeds.0);
    let target = f64_tensor(pseudo_random(b * c * k, seeds.1), [b, c, k], &dev);
    let loss_of = |v: &[f64]| scalar(term(&ctx, &f64_tensor(v.to_vec(), [b, c, k], &dev), &target));
    let pred = f64_tensor(pred_v.clone(), [b, c, k], &dev).require_grad();
    let grads = term(&ctx, &pred, &target).backward();
    let g = pred.grad(&grads).expect("gradient").into_data().try_to_vec::<f64>().unwrap();
    let worst = worst_fd_error(loss_of, &pred_v, &g, c, k, 2);
    println!("{c} channels checked, worst relative error {worst:.2e}");
    // A wrong gradient is off by O(1); rounding and truncation stay below 1e-4.
    assert!(worst < 1e-4, "worst relative error {worst}");
    g
}

/// [`checked_gradient`] of one velocity term; asserts too that heading change, displacement
/// and rotations all move the term, as they all move a contact point's velocity.
fn check_velocity_term(k: usize, seeds: (u64, u64), term: impl Fn(&LossContext, &Tensor<3>, &Tensor<3>) -> Tensor<1>) {
    let g = checked_gradient(k, seeds, term);
    for ch in [0, 1, 2, context().layout.rotations()] {
        assert!(g[ch * k + 2].abs() > 1e-9, "channel {ch} gets no gradient");
    }
}

#[test]
fn contact_velocity_loss_matches_finite_differences() {
    check_velocity_term(5, (4, 5), |ctx, p, t| losses(ctx, p, t).vel);
}

#[test]
fn slide_loss_matches_finite_differences() {
    // 6 frames, 5 velocity steps, runs of 3: frame 2 sits in every run.
    check_velocity_term(6, (6, 7), |ctx, p, t| {
        losses_with(ctx, p, t, &LossOptions { slide_frames: 3, ..Default::default() }).slide
    });
}

fn l1() -> LossOptions<'static> {
    LossOptions { norm: ErrorNorm::L1, vel_norm: ErrorNorm::L1, slide_frames: 3, ..Default::default() }
}

#[test]
fn l1_velocity_and_slide_terms_match_finite_differences() {
    // Away from zero error |e| is smooth; pseudo-random data never hits zero exactly.
    check_velocity_term(5, (10, 11), |ctx, p, t| losses_with(ctx, p, t, &l1()).vel);
    check_velocity_term(6, (12, 13), |ctx, p, t| losses_with(ctx, p, t, &l1()).slide);
}

#[test]
fn l1_diff_and_position_terms_match_finite_differences_and_are_absolute_errors() {
    let (dev, ctx) = (device(), context());
    let (b, c, k) = (2, ctx.layout.channels(), 5);
    checked_gradient(k, (14, 15), |ctx, p, t| {
        let l = losses_with(ctx, p, t, &l1());
        l.diff + l.pos
    });
    let pred_v = pseudo_random(b * c * k, 14);
    let target_v = pseudo_random(b * c * k, 15);
    let target = f64_tensor(target_v.clone(), [b, c, k], &dev);
    let pred = f64_tensor(pred_v.clone(), [b, c, k], &dev).require_grad();
    // The diff term is the mean absolute error, and the L2 default its square.
    let p = f64_tensor(pred_v.clone(), [b, c, k], &dev);
    let mae = pred_v.iter().zip(&target_v).map(|(a, b)| (a - b).abs()).sum::<f64>() / pred_v.len() as f64;
    let mse = pred_v.iter().zip(&target_v).map(|(a, b)| (a - b).powi(2)).sum::<f64>() / pred_v.len() as f64;
    assert!((scalar(losses_with(&ctx, &p, &target, &l1()).diff) - mae).abs() < 1e-12);
    assert!((scalar(losses(&ctx, &p, &target).diff) - mse).abs() < 1e-12);
    // The diff term's gradient is sign(e) / N, whatever the error's size.
    let n = pred_v.len() as f64;
    let l = losses_with(&ctx, &pred, &target, &l1());
    let g = pred.grad(&l.diff.backward()).unwrap().into_data().try_to_vec::<f64>().unwrap();
    for i in 0..pred_v.len() {
        assert!((g[i] - (pred_v[i] - target_v[i]).signum() / n).abs() < 1e-12, "element {i}");
    }
}

#[test]
fn root_and_label_weights_count_their_channels_that_many_times_in_the_diff_term() {
    let (dev, ctx) = (device(), context());
    let (b, c, k) = (2, ctx.layout.channels(), 5);
    let labels = ctx.layout.contact_labels()..ctx.layout.contact_labels() + ctx.contacts.len();
    assert!(labels.end <= c && labels.start >= 4, "labels {labels:?} of {c} channels");
    let pred_v = pseudo_random(b * c * k, 16);
    let target_v = pseudo_random(b * c * k, 17);
    let target = f64_tensor(target_v.clone(), [b, c, k], &dev);
    for (root_weight, label_weight) in [(10.0, 1.0), (1.0, 7.0), (3.0, 5.0)] {
        let pred = f64_tensor(pred_v.clone(), [b, c, k], &dev).require_grad();
        let options = LossOptions { root_weight, label_weight, ..Default::default() };
        let l = losses_with(&ctx, &pred, &target, &options);
        // [B, C, K] order: channel of element i is (i / K) % C.
        let weight = |i: usize| match (i / k) % c {
            ch if ch < 4 => root_weight,
            ch if labels.contains(&ch) => label_weight,
            _ => 1.0,
        };
        let n = pred_v.len() as f64;
        let want = (0..pred_v.len()).map(|i| weight(i) * (pred_v[i] - target_v[i]).powi(2)).sum::<f64>() / n;
        assert!((scalar(l.diff.clone()) - want).abs() < 1e-12, "{} vs {want}", scalar(l.diff.clone()));
        let g = pred.grad(&l.diff.backward()).unwrap().into_data().try_to_vec::<f64>().unwrap();
        for (i, gi) in g.iter().enumerate() {
            let expected = 2.0 * weight(i) * (pred_v[i] - target_v[i]) / n;
            assert!((gi - expected).abs() < 1e-12, "element {i}: {gi} vs {expected}");
        }
    }
    // Weights 1 are the plain mean, the default's loss.
    let p = f64_tensor(pred_v, [b, c, k], &dev);
    let one = LossOptions { root_weight: 1.0, label_weight: 1.0, ..Default::default() };
    assert_eq!(scalar(losses_with(&ctx, &p, &target, &one).diff), scalar(losses(&ctx, &p, &target).diff));
}

#[test]
fn slide_loss_counts_a_steady_drift_and_averages_out_jitter() {
    let dev = device();
    let (b, steps) = (1, 16);
    // 0.1 m/s in x and z: a steady drift, and the same speed alternating in sign.
    let drift = f64_tensor(vec![0.1; b * steps * 3], [b, steps, 3], &dev);
    let jitter: Vec<f64> = (0..steps).flat_map(|t| [if t % 2 == 0 { 0.1 } else { -0.1 }; 3]).collect();
    let jitter = f64_tensor(jitter, [b, steps, 3], &dev);
    let of = |e: &Tensor<3>, n| scalar(slide_loss(std::slice::from_ref(e), n, ErrorNorm::L2));
    // Horizontal only: the mean of x^2 and z^2.
    assert!((of(&drift, 8) - 0.01).abs() < 1e-12, "drift {}", of(&drift, 8));
    assert!(of(&jitter, 8).abs() < 1e-12, "jitter {}", of(&jitter, 8));
    // One frame's run is the per-frame error; a run longer than the window is clamped to it.
    assert!((of(&jitter, 1) - 0.01).abs() < 1e-12);
    assert!((of(&drift, 100) - 0.01).abs() < 1e-12);
}

#[test]
fn heading_velocities_of_real_motion_are_its_joint_velocity_features() {
    // The velocity the loss computes from rotations and root channels must be the features'
    // own definition of a joint's velocity (heading frame of the later frame).
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh");
    let clip = tedi_motion::load_clip(std::path::Path::new(path)).unwrap();
    let skel = &clip.skeleton;
    let (raw, _) = tedi_motion::features::encode(skel, &clip.motion);
    let layout = tedi_motion::features::layout(skel);
    let c = layout.channels();
    let (start, k) = (40, 32);
    assert_eq!(clip.motion.fps, 30.0);
    // Identity normalisation: the tensors hold raw features.
    let ctx = LossContext::new(skel, &vec![0.0; c], &vec![1.0; c], 30.0);
    let mut cm = vec![0f64; c * k];
    for t in 0..k {
        for ch in 0..c {
            cm[ch * k + t] = raw[(start + t) * c + ch] as f64;
        }
    }
    let dev = Device::flex();
    let x = f64_tensor(cm, [1, c, k], &dev);
    let pos = root_space_positions(&ctx, &x);
    let vel = heading_velocities(&ctx, &x, &pos[..layout.joints]);
    let mut worst: f64 = 0.0;
    for (j, v) in vel.iter().enumerate() {
        let v = v.clone().into_data().try_to_vec::<f64>().unwrap(); // [1, K-1, 3]
        for t in 1..k {
            for a in 0..3 {
                let want = raw[(start + t) * c + layout.velocities() + 3 * j + a] as f64 * 30.0;
                worst = worst.max((v[(t - 1) * 3 + a] - want).abs());
            }
        }
    }
    println!("worst joint velocity difference {worst:.2e} m/s");
    assert!(worst < 1e-3, "worst {worst} m/s");
}

#[test]
fn level_weights_scale_each_frames_terms_and_keep_exact_gradients() {
    let (dev, ctx) = (device(), context());
    let (b, c, k) = (1, ctx.layout.channels(), 4);
    let pred_v = pseudo_random(b * c * k, 18);
    let target_v = pseudo_random(b * c * k, 19);
    let pred = f64_tensor(pred_v.clone(), [b, c, k], &dev);
    let target = f64_tensor(target_v.clone(), [b, c, k], &dev);
    let with = |w: Vec<f64>| {
        let lw = f64_tensor(w, [b, k], &dev);
        let l = losses_with(&ctx, &pred, &target, &LossOptions { level_weights: Some(&lw), ..Default::default() });
        [l.diff, l.pos, l.vel, l.contact].map(scalar)
    };
    // Weight 1 everywhere is the unweighted loss.
    let plain = losses(&ctx, &pred, &target);
    let plain = [plain.diff, plain.pos, plain.vel, plain.contact].map(scalar);
    for (a, p) in with(vec![1.0; k]).iter().zip(&plain) {
        assert!((a - p).abs() < 1e-12 * p.abs().max(1.0), "{a} vs {p}");
    }
    // All the weight on frame 0 ([k, 0, ..]): L_diff and L_pos are frame 0's alone (they are
    // per frame); L_vel and L_contact are the pair (0, 1)'s at half weight (a pair takes the
    // mean of its frames' weights), over k - 1 pairs.
    let one_frame = with({
        let mut w = vec![0.0; k];
        w[0] = k as f64;
        w
    });
    let terms = |p: Tensor<3>, t: Tensor<3>| {
        let l = losses(&ctx, &p, &t);
        [l.diff, l.pos, l.vel, l.contact].map(scalar)
    };
    // Frame 0 twice: the per-frame terms of frame 0 alone.
    let twice = |x: &Tensor<3>| Tensor::cat(vec![x.clone().narrow(2, 0, 1), x.clone().narrow(2, 0, 1)], 2);
    let first = terms(twice(&pred), twice(&target));
    let pair = terms(pred.clone().narrow(2, 0, 2), target.clone().narrow(2, 0, 2));
    let diff0 = (0..c).map(|ch| (pred_v[ch * k] - target_v[ch * k]).powi(2)).sum::<f64>() / c as f64;
    assert!((first[0] - diff0).abs() < 1e-12);
    assert!((one_frame[0] - first[0]).abs() < 1e-12 && first[0] > 0.0, "diff {} vs {}", one_frame[0], first[0]);
    assert!((one_frame[1] - first[1]).abs() < 1e-10 && first[1] > 0.0, "pos {} vs {}", one_frame[1], first[1]);
    let scale = k as f64 / 2.0 / (k - 1) as f64;
    for i in [2, 3] {
        assert!(pair[i] > 0.0);
        assert!(
            (one_frame[i] - scale * pair[i]).abs() < 1e-10 * pair[i],
            "term {i}: {} vs {}",
            one_frame[i],
            scale * pair[i]
        );
    }
    // The weights are constants in the graph: autodiff still matches central differences.
    let g = checked_gradient(5, (20, 21), |ctx, p, t| {
        let lw = Tensor::<2>::from_data(
            TensorData::new(vec![2.5, 2.5, 1.0, 0.2, 0.01, 2.5, 1.5, 0.5, 0.1, 0.0], [2, 5]),
            (&p.device(), p.dtype()),
        );
        let l = losses_with(ctx, p, t, &LossOptions { level_weights: Some(&lw), ..Default::default() });
        l.diff + l.pos + l.vel + l.contact.mul_scalar(0.1)
    });
    assert!(g.iter().any(|v| v.abs() > 1e-6));
}

/// In f32, as training runs, a predicted contact label far below 0 puts `exp(-12 (x - 0.5))`
/// past f32's range. The weight `1 / (1 + exp(..))` is still 0, but its gradient was
/// `-inf / inf = NaN`, and one such frame would make every weight NaN after the update.
#[test]
fn contact_loss_gradient_stays_finite_for_extreme_predicted_labels() {
    let dev = device();
    let ctx = context();
    let (b, c, k) = (1, ctx.layout.channels(), 4);
    let mut v: Vec<f32> = pseudo_random(b * c * k, 10).into_iter().map(|x| x as f32).collect();
    let labels = ctx.layout.contact_labels();
    for ch in labels..labels + ctx.contacts.len() {
        // Normalised -20 and +20: denormalised far past both ends of [0, 1].
        v[ch * k + 1] = -20.0;
        v[ch * k + 2] = 20.0;
    }
    let pred = Tensor::<3>::from_data(TensorData::new(v, [b, c, k]), (&dev, DType::F32)).require_grad();
    let target = pred.clone().detach();
    let loss = losses(&ctx, &pred, &target).contact;
    let value = loss.clone().into_data().try_to_vec::<f32>().unwrap()[0];
    assert!(value.is_finite(), "contact loss {value}");
    let g = pred.grad(&loss.backward()).expect("gradient").into_data().try_to_vec::<f32>().unwrap();
    let bad: Vec<usize> = (0..g.len()).filter(|&i| !g[i].is_finite()).collect();
    assert!(bad.is_empty(), "non-finite gradient at {} of {} entries, first {:?}", bad.len(), g.len(), bad.first());
}
