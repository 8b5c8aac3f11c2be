//! Training and sampling end to end on committed data: a tiny run on the CMU fixture lowers
//! the loss, resumes exactly, and the committed default model streams without NaN.

use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard};
use tedi_motion::dataset::{self, PreparedClip};
use tedi_weights::config::{
    Config, DiffusionConfig, DistillConfig, InferenceSchedule, LossConfig, ModelConfig, TrainConfig,
};
use tedi_weights::train::{fixed_batch_loss, train, TrainOptions};

/// burn's flex backend draws initial weights and dropout masks from one process-wide seeded
/// generator, so tests that train or build a model in parallel would change each other's draws
/// (and a resumed run would no longer match a straight one): each test holds this lock.
static DEVICE_RNG: Mutex<()> = Mutex::new(());

fn device_rng() -> MutexGuard<'static, ()> {
    DEVICE_RNG.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn fixture_dataset() -> dataset::Dataset {
    let clip = tedi_motion::load_clip(&repo().join("data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh")).unwrap();
    let clips = vec![PreparedClip { name: "salsa/01.bvh".into(), skeleton: clip.skeleton, motion: clip.motion }];
    dataset::build(clips, 0.0, 30).unwrap()
}

fn tiny_config(steps: usize) -> Config {
    Config {
        model: ModelConfig::tiny(),
        diffusion: DiffusionConfig {
            levels: 16,
            cosine_s: 0.008,
            p_random: 0.6667,
            levels_per: Default::default(),
            input_perturbation: 0.0,
            dream_power: None,
            ramp_blocks: None,
            distill: None,
        },
        inference: vec![InferenceSchedule::new(0, 16, 1), InferenceSchedule::new(4, 6, 2)],
        loss: LossConfig {
            diff: 1.0,
            pos: 1.0,
            contact: 0.1,
            vel: 0.0,
            slide: 0.0,
            slide_frames: 8,
            contact_labels: Default::default(),
            contact_levels: Default::default(),
            norm: Default::default(),
            vel_norm: Default::default(),
            root_weight: 1.0,
            label_weight: 1.0,
            min_snr: 0.0,
        },
        train: TrainConfig {
            batch: 8,
            steps,
            lr: 3e-3,
            warmup: 10,
            weight_decay: 0.0,
            grad_clip: 1.0,
            ema: 0.9,
            seed: 7,
            mirror: true,
            motion_power: 0.0,
            style_any: 0.2,
            checkpoint_every: 50,
            log_every: 50,
        },
    }
}

