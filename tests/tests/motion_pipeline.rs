//! The motion pipeline on the committed CMU fixtures: parse, round trip, mirroring, datasets,
//! rendering.

use tedi_motion::bvh::Bvh;
use tedi_motion::dataset::{self, Dataset, PreparedClip, SpeedVariant, Split};
use tedi_motion::features::{self, FeatureMirror, Normalization};
use tedi_motion::math::Vec3;
use tedi_motion::render::{filmstrip_png, FilmstripOptions, StripRow};
use tedi_motion::skeleton::{self, mirror, Profile, Skeleton};
use tedi_motion::{load_clip, roundtrip};
use tedi_tests::fixtures;

fn fixture_clips() -> Vec<(String, tedi_motion::Clip)> {
    let files = dataset::find_bvh_files(&fixtures()).expect("fixtures folder");
    assert_eq!(files.len(), 4, "expected the 4 committed fixtures");
    files.into_iter().map(|(n, p)| (n, load_clip(&p).expect("fixture loads"))).collect()
}

#[test]
fn fixtures_detect_their_profiles() {
    for (name, clip) in fixture_clips() {
        let expected = if name.starts_with("cmu-dance") { "cmu-dance" } else { "cmu-hahne" };
        assert_eq!(clip.skeleton.profile, expected, "{name}");
        // Fingers, thumbs and eyes are dropped.
        for j in &clip.skeleton.joints {
            for bad in ["Thumb", "Index", "Eye", "Finger", "Pinky"] {
                assert!(!j.name.contains(bad), "{name}: {} kept", j.name);
            }
        }
        assert_eq!(clip.skeleton.contacts.len(), 4);
        assert_eq!(clip.motion.fps, 30.0);
    }
}

#[test]
fn units_give_human_leg_lengths() {
    // Hip to ankle along the bones, rest pose: an adult's leg is 0.7 to 1.0 m.
    for (name, clip) in fixture_clips() {
        let s = &clip.skeleton;
        let heel = s.contacts[0].joint;
        let mut len = 0.0;
        let mut j = heel;
        while let Some(p) = s.joints[j].parent {
            if p == 0 {
                break;
            }
            len += Vec3::from_array(s.joints[j].offset).length();
            j = p;
        }
        assert!((0.7..1.0).contains(&len), "{name}: leg {len} m");
    }
}

#[test]
fn round_trip_is_below_a_millimetre() {
    for (name, clip) in fixture_clips() {
        let (r, _) = roundtrip::round_trip(&clip).expect("round trip");
        println!("{name}: {} frames, mean {:.3e} m, max {:.3e} m", r.frames, r.mean_m, r.max_m);
        assert!(r.reference_is_source, "{name}: 120 fps sources decimate exactly to 30 fps");
        assert!(r.mean_m < 1e-3, "{name}: mean {}", r.mean_m);
        assert!(r.max_m < 1e-3, "{name}: max {}", r.max_m);
    }
}

#[test]
fn resampling_120_to_30_picks_every_fourth_frame() {
    let text = std::fs::read_to_string(fixtures().join("cmu_02_01_walk.bvh")).unwrap();
    let bvh = Bvh::parse(&text).unwrap();
    let profile = Profile::detect(&bvh).unwrap();
    let (skel, motion) = Skeleton::from_bvh(&bvh, profile).unwrap();
    assert_eq!(motion.fps, 120.0);
    let r = skeleton::resample(&motion, 30.0);
    assert_eq!(r.num_frames(), (motion.num_frames() - 1) / 4 + 1);
    for k in [0, 5, r.num_frames() - 1] {
        assert_eq!(r.root_pos[k], motion.root_pos[4 * k]);
        assert_eq!(r.frame_rotations(k), motion.frame_rotations(4 * k));
    }
    // A half-way sample interpolates: 120 -> 60 fps puts frame 1 at source frame 2 exactly,
    // 120 -> 80 fps puts frame 1 between source frames 1 and 2.
    let r80 = skeleton::resample(&motion, 80.0);
    let p = r80.root_pos[1];
    let expect = motion.root_pos[1].lerp(motion.root_pos[2], 0.5);
    assert!(p.distance(expect) < 1e-12);
    let g = skel.forward_kinematics(&r80, 1);
    let a = skel.forward_kinematics(&motion, 1);
    let b = skel.forward_kinematics(&motion, 2);
    for j in 0..skel.num_joints() {
        let mid = a.positions[j].lerp(b.positions[j], 0.5);
        assert!(g.positions[j].distance(mid) < 0.01, "slerped pose near the midpoint");
    }
}

