//! Progressive distillation on TEDi's buffer (Salimans & Ho 2022, applied per frame): a
//! student that moves every frame of a B-frame-block buffer one block's worth of levels in one
//! pass, trained to land where the teacher lands in `ratio` deterministic (DDIM) passes of
//! the finer schedule with the same history and window.
//!
//! One distilled window: a clean training window noised to the student's ramp; the teacher
//! (a frozen copy of the weights it is given) steps every noisy frame down the finer
//! schedule's levels with DDIM, `ratio` passes, each frame ending at the level of the student
//! slot ahead of it (the front block at 0); the x0 target of a frame at level t that ended at
//! `x_s` is the x0 with which one DDIM step t -> s from its input gives `x_s` exactly:
//! `(x_s - (sigma_s / sigma_t) x_t) / (alpha_s - (sigma_s / sigma_t) alpha_t)`, or `x_s`
//! itself when s = 0. History frames keep the clean target. The student sampled with the
//! same DDIM step (`eta: 0`) reproduces the teacher's finer sampler at a `ratio`-th of the
//! passes.

use crate::config::{Config, DistillConfig, InferenceSchedule};
use crate::diffusion::{level_features, Schedule};
use crate::model::Tedi;
use crate::train::Batch;
use anyhow::{bail, Result};
use burn::prelude::*;
use rand::rngs::StdRng;
use rand::Rng;
use rand_distr::StandardNormal;

/// The student's and the teacher's schedules of a distillation config
/// ([`DistillConfig::layouts`]).
pub fn layouts(config: &Config, d: &DistillConfig) -> Result<(InferenceSchedule, InferenceSchedule, usize)> {
    d.layouts(config)
}

/// Levels of the teacher's slots 0..=slots (slot 0 is the clean level 0).
fn slot_levels(layout: &InferenceSchedule, levels: usize) -> Vec<usize> {
    let per_frame = layout.levels(levels);
    let mut out = vec![0];
    out.extend((0..layout.slots).map(|j| per_frame[layout.history + j * layout.block]));
    out
}

/// DDIM step of one value from level t to s with the prediction x0: the schedule's posterior
/// at eta 0 (`c0 x0 + ct x_t`; to level 0 it is x0 itself).
fn ddim(schedule: &Schedule, t: usize, s: usize, xt: f64, x0: f64) -> f64 {
    let (c0, ct, _) = schedule.posterior_eta(t, s, 0.0);
    c0 * x0 + ct * xt
}

/// The x0 with which one DDIM step t -> s from `xt` gives `xs`: [`ddim`] solved for x0.
pub fn target_x0(schedule: &Schedule, t: usize, s: usize, xt: f64, xs: f64) -> f64 {
    // A clean frame (level 0, the history) takes no step.
    if t == 0 {
        return xs;
    }
    let (c0, ct, _) = schedule.posterior_eta(t, s, 0.0);
    (xs - ct * xt) / c0
}