#[test]
fn tiny_training_lowers_the_loss_on_a_fixed_batch() {
    let _rng = device_rng();
    let ds = fixture_dataset();
    let cfg = tiny_config(400);
    cfg.validate().unwrap();
    let device = burn::prelude::Device::flex();
    device.seed(11);
    let untrained = tedi_weights::model::Tedi::new(&cfg.model, ds.header.channels, &device);
    let before = fixed_batch_loss(&cfg, &ds, &untrained, 99).unwrap();
    let dir = fresh_dir("tiny");
    let (model, _ema) = train(&cfg, &ds, &TrainOptions { out: dir.clone(), ..Default::default() }).unwrap();
    let after = fixed_batch_loss(&cfg, &ds, &model, 99).unwrap();
    println!("fixed-batch x0 loss {before:.4} -> {after:.4} ({:.1}x lower)", before / after);
    assert!(after * 3.0 < before, "loss {before} -> {after}: expected at least 3x lower");
    assert!(dir.join("ema.safetensors").exists() && dir.join("log.csv").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn resuming_from_a_checkpoint_gives_the_same_weights() {
    let _rng = device_rng();
    let ds = fixture_dataset();
    // With dropout, so the resumed run must also redraw the same masks.
    let mut cfg = tiny_config(60);
    cfg.model.dropout = 0.2;
    let base = fresh_dir("resume");
    let straight = base.join("straight");
    let split = base.join("split");
    let (a, _) = train(&cfg, &ds, &TrainOptions { out: straight, ..Default::default() }).unwrap();
    let mut cfg_split = cfg.clone();
    cfg_split.train.checkpoint_every = 30;
    // The checkpoint cadence does not change the result; stop at 30, then resume.
    train(&cfg_split, &ds, &TrainOptions { out: split.clone(), max_steps_this_run: Some(30), ..Default::default() })
        .unwrap();
    let (b, _) = train(&cfg_split, &ds, &TrainOptions { out: split, resume: true, ..Default::default() }).unwrap();
    let la = fixed_batch_loss(&cfg, &ds, &a, 5).unwrap();
    let lb = fixed_batch_loss(&cfg, &ds, &b, 5).unwrap();
    println!("straight {la:.6}, resumed {lb:.6}");
    assert!((la - lb).abs() < 1e-4 * la.max(1e-6), "straight {la} vs resumed {lb}");
    // Dropout takes part: the same run without it ends elsewhere.
    let mut no_dropout = cfg.clone();
    no_dropout.model.dropout = 0.0;
    let opts = TrainOptions { out: base.join("plain"), ..Default::default() };
    let (c, _) = train(&no_dropout, &ds, &opts).unwrap();
    let lc = fixed_batch_loss(&cfg, &ds, &c, 5).unwrap();
    assert!((la - lc).abs() > 1e-4 * la.max(1e-6), "dropout 0.2 gave {la}, none gave {lc}");
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn a_step_with_non_finite_gradients_is_skipped_and_ten_in_a_row_stop_the_run() {
    let _rng = device_rng();
    let ds = fixture_dataset();
    let cfg = tiny_config(3);
    let base = fresh_dir("nan-grad");
    let opts = |sub: &str| TrainOptions { out: base.join(sub), ..Default::default() };
    // NaN gradients at the last of 3 steps: the run must end with the weights and EMA of a
    // clean run stopped after 2.
    let poisoned = TrainOptions { nan_gradients_at: vec![2], ..opts("poisoned") };
    let (pm, pe) = train(&cfg, &ds, &poisoned).unwrap();
    let (tm, te) = train(&cfg, &ds, &TrainOptions { max_steps_this_run: Some(2), ..opts("two") }).unwrap();
    let (cm, _) = train(&cfg, &ds, &opts("clean")).unwrap();
    let loss = |m: &tedi_weights::model::Tedi| fixed_batch_loss(&cfg, &ds, m, 5).unwrap();
    let (lp, lt, lc) = (loss(&pm), loss(&tm), loss(&cm));
    println!("skipped step 2: {lp}, two steps: {lt}, three clean steps: {lc}");
    assert!(lp.is_finite() && loss(&pe).is_finite());
    assert_eq!(lp, lt, "the skipped step changed the weights");
    assert_eq!(loss(&pe), loss(&te), "the skipped step changed the EMA");
    assert_ne!(lp, lc, "step 2 would have changed the weights, so the comparison says nothing");
    // Every step poisoned: the run stops at the tenth and says why.
    let mut long = cfg.clone();
    long.train.steps = 12;
    let always = TrainOptions { nan_gradients_at: (0..12).collect(), ..opts("always") };
    let err = train(&long, &ds, &always).expect_err("a run whose every step is skipped must stop").to_string();
    assert!(err.contains("non-finite gradients at step 9"), "{err}");
    assert!(err.contains("10th step in a row") && err.contains("no checkpoint was written yet"), "{err}");
    let _ = std::fs::remove_dir_all(&base);
}

/// An empty folder under the temp dir for this process's run `tag`.
fn fresh_dir(tag: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("tedi-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Asserts that a config field takes part in training: `variant` (named `what`) trained lowers
/// the fixed-batch x0 loss (on `plain`'s batch) of an untrained network and ends away from
/// `plain` trained.
fn assert_variant_trains_and_differs(plain: &Config, variant: &Config, what: &str) {
    let ds = fixture_dataset();
    variant.validate().unwrap();
    let base = fresh_dir(&what.replace(' ', "-"));
    let run = |cfg: &Config, sub: &str| {
        let opts = TrainOptions { out: base.join(sub), ..Default::default() };
        let (model, _) = train(cfg, &ds, &opts).unwrap();
        fixed_batch_loss(plain, &ds, &model, 5).unwrap()
    };
    let device = burn::prelude::Device::flex();
    device.seed(11);
    let untrained = tedi_weights::model::Tedi::new(&plain.model, ds.header.channels, &device);
    let before = fixed_batch_loss(plain, &ds, &untrained, 5).unwrap();
    let (lp, lv) = (run(plain, "plain"), run(variant, "variant"));
    let _ = std::fs::remove_dir_all(&base);
    println!("fixed-batch x0 loss: untrained {before:.4}, plain {lp:.4}, {what} {lv:.4}");
    assert!(lv.is_finite() && lv < before, "{what} run: {before} -> {lv}");
    assert!((lp - lv).abs() > 1e-4 * lp, "{what} gave {lv}, plain gave {lp}");
}

#[test]
fn min_snr_weighting_takes_part_in_training() {
    let _rng = device_rng();
    let plain = tiny_config(60);
    let mut weighted = plain.clone();
    weighted.loss.min_snr = 5.0;
    assert_variant_trains_and_differs(&plain, &weighted, "min-SNR 5");
}

#[test]
fn fine_tuning_starts_from_the_given_weights() {
    let _rng = device_rng();
    let ds = fixture_dataset();
    let cfg = tiny_config(60);
    let base = fresh_dir("init");
    let (_, trained_ema) = train(&cfg, &ds, &TrainOptions { out: base.join("a"), ..Default::default() }).unwrap();
    let init = Some(base.join("a/ema.safetensors"));
    // Zero steps of a fine-tune: model and EMA are exactly the initial weights.
    let (m, e) = train(
        &cfg,
        &ds,
        &TrainOptions { out: base.join("b"), max_steps_this_run: Some(0), init, ..Default::default() },
    )
    .unwrap();
    let want = fixed_batch_loss(&cfg, &ds, &trained_ema, 5).unwrap();
    let (lm, le) = (fixed_batch_loss(&cfg, &ds, &m, 5).unwrap(), fixed_batch_loss(&cfg, &ds, &e, 5).unwrap());
    assert_eq!((lm, le), (want, want), "fine-tune start {lm} / {le} vs trained {want}");
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn distillation_needs_its_teacher_and_changes_the_training_of_its_share() {
    let _rng = device_rng();
    let ds = fixture_dataset();
    // A B = 1 schedule with the B = 2 one's history and window to distil from.
    let mut plain = tiny_config(30);
    plain.inference.push(InferenceSchedule::new(4, 12, 1));
    plain.validate().unwrap();
    let base = fresh_dir("distill");
    train(&plain, &ds, &TrainOptions { out: base.join("teacher"), ..Default::default() }).unwrap();
    let teacher = Some(base.join("teacher/ema.safetensors"));
    let with = |share: f64| {
        let mut c = plain.clone();
        c.diffusion.distill = Some(DistillConfig { block: 2, teacher_block: 1, share });
        c.validate().unwrap();
        c
    };
    let err = train(&with(1.0), &ds, &TrainOptions { out: base.join("none"), ..Default::default() }).unwrap_err();
    assert!(err.to_string().contains("--teacher"), "{err}");
    let stray = TrainOptions { out: base.join("stray"), teacher: teacher.clone(), ..Default::default() };
    let err = train(&plain, &ds, &stray).unwrap_err();
    assert!(err.to_string().contains("diffusion.distill"), "{err}");
    // Fine-tunes from the teacher: a share of 0 is plain training to the bit (the distillation
    // draws come after the batch's), a share of 1 trains on the teacher's targets.
    let tune = |cfg: &Config, sub: &str, teacher: Option<PathBuf>| {
        let opts = TrainOptions {
            out: base.join(sub),
            init: base.join("teacher/ema.safetensors").into(),
            teacher,
            ..Default::default()
        };
        let (model, _) = train(cfg, &ds, &opts).unwrap();
        fixed_batch_loss(&plain, &ds, &model, 5).unwrap()
    };
    let lp = tune(&plain, "plain", None);
    let l0 = tune(&with(0.0), "share-0", teacher.clone());
    let l1 = tune(&with(1.0), "share-1", teacher);
    let _ = std::fs::remove_dir_all(&base);
    println!("fixed-batch x0 loss after the fine-tune: plain {lp:.5}, share 0 {l0:.5}, share 1 {l1:.5}");
    assert_eq!(lp, l0, "a share of 0 must train as plain");
    assert!(l1.is_finite() && (l1 - lp).abs() > 1e-4 * lp, "share 1 gave {l1}, plain {lp}");
}

#[test]
fn default_model_streams_1000_frames_without_nan() {
    let _rng = device_rng();
    let dir = repo().join("models/default");
    let bundle = tedi_weights::bundle::Bundle::load(&dir).expect("the committed default model loads");
    let primer = bundle.primer(&bundle.primer_names()[0]).unwrap();
    let raw = tedi_weights::report::rollout(&bundle, &primer, 0, 3, 1000, Vec::new(), None).unwrap();
    assert_eq!(raw.len(), 1000 * bundle.meta.channels);
    assert!(raw.iter().all(|v| v.is_finite()));
    // Decoded poses are sane: the root stays within a plausible height band.
    let c = bundle.meta.channels;
    for t in 0..1000 {
        let h = raw[t * c + 3];
        assert!((0.2..2.0).contains(&h), "frame {t}: root height {h} m");
    }
}

#[test]
fn default_model_denoises_unseen_clips() {
    let _rng = device_rng();
    let dir = repo().join("models/default");
    let bundle = tedi_weights::bundle::Bundle::load(&dir).unwrap();
    // A clip it was trained on (salsa 01) and the bundled primers, validation clips it never saw.
    let train_clip = tedi_motion::load_clip(&repo().join("data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh")).unwrap();
    let mut clips = vec![PreparedClip {
        name: "salsa/01.bvh".into(),
        skeleton: train_clip.skeleton.clone(),
        motion: train_clip.motion,
    }];
    for name in bundle.primer_names() {
        let motion =
            tedi_motion::load_clip_on(&dir.join(format!("primers/{name}.bvh")), &bundle.meta.skeleton).unwrap();
        clips.push(PreparedClip { name: format!("val/{name}.bvh"), skeleton: bundle.meta.skeleton.clone(), motion });
    }
    let mut ds = dataset::build(clips, 0.0, 30).unwrap();
    for c in ds.header.clips.iter_mut().filter(|c| c.name.starts_with("val/")) {
        c.split = dataset::Split::Val;
    }
    let gap = tedi_weights::report::denoising_gap(&bundle, &ds, 32, 4).unwrap();
    let [train, val] = gap.nearly_clean_mse;
    println!(
        "nearly clean x0 error train {train:.4}, validation {val:.4}; noisy input {:?}; all slots {:?}",
        gap.input_mse_nearly_clean, gap.all_slots_mse
    );
    // Over the whole ramp it recovers unseen clips far better than the data mean would (about
    // 1 in normalised units), and clips it trained on better still. Nearly clean frames come
    // back noisier than they went in (about 0.04-0.07 against 0.018 on the training clip): the x0
    // network does not pass fine detail through, which the eval report shows per model.
    let [all_train, all_val] = gap.all_slots_mse;
    assert!(all_val < 0.5, "validation x0 error over all slots {all_val}");
    assert!(all_train < all_val && train < val, "training {train}/{all_train} vs validation {val}/{all_val}");
    // The per-kind breakdown covers every channel once and averages back to the totals.
    let kinds: Vec<(&str, usize)> = gap.by_kind.iter().map(|g| (g.kind, g.channels)).collect();
    assert_eq!(kinds, [("root", 4), ("positions", 63), ("velocities", 63), ("rotations", 126), ("contacts", 4)]);
    let channels = bundle.meta.channels as f64;
    for (split, total) in [(0, train), (1, val)] {
        // Channel-weighted means of the kinds' [x0, input] errors.
        let [weighted, input] = gap.by_kind.iter().fold([0.0; 2], |[e, i], g| {
            let share = g.channels as f64 / channels;
            [e + g.nearly_clean_mse[split] * share, i + g.input_mse_nearly_clean[split] * share]
        });
        assert!((weighted - total).abs() < 1e-9 * total.max(1.0), "split {split}: {weighted} vs {total}");
        let want = gap.input_mse_nearly_clean[split];
        assert!((input - want).abs() < 1e-9 * want.max(1.0), "split {split}: input {input} vs {want}");
    }
    for g in &gap.by_kind {
        println!(
            "{} ({} channels): {:?} (input {:?})",
            g.kind, g.channels, g.nearly_clean_mse, g.input_mse_nearly_clean
        );
    }
    assert_eq!(gap.schedule, "H=0 64x1");
    // With clean history first, the nearly clean slots are the first noisy ones after it: their
    // input carries the lowest levels' noise (about 0.02, as at H = 0), not the history's none.
    let mut bundle = bundle;
    let h8 = bundle.config.inference[1];
    assert!(h8.history > 0, "the default's second schedule has history: {}", h8.label());
    bundle.config.inference = vec![h8];
    let gap = tedi_weights::report::denoising_gap(&bundle, &ds, 8, 4).unwrap();
    assert_eq!(gap.schedule, h8.label());
    let input = gap.input_mse_nearly_clean[0];
    assert!((0.005..0.1).contains(&input), "H={} nearly clean input error {input}", h8.history);
}

#[test]
fn motion_weighting_draws_idle_windows_less_often() {
    let _rng = device_rng();
    let clip = tedi_motion::load_clip(&repo().join("data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh")).unwrap();
    // A clip that holds the first pose for 400 frames, beside the dance.
    let still = {
        let first = clip.motion.slice(0, 1);
        let mut m = first.clone();
        for _ in 1..400 {
            m.root_pos.extend(first.root_pos.iter().copied());
            m.rotations.extend(first.rotations.iter().copied());
        }
        m
    };
    let clips = vec![
        PreparedClip { name: "salsa/01.bvh".into(), skeleton: clip.skeleton.clone(), motion: clip.motion.clone() },
        PreparedClip { name: "still/01.bvh".into(), skeleton: clip.skeleton, motion: still },
    ];
    let ds = dataset::build(clips, 0.0, 30).unwrap();
    let still_share = |power: f64| {
        let s =
            tedi_weights::train::WindowSampler::new(&ds, dataset::Split::Train, 16).unwrap().weighted_by_motion(power);
        let l = tedi_motion::features::layout(&ds.header.skeleton);
        let c = ds.header.channels;
        let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(3);
        let draws = 2000;
        let still = (0..draws)
            .filter(|_| {
                let w = s.raw_window(&mut rng, false);
                // The held pose has no joint velocity in any frame.
                (0..16)
                    .all(|t| w[t * c + l.velocities()..t * c + l.velocities() + 3 * l.joints].iter().all(|v| *v == 0.0))
            })
            .count();
        still as f64 / draws as f64
    };
    let (uniform, weighted) = (still_share(0.0), still_share(1.0));
    println!("share of still windows: uniform {uniform:.3}, weighted by motion {weighted:.3}");
    // Uniform draws follow the count of window starts; weighted, the still starts get the
    // 1 cm/s floor against the dance's speed.
    let starts: Vec<f64> = ds.header.clips.iter().map(|c| (c.frames - 15) as f64).collect();
    let expected = starts[1] / (starts[0] + starts[1]);
    assert!((uniform - expected).abs() < 0.05, "uniform draws: {uniform}, expected {expected}");
    assert!(weighted < uniform / 10.0, "weighted draws: {weighted} vs uniform {uniform}");
}

#[test]
fn input_perturbation_widens_the_training_noise_by_gamma() {
    let _rng = device_rng();
    let ds = fixture_dataset();
    let sampler = tedi_weights::train::WindowSampler::new(&ds, dataset::Split::Train, 16).unwrap();
    // The noise each input carries, in units of its level's sqrt(1 - ab): its variance is
    // 1 + gamma^2 with the perturbation (Ning et al. 2023), 1 without.
    let noise_variance = |gamma: f64| {
        let mut cfg = tiny_config(1);
        cfg.train.batch = 64;
        cfg.diffusion.input_perturbation = gamma;
        cfg.validate().unwrap();
        let schedule = tedi_weights::diffusion::Schedule::cosine(cfg.diffusion.levels, cfg.diffusion.cosine_s);
        let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(5);
        let b = tedi_weights::train::make_batch(&cfg, &sampler, &schedule, &mut rng);
        let (c, k) = (ds.header.channels, cfg.model.window);
        let (mut sum, mut n) = (0.0, 0usize);
        for i in 0..cfg.train.batch {
            for t in 0..k {
                let ab = schedule.alpha_bar[b.levels[i * k + t]];
                if ab > 0.99 {
                    continue; // (nearly) clean frames carry no noise to measure
                }
                for ch in 0..c {
                    let at = (i * c + ch) * k + t;
                    let e = (b.noisy[at] as f64 - ab.sqrt() * b.clean[at] as f64) / (1.0 - ab).sqrt();
                    sum += e * e;
                    n += 1;
                }
            }
        }
        sum / n as f64
    };
    let (plain, perturbed) = (noise_variance(0.0), noise_variance(0.5));
    println!("noise variance: plain {plain:.4}, gamma 0.5 {perturbed:.4}");
    assert!((plain - 1.0).abs() < 0.02, "plain DDPM noise variance {plain}");
    assert!((perturbed - 1.25).abs() < 0.03, "gamma 0.5 noise variance {perturbed}, expected 1.25");
    let mut bad = tiny_config(1);
    bad.diffusion.input_perturbation = -0.1;
    assert!(bad.validate().unwrap_err().to_string().contains("input_perturbation"));
}

#[test]
fn dream_rectification_moves_each_input_by_its_levels_share_of_the_prediction_error() {
    let _rng = device_rng();
    let ds = fixture_dataset();
    let cfg = tiny_config(1);
    let sampler = tedi_weights::train::WindowSampler::new(&ds, dataset::Split::Train, cfg.model.window).unwrap();
    let schedule = tedi_weights::diffusion::Schedule::cosine(cfg.diffusion.levels, cfg.diffusion.cosine_s);
    let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(9);
    let batch = tedi_weights::train::make_batch(&cfg, &sampler, &schedule, &mut rng);
    let (c, k) = (ds.header.channels, cfg.model.window);
    // A made-up prediction whose error differs per value, so a mixed-up index shows.
    let error = |at: usize| 0.1 + 0.01 * (at % 7) as f32;
    let x0_hat: Vec<f32> = batch.clean.iter().enumerate().map(|(at, x)| x + error(at)).collect();
    let mut levels_seen = std::collections::BTreeSet::new();
    for power in [0.0, 1.0] {
        let mut rectified = batch.clone();
        tedi_weights::train::rectify(&mut rectified, &x0_hat, &schedule, power, c, k).unwrap();
        assert_eq!(rectified.clean, batch.clean, "the targets stay the clean frames");
        for i in 0..cfg.train.batch {
            for t in 0..k {
                let level = batch.levels[i * k + t];
                levels_seen.insert(level);
                let ab = schedule.alpha_bar[level];
                let lambda = (1.0 - ab).powf(power / 2.0);
                for ch in 0..c {
                    let at = (i * c + ch) * k + t;
                    let moved = (rectified.noisy[at] - batch.noisy[at]) as f64;
                    let want = lambda * ab.sqrt() * error(at) as f64;
                    assert!((moved - want).abs() < 1e-5, "power {power}, level {level}: moved {moved}, want {want}");
                }
            }
        }
    }
    // Both ends of the schedule were in the batch: clean frames move fully at power 0 and not
    // at all at power 1, the noisiest hardly at either.
    assert!(levels_seen.contains(&0) && levels_seen.iter().any(|&l| l >= cfg.diffusion.levels - 2));
    // A perfect prediction leaves the inputs as they were.
    let mut same = batch.clone();
    tedi_weights::train::rectify(&mut same, &batch.clean, &schedule, 0.0, c, k).unwrap();
    assert_eq!(same.noisy, batch.noisy);
    // A prediction of the wrong size is an error, and leaves the batch as it was.
    let err = tedi_weights::train::rectify(&mut same, &batch.clean[1..], &schedule, 0.0, c, k).unwrap_err();
    assert!(err.to_string().contains("predicted values"), "{err}");
    assert_eq!(same.noisy, batch.noisy);
    let mut bad = tiny_config(1);
    bad.diffusion.dream_power = Some(-1.0);
    assert!(bad.validate().unwrap_err().to_string().contains("dream_power"));
}

#[test]
fn label_weight_takes_part_in_training() {
    let _rng = device_rng();
    let plain = tiny_config(60);
    let mut weighted = plain.clone();
    weighted.loss.label_weight = 10.0;
    assert_variant_trains_and_differs(&plain, &weighted, "label weight 10");
}

#[test]
fn dream_rectification_takes_part_in_training() {
    let _rng = device_rng();
    let plain = tiny_config(60);
    let mut dream = plain.clone();
    dream.diffusion.dream_power = Some(1.0);
    assert_variant_trains_and_differs(&plain, &dream, "DREAM");
}

/// Styles take part in training (each style's row of the table moves, and the network's output
/// depends on the style asked), a config whose table does not fit the dataset's styles is
/// refused, and a run on two threads (no dropout) resumes to the same weights.
#[test]
fn styles_train_and_a_threaded_run_resumes_exactly() {
    use burn::prelude::*;
    use tedi_motion::dataset::{BuildOptions, SplitRule};
    let _rng = device_rng();
    let clip = tedi_motion::load_clip(&repo().join("data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh")).unwrap();
    let half = clip.motion.num_frames() / 2;
    let clips = vec![
        PreparedClip {
            name: "salsa/a.bvh".into(),
            skeleton: clip.skeleton.clone(),
            motion: clip.motion.slice(0, half),
        },
        PreparedClip {
            name: "salsa/b.bvh".into(),
            skeleton: clip.skeleton.clone(),
            motion: clip.motion.slice(half, clip.motion.num_frames()),
        },
    ];
    let labels = tedi_motion::styles::StyleLabels::parse("salsa/a first\nsalsa/b second\n", "labels").unwrap();
    let options = BuildOptions { split: SplitRule::fraction(0.0), min_frames: 30, styles: Some(&labels) };
    let ds = dataset::build_with(clips, Vec::new(), &options).unwrap();
    assert_eq!(ds.header.styles, ["first", "second"]);
    let mut cfg = tiny_config(40);
    cfg.model.styles = 4;
    let e = train(&cfg, &ds, &TrainOptions { out: fresh_dir("styles-bad"), ..Default::default() }).unwrap_err();
    assert!(e.to_string().contains("model.styles is 4 but the dataset has 2 style(s) (first, second)"), "{e}");
    cfg.model.styles = 3;
    assert!(tedi_weights::step::parts_for(&cfg) >= 1);
    let base = fresh_dir("styles");
    let straight = base.join("straight");
    let split = base.join("split");
    let (a, _) = train(&cfg, &ds, &TrainOptions { out: straight, ..Default::default() }).unwrap();
    let mut cfg_split = cfg.clone();
    cfg_split.train.checkpoint_every = 20;
    train(&cfg_split, &ds, &TrainOptions { out: split.clone(), max_steps_this_run: Some(20), ..Default::default() })
        .unwrap();
    let (b, _) = train(&cfg_split, &ds, &TrainOptions { out: split, resume: true, ..Default::default() }).unwrap();
    let (la, lb) = (fixed_batch_loss(&cfg, &ds, &a, 5).unwrap(), fixed_batch_loss(&cfg, &ds, &b, 5).unwrap());
    assert!((la - lb).abs() < 1e-4 * la.max(1e-6), "straight {la} vs resumed {lb}");
    let table: Vec<f32> = a.style.as_ref().unwrap().val().into_data().try_to_vec::<f32>().unwrap();
    let e = cfg.model.embed_width;
    for row in 1..3 {
        let norm: f32 = table[row * e..(row + 1) * e].iter().map(|v| v * v).sum();
        assert!(norm > 0.0, "style row {row} never moved from zero");
    }
    let device = Device::flex();
    let (c, k, f) = (ds.header.channels, cfg.model.window, cfg.model.level_features);
    let x = Tensor::<3>::random([1, c, k], burn::tensor::Distribution::Normal(0.0, 1.0), &device);
    let lf = Tensor::<3>::zeros([1, k, f], &device);
    let mix = |row: usize| {
        let mut m = vec![0f32; 3];
        m[row] = 1.0;
        Tensor::<2>::from_data(TensorData::new(m, [1, 3]), &device)
    };
    let out = |row| a.forward_styled(x.clone(), lf.clone(), mix(row)).into_data().try_to_vec::<f32>().unwrap();
    let (first, second) = (out(1), out(2));
    let gap = first.iter().zip(&second).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max);
    assert!(gap > 1e-6, "the two styles give the same output (largest difference {gap})");
    // The sampler streams the style it is asked for.
    let primer = {
        let mut f = ds.clip_features(&ds.header.clips[0])[..k * c].to_vec();
        ds.header.normalization.normalize(&mut f);
        f
    };
    let stream = |style: Option<Vec<f32>>| {
        let mut s = tedi_weights::sampler::Sampler::new(&a, &cfg, cfg.inference[0], c, &primer, 9).unwrap();
        s.style = style;
        s.run(24)
    };
    let (one, two, any) = (stream(Some(vec![0.0, 1.0, 0.0])), stream(Some(vec![0.0, 0.0, 1.0])), stream(None));
    assert_ne!(one, two, "two styles streamed the same frames");
    assert_eq!(any, stream(Some(vec![1.0, 0.0, 0.0])), "no style is the 'any' row");
    // A model without a style input refuses one, by name.
    let default = tedi_weights::bundle::Bundle::load(&repo().join("models/default")).unwrap();
    let e = default.style_mix("walk").unwrap_err().to_string();
    assert!(e.contains("style 'walk': this model has no style input"), "{e}");
    let _ = std::fs::remove_dir_all(&base);
}

/// The style classifier of `eval --style` tells a walk from salsa on windows it was not fitted
/// on, and scores a stream of each clip's own frames as that clip's style.
#[test]
fn the_style_classifier_tells_held_out_walking_from_salsa() {
    use tedi_motion::dataset::{BuildOptions, SplitRule};
    use tedi_weights::style_fidelity::{style_features, StyleClassifier};
    let load = |p: &str| tedi_motion::load_clip(&repo().join(p)).unwrap();
    let (walk, salsa) =
        (load("data/fixtures/cmu-pair/daz_02_01.bvh"), load("data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh"));
    let mut clips = Vec::new();
    for (name, clip) in [("walk", &walk), ("salsa", &salsa)] {
        let (n, half) = (clip.motion.num_frames(), clip.motion.num_frames() / 2);
        for (i, (a, b)) in [(0, half), (half, n)].into_iter().enumerate() {
            let motion = clip.motion.slice(a, b);
            clips.push(PreparedClip { name: format!("{name}/{i}.bvh"), skeleton: clip.skeleton.clone(), motion });
        }
    }
    let labels = tedi_motion::styles::StyleLabels::parse("walk/ walk\nsalsa/ salsa\n", "labels").unwrap();
    let options = BuildOptions {
        split: SplitRule { by_style: true, ..SplitRule::fraction(0.4) },
        min_frames: 32,
        styles: Some(&labels),
    };
    let ds = dataset::build_with(clips, Vec::new(), &options).unwrap();
    let skel = ds.header.skeleton.clone();
    let c = StyleClassifier::fit(&ds, &skel, ds.header.fps).unwrap();
    for style in ["walk", "salsa"] {
        let share = c.validation_share(&ds, &skel, ds.header.fps, style).unwrap();
        println!("{style}: {share:.2} of its held-out windows");
        assert!(share >= 0.5, "{style}: only {share:.2} of its held-out windows classified as {style}");
    }
    let val =
        ds.header.clips.iter().find(|c| c.style.as_deref() == Some("walk") && c.split == dataset::Split::Val).unwrap();
    let windows = style_features(
        &skel,
        &tedi_weights::eval::Decoded::new(&skel, ds.clip_features(val), ds.header.fps),
        ds.header.fps,
    );
    assert!(c.share(&windows, "walk").unwrap() > c.share(&windows, "salsa").unwrap());
    assert_eq!(c.share(&windows, "tango"), None);
}