#[test]
fn mirroring_twice_is_the_identity() {
    for (name, clip) in fixture_clips() {
        let s = &clip.skeleton;
        let twice = mirror(s, &mirror(s, &clip.motion));
        for (a, b) in twice.rotations.iter().zip(&clip.motion.rotations) {
            assert!(a.distance(b) < 1e-12, "{name}");
        }
        assert_eq!(twice.root_pos, clip.motion.root_pos);
        let fm = FeatureMirror::new(s);
        let (f, _) = features::encode(s, &clip.motion);
        assert_eq!(fm.apply(&fm.apply(&f)), f, "{name}: feature mirror twice");
    }
}

#[test]
fn mirrored_joints_follow_their_partners_mirrored_paths() {
    for (name, clip) in fixture_clips() {
        let s = &clip.skeleton;
        let m = mirror(s, &clip.motion);
        // The rest skeletons are only nearly symmetric (CMU offsets differ by up to ~6 mm
        // between sides), so compare within a few bone-asymmetry widths.
        let mut worst: f64 = 0.0;
        for f in (0..clip.motion.num_frames()).step_by(7) {
            let a = s.forward_kinematics(&clip.motion, f);
            let b = s.forward_kinematics(&m, f);
            for j in 0..s.num_joints() {
                let p = a.positions[s.mirror_pair[j]];
                worst = worst.max(b.positions[j].distance(Vec3::new(-p.x, p.y, p.z)));
            }
        }
        println!("{name}: worst mirrored-position mismatch {worst:.4} m");
        assert!(worst < 0.03, "{name}: {worst}");
    }
}

#[test]
fn feature_mirror_equals_encoding_the_mirrored_motion() {
    for (name, clip) in fixture_clips() {
        let s = &clip.skeleton;
        let (f, _) = features::encode(s, &clip.motion);
        let (fm, _) = features::encode(s, &mirror(s, &clip.motion));
        let via_channels = FeatureMirror::new(s).apply(&f);
        let l = features::layout(s);
        let c = l.channels();
        let mut worst = 0f32;
        let mut contact_mismatch = 0;
        for (k, (a, b)) in fm.iter().zip(&via_channels).enumerate() {
            if l.kind(k % c) == Some(tedi_core::ChannelKind::Contact) {
                contact_mismatch += (a != b) as usize;
            } else {
                worst = worst.max((a - b).abs());
            }
        }
        // Positions differ by the skeleton's small left/right asymmetry; rotations and root
        // channels must agree to float precision.
        println!("{name}: worst channel difference {worst:.2e}, contact flips {contact_mismatch}");
        assert!(worst < 0.03, "{name}: {worst}");
        // Contacts near the speed threshold may flip with the asymmetry: allow 5% of frames.
        assert!(contact_mismatch * 20 < fm.len() / c, "{name}: {contact_mismatch} contact flips");
    }
}

#[test]
fn walking_forward_moves_along_the_heading() {
    let clip = load_clip(&fixtures().join("cmu_02_01_walk.bvh")).unwrap();
    let (x, z) = roundtrip::mean_root_displacement(&clip);
    // 30 fps walking: about 1 m/s forward, little sideways.
    assert!(z * 30.0 > 0.5, "forward speed {} m/s", z * 30.0);
    assert!(x.abs() < 0.2 * z, "sideways {x} vs forward {z}");
}

#[test]
fn decoding_noisy_features_still_gives_rotations() {
    let clip = load_clip(&fixtures().join("cmu_05_06_dance.bvh")).unwrap();
    let s = &clip.skeleton;
    let (mut f, start) = features::encode(s, &clip.motion);
    for (i, v) in f.iter_mut().enumerate() {
        *v += ((i * 7919) % 13) as f32 * 0.01 - 0.06;
    }
    let m = features::decode(s, &f, 30.0, start);
    for r in &m.rotations {
        assert!((*r * r.transpose()).distance(&tedi_motion::math::Mat3::IDENTITY) < 1e-9);
    }
}

#[test]
fn normalization_rules() {
    let clip = load_clip(&fixtures().join("cmu-dance_salsa_01_first480.bvh")).unwrap();
    let s = &clip.skeleton;
    let (f, _) = features::encode(s, &clip.motion);
    let l = features::layout(s);
    let c = l.channels();
    let norm = Normalization::from_frames(l, f.chunks(c));
    // Contacts map {0,1} to {-1,+1}.
    for k in 0..l.contacts {
        assert_eq!((norm.mean[l.contact_labels() + k], norm.std[l.contact_labels() + k]), (0.5, 0.5));
    }
    // 6D channels of one joint share one deviation.
    for j in 0..l.joints {
        let b = l.rotations() + 6 * j;
        assert!(norm.std[b..b + 6].iter().all(|&v| v == norm.std[b]));
    }
    // The root's own root-space x is identically 0: floored, not divided by zero.
    assert_eq!(norm.std[l.positions()], features::std_floor(tedi_core::ChannelKind::Position) as f32);
    let mut g = f.clone();
    norm.normalize(&mut g);
    assert!(g.iter().all(|v| v.is_finite()));
    // Continuous channels come out with unit variance where not floored.
    let k = l.positions() + 3 + 1; // second joint, y
    let n = (g.len() / c) as f64;
    let var: f64 = g.chunks(c).map(|r| (r[k] as f64).powi(2)).sum::<f64>() / n;
    assert!((var - 1.0).abs() < 1e-3, "variance {var}");
    norm.denormalize(&mut g);
    for (a, b) in g.iter().zip(&f) {
        assert!((a - b).abs() < 1e-4);
    }
}