/// Replaces a share of `batch`'s windows (each with probability `d.share`) by distilled ones:
/// input noised to the student's ramp, target from the teacher's passes, levels and level
/// features the student's. `teacher` is the frozen inner module.
#[allow(clippy::too_many_arguments)]
pub fn distill_batch(
    config: &Config,
    d: &DistillConfig,
    batch: &mut Batch,
    teacher: &Tedi,
    schedule: &Schedule,
    channels: usize,
    rng: &mut StdRng,
) -> Result<usize> {
    let (student, tl, ratio) = layouts(config, d)?;
    let (k, f, t_levels) = (config.model.window, config.model.level_features, config.diffusion.levels);
    let n_win = batch.levels.len() / k;
    let chosen: Vec<usize> = (0..n_win).filter(|_| rng.random::<f64>() < d.share).collect();
    if chosen.is_empty() {
        return Ok(0);
    }
    let h = student.history;
    let teacher_slots = slot_levels(&tl, t_levels);
    // Teacher slot index of every frame at the start: block j (1-based) of the student sits at
    // the teacher's slot ratio * j (the same level, both round(j * levels / slots)).
    let start_slot: Vec<usize> =
        (0..k).map(|p| if p < h { 0 } else { ratio * ((p - h) / student.block + 1) }).collect();
    let student_levels = student.levels(t_levels);
    for p in h..k {
        if teacher_slots[start_slot[p]] != student_levels[p] {
            bail!(
                "diffusion.distill: the student's level {} at frame {p} is not the teacher's slot {} level {}",
                student_levels[p],
                start_slot[p],
                teacher_slots[start_slot[p]]
            );
        }
    }
    let n = chosen.len();
    // Inputs at the student's levels, [n, C, K].
    let mut x = vec![0f32; n * channels * k];
    for (w, &i) in chosen.iter().enumerate() {
        for t in 0..k {
            let ab = schedule.alpha_bar[student_levels[t]];
            let (sa, sn) = (ab.sqrt() as f32, (1.0 - ab).sqrt() as f32);
            for ch in 0..channels {
                let x0 = batch.clean[(i * channels + ch) * k + t];
                let e: f32 = rng.sample(StandardNormal);
                x[(w * channels + ch) * k + t] = sa * x0 + sn * e;
            }
        }
    }
    let device = teacher.input.weight.val().device();
    let mut cur = x.clone();
    for step in 0..ratio {
        let lv: Vec<usize> = (0..k).map(|p| teacher_slots[start_slot[p].saturating_sub(step)]).collect();
        let feats: Vec<f32> = (0..n).flat_map(|_| lv.iter().flat_map(|&l| level_features(l, f))).collect();
        let xt = Tensor::<3>::from_data(TensorData::new(cur.clone(), [n, channels, k]), &device);
        let lf = Tensor::<3>::from_data(TensorData::new(feats, [n, k, f]), &device);
        let x0: Vec<f32> = teacher
            .forward(xt, lf)
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| anyhow::anyhow!("teacher pass: {e:?}"))?;
        if x0.len() != cur.len() {
            bail!("teacher pass gave {} values for {}", x0.len(), cur.len());
        }
        for (at, v) in cur.iter_mut().enumerate() {
            let p = at % k;
            if p < h {
                continue;
            }
            let (from, to) = (lv[p], teacher_slots[start_slot[p].saturating_sub(step + 1)]);
            *v = ddim(schedule, from, to, *v as f64, x0[at] as f64) as f32;
        }
    }
    let feats: Vec<f32> = student_levels.iter().flat_map(|&l| level_features(l, f)).collect();
    for (w, &i) in chosen.iter().enumerate() {
        for ch in 0..channels {
            for p in 0..k {
                let at = (w * channels + ch) * k + p;
                let to = (i * channels + ch) * k + p;
                batch.noisy[to] = x[at];
                if p >= h {
                    let s = teacher_slots[start_slot[p] - ratio];
                    batch.clean[to] = target_x0(schedule, student_levels[p], s, x[at] as f64, cur[at] as f64) as f32;
                }
            }
        }
        batch.levels[i * k..(i + 1) * k].copy_from_slice(&student_levels);
        batch.level_features[i * k * f..(i + 1) * k * f].copy_from_slice(&feats);
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ModelConfig;
    use burn::module::{Module, ModuleMapper, Param};
    use rand::SeedableRng;

    fn config(distill: serde_json::Value) -> Result<Config> {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/config.json");
        let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path)?)?;
        v["model"] = serde_json::to_value(ModelConfig::tiny())?;
        v["diffusion"]["levels"] = 16.into();
        v["diffusion"]["distill"] = distill;
        v["inference"] = serde_json::json!([
            {"history": 0, "slots": 16, "block": 1},
            {"history": 4, "slots": 12, "block": 1},
            {"history": 4, "slots": 6, "block": 2},
            {"history": 4, "slots": 3, "block": 4, "eta": 2.0}
        ]);
        let c: Config = serde_json::from_value(v)?;
        c.validate()?;
        Ok(c)
    }

    struct Zero;
    impl ModuleMapper for Zero {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            param.map(|e| e.zeros_like())
        }
    }

    #[test]
    fn a_config_distils_between_two_schedules_of_one_buffer() {
        let c = config(serde_json::json!({"block": 4, "share": 0.5})).unwrap();
        let d = c.diffusion.distill.unwrap();
        let (student, teacher, ratio) = layouts(&c, &d).unwrap();
        assert_eq!((student.block, teacher.block, ratio), (4, 1, 4));
        let two = config(serde_json::json!({"block": 4, "teacher_block": 2, "share": 1.0})).unwrap();
        assert_eq!(layouts(&two, &two.diffusion.distill.unwrap()).unwrap().2, 2);
        for (bad, what) in [
            (serde_json::json!({"block": 3, "share": 0.5}), "distill.block 3"),
            (serde_json::json!({"block": 2, "teacher_block": 4, "share": 0.5}), "multiple of teacher_block"),
            (serde_json::json!({"block": 4, "share": 1.5}), "share"),
            (serde_json::json!({"block": 4}), "share"),
        ] {
            let err = format!("{:#}", config(bad).unwrap_err());
            assert!(err.contains(what), "{what}: {err}");
        }
    }

    #[test]
    fn a_teacher_that_predicts_zero_gives_zero_targets_at_the_students_levels() {
        // With x0_hat = 0 every DDIM step only rescales the noise, so the chain of teacher
        // steps from level t to s is the one student step with x0 = 0 whatever the levels
        // between: every distilled target must be 0 and every frame must carry its level.
        let c = config(serde_json::json!({"block": 4, "share": 1.0})).unwrap();
        let d = c.diffusion.distill.unwrap();
        let (channels, k, f, windows) = (6, c.model.window, c.model.level_features, 3);
        let device = Device::flex();
        let teacher = Tedi::new(&c.model, channels, &device).map(&mut Zero);
        let schedule = Schedule::cosine(c.diffusion.levels, c.diffusion.cosine_s);
        let mut rng = StdRng::seed_from_u64(7);
        let clean: Vec<f32> = (0..windows * channels * k).map(|_| rng.sample(StandardNormal)).collect();
        let batch = Batch {
            noisy: clean.clone(),
            clean: clean.clone(),
            level_features: vec![0.0; windows * k * f],
            levels: vec![0; windows * k],
            styles: Vec::new(),
        };
        let mut none = batch.clone();
        let off = DistillConfig { share: 0.0, ..d };
        assert_eq!(distill_batch(&c, &off, &mut none, &teacher, &schedule, channels, &mut rng).unwrap(), 0);
        assert_eq!((none.noisy, none.clean), (batch.noisy.clone(), batch.clean.clone()));

        let mut b = batch.clone();
        assert_eq!(distill_batch(&c, &d, &mut b, &teacher, &schedule, channels, &mut rng).unwrap(), windows);
        let (student, _, _) = layouts(&c, &d).unwrap();
        let levels = student.levels(c.diffusion.levels);
        let feats: Vec<f32> = levels.iter().flat_map(|&l| level_features(l, f)).collect();
        for w in 0..windows {
            assert_eq!(b.levels[w * k..(w + 1) * k], levels[..]);
            assert_eq!(b.level_features[w * k * f..(w + 1) * k * f], feats[..]);
            for ch in 0..channels {
                for p in 0..k {
                    let at = (w * channels + ch) * k + p;
                    if p < student.history {
                        assert_eq!((b.noisy[at], b.clean[at]), (clean[at], clean[at]), "history frame {p}");
                    } else {
                        assert!(b.clean[at].abs() < 1e-4, "frame {p} at level {}: target {}", levels[p], b.clean[at]);
                        assert_ne!(b.noisy[at], clean[at], "frame {p} was not noised");
                    }
                }
            }
        }
    }

    #[test]
    fn the_target_makes_one_ddim_step_land_on_the_teachers_value() {
        let s = Schedule::cosine(64, 0.008);
        for (t, u, xt, xs) in [(9, 5, 0.3, -0.2), (64, 59, 1.7, 0.4), (23, 18, -0.8, -0.5)] {
            let x0 = target_x0(&s, t, u, xt, xs);
            assert!((ddim(&s, t, u, xt, x0) - xs).abs() < 1e-9, "{t} -> {u}");
        }
        assert_eq!(target_x0(&s, 5, 0, 0.3, -0.2), -0.2);
    }
}
