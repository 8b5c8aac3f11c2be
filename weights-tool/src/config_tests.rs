//! Tests of `config.rs`: defaults, refusals by field, `extends`, every committed config loads.

use super::*;

#[test]
fn zero_steps_between_checkpoints_or_log_lines_is_refused() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/config.json");
    let c = Config::load(Path::new(path)).unwrap();
    for (checkpoint_every, log_every) in [(0, 25), (250, 0)] {
        let mut bad = c.clone();
        (bad.train.checkpoint_every, bad.train.log_every) = (checkpoint_every, log_every);
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("checkpoint_every and train.log_every"), "{e}");
    }
}

#[test]
fn extends_applies_a_merge_patch_over_its_base_and_refuses_cycles() {
    let dir = std::env::temp_dir().join(format!("tedi-config-extends-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let default = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/config.json");
    std::fs::copy(default, dir.join("base.json")).unwrap();
    std::fs::write(
        dir.join("child.json"),
        r#"{"extends": "base.json", "loss": {"min_snr": 0, "vel": null}, "inference": [{"history": 8, "slots": 14, "block": 4}]}"#,
    )
    .unwrap();
    std::fs::write(dir.join("grandchild.json"), r#"{"extends": "child.json", "train": {"seed": 9}}"#).unwrap();
    let base = Config::load(&dir.join("base.json")).unwrap();
    let c = Config::load(&dir.join("grandchild.json")).unwrap();
    let mut expected = base.clone();
    expected.loss.min_snr = 0.0;
    expected.loss.vel = 0.0;
    expected.inference = vec![InferenceSchedule::new(8, 14, 4)];
    expected.train.seed = 9;
    assert_eq!(c, expected);
    assert_ne!(base.loss.vel, expected.loss.vel, "the null must remove a value the base sets");
    // The resolved config is a complete document that loads to the same thing on its own.
    std::fs::write(dir.join("resolved.json"), c.to_json().unwrap()).unwrap();
    assert_eq!(Config::load(&dir.join("resolved.json")).unwrap(), c);

    std::fs::write(dir.join("loop.json"), r#"{"extends": "loop.json"}"#).unwrap();
    let e = format!("{:#}", Config::load(&dir.join("loop.json")).unwrap_err());
    assert!(e.contains("levels of \"extends\""), "{e}");
    std::fs::write(dir.join("typo.json"), r#"{"extends": "base.json", "loss": {"min_snrr": 5}}"#).unwrap();
    let e = format!("{:#}", Config::load(&dir.join("typo.json")).unwrap_err());
    assert!(e.contains("min_snrr"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn every_research_config_loads() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../research/configs"));
    let mut n = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "json") {
            Config::load(&path).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 60, "only {n} configs in {}", dir.display());
}

#[test]
fn schedule_levels() {
    let s = InferenceSchedule::new(2, 4, 2);
    assert_eq!(s.levels(8), vec![0, 0, 2, 2, 4, 4, 6, 6, 8, 8]);
    let paper = InferenceSchedule::new(0, 5, 1);
    assert_eq!(paper.levels(5), vec![1, 2, 3, 4, 5]);
    // Staggered: the B = 1 ramp of the same window, a different layout from the unstaggered.
    let staggered = InferenceSchedule { stagger: true, ..s };
    assert_eq!(staggered.levels(8), vec![0, 0, 1, 2, 3, 4, 5, 6, 7, 8]);
    assert_eq!(
        InferenceSchedule { stagger: true, ..InferenceSchedule::new(8, 14, 4) }.levels(64),
        InferenceSchedule::new(8, 56, 1).levels(64)
    );
    assert!(!staggered.same_layout(&s) && staggered.label().contains("staggered"));
}

#[test]
fn slide_window_defaults_to_eight_frames_and_must_fit_the_window_where_used() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/config.json");
    // The default config with its slide fields taken out: what an older config reads as.
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let loss = v["loss"].as_object_mut().unwrap();
    loss.remove("slide");
    loss.remove("slide_frames");
    let mut c: Config = serde_json::from_value(v).unwrap();
    assert_eq!((c.loss.slide, c.loss.slide_frames), (0.0, 8));
    // The defaults are left out when written, so older configs keep their bytes.
    assert!(!serde_json::to_string(&c).unwrap().contains("slide"));
    c.validate().unwrap();
    for bad in [0, c.model.window] {
        c.loss.slide_frames = bad;
        c.loss.slide = 0.0;
        c.validate().unwrap();
        c.loss.slide = 1.0;
        let err = c.validate().unwrap_err().to_string();
        assert!(err.contains("slide_frames"), "{err}");
    }
}

#[test]
fn error_norm_defaults_to_l2_reads_l1_and_refuses_anything_else() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/config.json");
    let text = std::fs::read_to_string(path).unwrap();
    let c: Config = serde_json::from_str(&text).unwrap();
    assert_eq!((c.loss.norm, c.loss.vel_norm), (ErrorNorm::L2, ErrorNorm::L2));
    // Left out when written, so the configs trained before the field keep their bytes.
    assert!(!serde_json::to_string(&c).unwrap().contains("norm"));
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["loss"]["norm"] = "l1".into();
    let c: Config = serde_json::from_value(v.clone()).unwrap();
    assert_eq!((c.loss.norm, c.loss.vel_norm), (ErrorNorm::L1, ErrorNorm::L2));
    assert!(serde_json::to_string(&c).unwrap().contains(r#""norm":"l1""#));
    v["loss"]["norm"] = "l3".into();
    let err = serde_json::from_value::<Config>(v).unwrap_err().to_string();
    assert!(err.contains("l3") && err.contains("l1"), "{err}");
}

#[test]
fn channel_weights_default_to_one_and_must_be_positive() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/config.json");
    let text = std::fs::read_to_string(path).unwrap();
    let c: Config = serde_json::from_str(&text).unwrap();
    assert_eq!((c.loss.root_weight, c.loss.label_weight), (1.0, 1.0));
    let written = serde_json::to_string(&c).unwrap();
    assert!(!written.contains("root_weight") && !written.contains("label_weight"), "{written}");
    for key in ["root_weight", "label_weight"] {
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["loss"][key] = 10.0.into();
        let c: Config = serde_json::from_value(v.clone()).unwrap();
        assert_eq!(c.loss.root_weight + c.loss.label_weight, 11.0, "{key}");
        c.validate().unwrap();
        for bad in [0.0, -1.0] {
            v["loss"][key] = bad.into();
            let err = serde_json::from_value::<Config>(v.clone()).unwrap().validate().unwrap_err().to_string();
            assert!(err.contains(key), "{key} = {bad}: {err}");
        }
    }
}

#[test]
fn min_snr_defaults_to_off_and_refuses_negative_values_and_the_slide_term() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/config.json");
    let text = std::fs::read_to_string(path).unwrap();
    // The default model's fine-tune is trained with min-SNR 20; without the key the weighting is off.
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["loss"]["min_snr"], 20.0);
    v["loss"].as_object_mut().unwrap().remove("min_snr");
    let c: Config = serde_json::from_value(v.clone()).unwrap();
    assert_eq!(c.loss.min_snr, 0.0);
    assert!(!serde_json::to_string(&c).unwrap().contains("min_snr"));
    v["loss"]["min_snr"] = 5.0.into();
    let mut c: Config = serde_json::from_value(v.clone()).unwrap();
    c.validate().unwrap();
    c.loss.slide = 0.3;
    let err = c.validate().unwrap_err().to_string();
    assert!(err.contains("min_snr") && err.contains("slide"), "{err}");
    v["loss"]["min_snr"] = (-1.0).into();
    let err = serde_json::from_value::<Config>(v).unwrap().validate().unwrap_err().to_string();
    assert!(err.contains("min_snr"), "{err}");
}

#[test]
fn schedule_eta_defaults_to_ddpm_and_must_be_in_range() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/config.json");
    let text = std::fs::read_to_string(path).unwrap();
    let c: Config = serde_json::from_str(&text).unwrap();
    let ddpm = c.inference[0];
    assert_eq!((ddpm.eta, ddpm.eta_levels, ddpm.eta_at(1), ddpm.sampler_label()), (1.0, 0, 1.0, String::new()));
    // DDPM schedules are written without the fields, so older configs keep their bytes.
    assert!(!serde_json::to_string(&ddpm).unwrap().contains("eta"));
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["inference"][1]["eta"] = 0.7.into();
    v["inference"][1]["eta_levels"] = 16.into();
    let c: Config = serde_json::from_value(v.clone()).unwrap();
    c.validate().unwrap();
    let s = c.inference[1];
    assert_eq!((s.eta_at(1), s.eta_at(16), s.eta_at(17)), (0.7, 0.7, 1.0));
    assert_eq!(s.sampler_label(), " eta 0.7 at levels 1-16");
    assert!(s.same_layout(&InferenceSchedule::new(8, 56, 1)) && s != InferenceSchedule::new(8, 56, 1));
    for (eta, levels) in [(4.5, 16), (-0.1, 16), (0.5, 65)] {
        v["inference"][1]["eta"] = eta.into();
        v["inference"][1]["eta_levels"] = levels.into();
        let err = serde_json::from_value::<Config>(v.clone()).unwrap().validate().unwrap_err().to_string();
        assert!(err.contains("eta"), "{err}");
    }
    // Above 1 (the fresh-noise end of DDIM) and the sampler's temperature.
    v["inference"][1]["eta"] = 2.0.into();
    v["inference"][1]["eta_levels"] = 0.into();
    v["inference"][1]["noise_scale"] = 1.3.into();
    v["inference"][1]["noise_scale_above"] = 48.into();
    let c: Config = serde_json::from_value(v.clone()).unwrap();
    c.validate().unwrap();
    let s = c.inference[1];
    assert_eq!((s.noise_scale_at(48), s.noise_scale_at(49)), (1.0, 1.3));
    assert_eq!(s.sampler_label(), " eta 2 noise x1.3 above level 48");
    assert!(s.same_layout(&InferenceSchedule::new(8, 56, 1)));
    assert_eq!(ddpm.noise_scale_at(64), 1.0);
    assert!(!serde_json::to_string(&ddpm).unwrap().contains("noise"));
    for (scale, above) in [(0.0, 0), (2.5, 0), (1.2, 64)] {
        v["inference"][1]["noise_scale"] = scale.into();
        v["inference"][1]["noise_scale_above"] = above.into();
        let err = serde_json::from_value::<Config>(v.clone()).unwrap().validate().unwrap_err().to_string();
        assert!(err.contains("noise_scale"), "{scale} above {above}: {err}");
    }
}

#[test]
fn ramp_blocks_name_the_schedules_training_draws() {
    use rand::SeedableRng;
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/config.json");
    let text = std::fs::read_to_string(path).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["diffusion"]["p_random"] = 0.0.into();
    v["diffusion"]["ramp_blocks"] = serde_json::json!([4]);
    let c: Config = serde_json::from_value(v.clone()).unwrap();
    c.validate().unwrap();
    // The default's B = 4 schedules: one level per block, and staggered (the B = 1 ramp).
    let b4: Vec<Vec<usize>> =
        c.inference.iter().filter(|s| s.block == 4).map(|s| s.levels(c.diffusion.levels)).collect();
    assert_eq!(b4.len(), 2);
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let mut seen = [0; 2];
    for _ in 0..50 {
        let drawn = crate::diffusion::training_levels(&c, &mut rng);
        let at = b4.iter().position(|l| *l == drawn).expect("a B = 4 ramp");
        seen[at] += 1;
    }
    assert!(seen.iter().all(|&n| n > 0), "{seen:?}");
    for (bad, what) in [(serde_json::json!([3]), "block 3"), (serde_json::json!([]), "empty")] {
        v["diffusion"]["ramp_blocks"] = bad;
        let err = serde_json::from_value::<Config>(v.clone()).unwrap().validate().unwrap_err().to_string();
        assert!(err.contains("ramp_blocks") && err.contains(what), "{err}");
    }
}