fn fixture_dataset() -> Dataset {
    let clips: Vec<PreparedClip> = fixture_clips()
        .into_iter()
        .filter(|(n, _)| n.starts_with("cmu_"))
        .map(|(name, c)| PreparedClip { name: format!("hahne/{name}"), skeleton: c.skeleton, motion: c.motion })
        .collect();
    dataset::build(clips, 0.3, 30).expect("dataset builds")
}

#[test]
fn dataset_round_trips_through_bytes_and_is_deterministic() {
    let ds = fixture_dataset();
    let bytes = ds.to_bytes();
    let back = Dataset::from_bytes(&bytes).expect("reads back");
    assert!(back == ds, "dataset differs after a byte round trip");
    assert_eq!(fixture_dataset().to_bytes(), bytes, "same input, same file");
    let (tc, tf) = ds.split_counts(Split::Train);
    let (vc, vf) = ds.split_counts(Split::Val);
    assert_eq!(tc + vc, 3);
    assert!(vc >= 1 && tc >= 1);
    assert_eq!(tf + vf, ds.data.len() / ds.header.channels);
}

#[test]
fn speed_variants_join_the_training_split_only_and_cover_the_same_path_faster() {
    let files: Vec<_> =
        dataset::find_bvh_files(&fixtures()).unwrap().into_iter().filter(|(n, _)| n.starts_with("cmu_")).collect();
    let prepared = || -> Vec<PreparedClip> {
        files
            .iter()
            .map(|(n, p)| {
                let c = load_clip(p).unwrap();
                PreparedClip { name: format!("hahne/{n}"), skeleton: c.skeleton, motion: c.motion }
            })
            .collect()
    };
    let speed = 1.25;
    let variants: Vec<SpeedVariant> = files
        .iter()
        .map(|(n, p)| {
            let c = tedi_motion::load_clip_at_speed(p, speed).unwrap();
            SpeedVariant { of: format!("hahne/{n}"), speed, skeleton: c.skeleton, motion: c.motion }
        })
        .collect();
    let plain = dataset::build(prepared(), 0.3, 30).unwrap();
    let ds = dataset::build_with_speeds(prepared(), variants, 0.3, 30).unwrap();
    // The split is the plain one: the same validation clips, frame for frame.
    let val = |d: &Dataset| -> Vec<(String, Vec<f32>)> {
        d.header
            .clips
            .iter()
            .filter(|c| c.split == Split::Val)
            .map(|c| (c.name.clone(), d.clip_features(c).to_vec()))
            .collect()
    };
    assert!(!val(&plain).is_empty());
    assert_eq!(val(&ds).iter().map(|v| &v.0).collect::<Vec<_>>(), val(&plain).iter().map(|v| &v.0).collect::<Vec<_>>());
    let (train_plain, train_aug) = (plain.split_counts(Split::Train), ds.split_counts(Split::Train));
    assert_eq!(train_aug.0, 2 * train_plain.0, "one variant per training clip");
    for v in val(&plain) {
        let name = format!("{}@1.25x", v.0);
        assert!(ds.header.skipped.iter().any(|(n, why)| *n == name && why.contains("validation")), "{name}");
    }
    // Each variant has 1/1.25 of its clip's frames, and its root travels the same path.
    let path_length = |d: &Dataset, c: &dataset::ClipEntry| {
        let m = features::decode(&d.header.skeleton, d.clip_features(c), d.header.fps, Default::default());
        m.root_pos.windows(2).map(|w| ((w[1].x - w[0].x).powi(2) + (w[1].z - w[0].z).powi(2)).sqrt()).sum::<f64>()
    };
    for c in ds.header.clips.iter().filter(|c| c.split == Split::Train && !c.name.contains('@')) {
        let v = ds.header.clips.iter().find(|v| v.name == format!("{}@1.25x", c.name)).expect("variant");
        assert_eq!(v.group, c.group);
        let want = (c.frames - 1) as f64 / speed;
        assert!(((v.frames - 1) as f64 - want).abs() <= 1.0, "{} frames against {want:.1}", v.frames);
        let (a, b) = (path_length(&ds, c), path_length(&ds, v));
        assert!(a > 0.05 && (b / a - 1.0).abs() < 0.1, "{}: path {a:.3} m, at 1.25x {b:.3} m", c.name);
    }
    assert!(tedi_motion::load_clip_at_speed(&files[0].1, 0.0).unwrap_err().to_string().contains("speed"));
}

#[test]
fn corrupted_dataset_files_are_rejected_with_reasons() {
    let bytes = fixture_dataset().to_bytes();
    let e = Dataset::from_bytes(&bytes[..bytes.len() - 1]).unwrap_err().to_string();
    assert!(e.contains("truncated"), "{e}");
    let mut flipped = bytes.clone();
    let last = flipped.len() - 10;
    flipped[last] ^= 0x10;
    let e = Dataset::from_bytes(&flipped).unwrap_err().to_string();
    assert!(e.contains("CRC"), "{e}");
    let mut magic = bytes.clone();
    magic[0] = b'X';
    assert!(Dataset::from_bytes(&magic).unwrap_err().to_string().contains("magic"));
    let mut version = bytes.clone();
    version[8] = 99;
    assert!(Dataset::from_bytes(&version).unwrap_err().to_string().contains("version 99"));
    for cut in (0..bytes.len()).step_by(997) {
        assert!(Dataset::from_bytes(&bytes[..cut]).is_err());
    }
}

#[test]
fn salsa_partners_share_a_split_group() {
    assert_eq!(dataset::group_key("salsa/03.bvh"), dataset::group_key("salsa/18.bvh"));
    assert_ne!(dataset::group_key("salsa/03.bvh"), dataset::group_key("salsa/04.bvh"));
    assert_eq!(dataset::group_key("martial/03.bvh"), "martial/03.bvh");
}

#[test]
fn filmstrip_draws_the_figure() {
    let clip = load_clip(&fixtures().join("cmu_02_01_walk.bvh")).unwrap();
    let opts = FilmstripOptions { panels: 4, panel_width: 100, panel_height: 150, ..Default::default() };
    let rows = [StripRow { skeleton: &clip.skeleton, motion: &clip.motion, contacts: None }];
    let png = filmstrip_png(&rows, &opts).unwrap();
    let img = tiny_skia::Pixmap::decode_png(&png).unwrap();
    assert_eq!((img.width(), img.height()), (400, 150));
    // Dark bone pixels exist in every panel.
    for panel in 0..4 {
        let dark = (0..150u32)
            .flat_map(|y| (panel * 100..(panel + 1) * 100).map(move |x| (x, y)))
            .filter(|&(x, y)| img.pixel(x, y).is_some_and(|p| p.red() < 100 && p.green() < 120))
            .count();
        assert!(dark > 20, "panel {panel}: {dark} dark pixels");
    }
    assert!(filmstrip_png(&[], &opts).is_err());
}

#[test]
fn truncated_fixture_errors_name_a_line() {
    let text = std::fs::read_to_string(fixtures().join("cmu_05_06_dance.bvh")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    for keep in [3, 40, 150, lines.len() - 5] {
        let cut = lines[..keep].join("\n");
        let e = Bvh::parse(&cut).unwrap_err();
        assert!(e.line > 0 && e.line <= keep, "cut at {keep}: {e}");
    }
    // A value replaced mid-file.
    let bad = text.replacen("0.000000", "0.0.0", 1);
    let e = Bvh::parse(&bad).unwrap_err();
    assert!(e.message.contains("'0.0.0'"), "{e}");
}

#[test]
fn fixtures_cover_crlf_and_lf() {
    let crlf = std::fs::read(fixtures().join("cmu_02_01_walk.bvh")).unwrap();
    let lf = std::fs::read(fixtures().join("cmu_01_01_jumps_first481.bvh")).unwrap();
    assert!(crlf.windows(2).any(|w| w == b"\r\n"), "walk fixture keeps its CRLF line ends");
    assert!(!lf.contains(&b'\r'));
}

#[test]
fn the_leading_t_pose_frame_is_dropped() {
    let clip = load_clip(&fixtures().join("cmu-dance_salsa_01_first480.bvh")).unwrap();
    let (m, n) = skeleton::drop_leading_rest_frames(&clip.motion);
    assert_eq!(n, 1, "cmu-dance clips start with one rest-pose frame");
    assert_eq!(m.num_frames(), clip.motion.num_frames() - 1);
    let walk = load_clip(&fixtures().join("cmu_02_01_walk.bvh")).unwrap();
    assert_eq!(skeleton::drop_leading_rest_frames(&walk.motion).1, 0);
}
