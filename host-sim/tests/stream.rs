//! `tedi-sim stream` end to end: outputs, limits over a long
//! simulated run, guides and trajectories, real-time pacing, watchdog and Ctrl-C.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use tedi_core::rig::Rig;
use tedi_sim::model::BlobBytes;
use tedi_sim::servo;
use tedi_sim::stream::{run, StreamOptions, FULL_BODY_RIG, UPPER_BODY_RIG};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

mod common;
use common::{quiet, rig, tmp};

#[test]
fn stream_writes_bvh_jsonl_png_and_gif() {
    let out = tmp("outputs");
    let opts = StreamOptions { gif_seconds: 2.0, pictures: true, ..quiet(out.clone(), 90) };
    let r = run(&opts, &AtomicBool::new(false)).unwrap();
    assert_eq!(r.frames, 90);
    assert_eq!(r.saturations, 0);
    let bvh = tedi_motion::bvh::Bvh::parse(&std::fs::read_to_string(out.join("stream.bvh")).unwrap()).unwrap();
    assert_eq!(bvh.num_frames, 90);
    assert!((bvh.frame_time - 1.0 / 30.0).abs() < 1e-6);
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(out.join("stream.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 90);
    for (i, l) in lines.iter().enumerate() {
        assert_eq!(l["frame"].as_u64(), Some(i as u64), "frames numbered without gaps");
        let q = l["rotations"]["head"].as_array().unwrap();
        let norm: f64 = q.iter().map(|v| v.as_f64().unwrap().powi(2)).sum();
        assert!((norm - 1.0).abs() < 1e-3, "unit quaternion");
    }
    assert!(std::fs::metadata(out.join("stream.png")).unwrap().len() > 10_000);
    // The GIF decodes: 2 s at 10 fps, and the frames differ (the figure moves).
    let mut dec = gif::DecodeOptions::new();
    dec.set_color_output(gif::ColorOutput::RGBA);
    let mut d = dec.read_info(std::fs::File::open(out.join("stream.gif")).unwrap()).unwrap();
    let mut frames = Vec::new();
    while let Some(f) = d.read_next_frame().unwrap() {
        frames.push(f.buffer.to_vec());
    }
    assert!(frames.len() >= 19, "{} GIF frames", frames.len());
    assert!(frames[0] != frames[frames.len() - 1]);
    let dark = frames[0].chunks(4).filter(|p| p[0] < 100 && p[1] < 100).count();
    assert!(dark > 200, "the figure is drawn ({dark} dark pixels)");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn ten_simulated_minutes_at_50_hz_stay_inside_every_limit() {
    let out = tmp("soak");
    // B = 4 (the embedded schedule) keeps the run short: 18,000 frames, 30,000 servo ticks.
    let opts = StreamOptions {
        servo: Some("sim".into()),
        rig: Some("full-body-16".into()),
        block: Some(4),
        ..quiet(out.clone(), 18_000)
    };
    let t0 = Instant::now();
    let r = run(&opts, &AtomicBool::new(false)).unwrap();
    let s = r.servo.unwrap();
    let (rig, _) = rig(FULL_BODY_RIG, &BlobBytes::Bundled);
    println!(
        "{} ticks in {:.1} s; limit hits {:?}; pulse clamps {:?}",
        s.ticks,
        t0.elapsed().as_secs_f64(),
        s.limit_hits,
        s.pulse_clamps
    );
    assert!(s.ticks >= 30_000, "{} ticks", s.ticks);
    assert!(s.positions_in_limits, "a servo left its soft limits");
    for (i, sv) in rig.servos.iter().enumerate() {
        let (v, a) = (sv.max_speed as f64 / 65536.0, sv.max_accel as f64 / 65536.0);
        assert!(s.max_step_deg[i] <= v + 1e-9, "{}: step {} > {v} deg/tick", sv.name, s.max_step_deg[i]);
        assert!(s.max_accel_step_deg[i] <= a + 1e-9, "{}: {} > {a} deg/tick^2", sv.name, s.max_accel_step_deg[i]);
    }
    assert!(s.pulse_clamps.iter().all(|&c| c == 0), "pulses outside their range: {:?}", s.pulse_clamps);
    // Rig-aware sampling (the default with a rig): no target reaches past a soft limit, where
    // the same stream unaware of the rig hits them about 4,300 times (`--no-rig-limits`).
    assert!(s.limit_hits.iter().all(|&c| c == 0), "limit hits with rig-aware sampling: {:?}", s.limit_hits);
    assert!(r.projected_joints > 1000, "{} joints projected", r.projected_joints);
    assert!(s.homed_at_end);
    // The CSV has one row per tick.
    let csv = std::fs::read_to_string(out.join("servos.csv")).unwrap();
    assert_eq!(csv.lines().count() as u64, s.ticks + 1);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_guide_on_the_command_line_appears_at_its_frame_number() {
    let clip = root().join("data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh");
    let at = 150usize;
    let free = run(&quiet(tmp("free"), 230), &AtomicBool::new(false)).unwrap();
    let guided_opts = StreamOptions { guides: vec![format!("{}@{at}", clip.display())], ..quiet(tmp("guided"), 230) };
    let guided = run(&guided_opts, &AtomicBool::new(false)).unwrap();
    // The guide's frames in the buffer format, as the stream quantised them.
    let blob = BlobBytes::Bundled;
    let model = blob.parse().unwrap();
    let skel = tedi_sim::model::skeleton(&model).unwrap();
    let m = tedi_motion::load_clip_on(&clip, &skel).unwrap();
    let g = tedi_sim::model::quantize_frames(&model, &tedi_motion::features::encode(&skel, &m).0);
    let c = model.dims.channels;
    // Joint positions in root space (channels 4..67), RMS over frames at..at+60.
    let dist = |frames: &[Vec<i16>]| {
        let mut s = 0f64;
        for f in 0..60 {
            for ch in 4..67 {
                s += (frames[at + f][ch] as f64 - g[f * c + ch] as f64).powi(2);
            }
        }
        (s / (60.0 * 63.0)).sqrt() / (1 << model.dims.buffer_frac_bits) as f64
    };
    let (df, dg) = (dist(&free.frames_q), dist(&guided.frames_q));
    println!("RMS to the guide over its 60 frames (normalised units): free {df:.3}, guided {dg:.3}");
    assert!(dg < 0.5 * df, "free {df}, guided {dg}");
}

#[test]
fn a_trajectory_on_the_command_line_moves_the_root_along_it() {
    let dir = tmp("traj");
    std::fs::create_dir_all(&dir).unwrap();
    // A quarter circle of radius 2 m walked in 200 frames (1.57 m/s), starting at frame 40.
    let pts: Vec<(f64, f64)> = (0..200)
        .map(|t| t as f64 / 199.0 * std::f64::consts::FRAC_PI_2)
        .map(|a| (2.0 - 2.0 * a.cos(), 2.0 * a.sin()))
        .collect();
    let text: String = pts.iter().map(|(x, z)| format!("{x},{z}\n")).collect();
    std::fs::write(dir.join("path.csv"), text).unwrap();
    let opts = StreamOptions {
        trajectory: Some(format!("{}@40", dir.join("path.csv").display())),
        ..quiet(dir.join("o"), 260)
    };
    let r = run(&opts, &AtomicBool::new(false)).unwrap();
    // The decoded root path, relative to frame 40 and rotated so the first step points the
    // way the CSV's does: its worst distance from the CSV path's shape.
    let distance_from_path = |root: &[[f64; 3]]| {
        let p = |t: usize| (root[t][0] - root[40][0], root[t][2] - root[40][2]);
        let (dx, dz) = (p(41).0, p(41).1);
        let (cx, cz) = (pts[1].0 - pts[0].0, pts[1].1 - pts[0].1);
        let rot = cz.atan2(cx) - dz.atan2(dx);
        let (s, c) = rot.sin_cos();
        let mut worst = 0f64;
        for t in 0..200 {
            let (x, z) = p(40 + t);
            let (x, z) = (c * x - s * z, s * x + c * z);
            worst = worst.max((x - (pts[t].0 - pts[0].0)).hypot(z - (pts[t].1 - pts[0].1)));
        }
        worst
    };
    let worst = distance_from_path(&r.root);
    println!("worst distance of the root from the 3.1 m trajectory: {:.3} m", worst);
    assert!(worst < 0.05, "root left the trajectory by {worst} m");
    // And the free stream, measured the same way (aligned to its own first step), does not
    // follow it: a dancing root travels too, but not along this arc.
    let free = run(&quiet(dir.join("f"), 260), &AtomicBool::new(false)).unwrap();
    let worst_free = distance_from_path(&free.root);
    println!("the free stream, measured the same way: {worst_free:.3} m");
    assert!(worst_free > 10.0 * 0.05, "free motion followed the same arc: {worst_free} m");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn realtime_pacing_holds_the_frame_rate() {
    let opts = StreamOptions { realtime: true, block: Some(4), ..quiet(tmp("rt"), 45) };
    let t0 = Instant::now();
    let r = run(&opts, &AtomicBool::new(false)).unwrap();
    let wall = t0.elapsed().as_secs_f64();
    println!("45 frames in {wall:.2} s, {} missed deadlines", r.missed_deadlines);
    assert!(wall >= 1.45, "45 frames at 30 fps take 1.5 s, took {wall}");
    assert!(wall < 4.0);
    // A pass takes about a millisecond against 133 ms per block: a deadline is missed only
    // when the machine stalls the process (two allowed for a loaded CI machine).
    assert!(r.missed_deadlines <= 2, "{} of 45 deadlines missed", r.missed_deadlines);
}

/// A stream longer than what the report keeps is written whole to its files (the BVH frame
/// by frame), while the report and the pictures keep a bounded part.
#[test]
fn a_long_stream_is_written_whole_while_memory_holds_a_bounded_part() {
    let out = tmp("long");
    let opts = StreamOptions {
        block: Some(4),
        pictures: true,
        gif_seconds: 1.0,
        report_frames: 50,
        ..quiet(out.clone(), 2400)
    };
    let r = run(&opts, &AtomicBool::new(false)).unwrap();
    assert_eq!(r.frames, 2400);
    assert_eq!((r.root.len(), r.frames_q.len()), (50, 50), "the report keeps report_frames frames");
    let bvh = tedi_motion::bvh::Bvh::parse(&std::fs::read_to_string(out.join("stream.bvh")).unwrap()).unwrap();
    assert_eq!(bvh.num_frames, 2400);
    let lines = std::fs::read_to_string(out.join("stream.jsonl")).unwrap().lines().count();
    assert_eq!(lines, 2400);
    // The BVH's root path is the report's for the frames it kept.
    for (f, root) in r.root.iter().enumerate() {
        let b = bvh.frame(f);
        assert!((0..3).all(|k| (b[k] - root[k]).abs() < 1e-5), "frame {f}: {:?} against {root:?}", &b[..3]);
    }
    assert!(out.join("stream.png").exists() && out.join("stream.gif").exists());
    let _ = std::fs::remove_dir_all(&out);
}

/// `--frames 0` streams until interrupted, then finishes every file as a finite run does.
#[test]
fn frames_zero_streams_until_interrupted() {
    let out = tmp("forever");
    let stop: &'static AtomicBool = Box::leak(Box::new(AtomicBool::new(false)));
    let opts = StreamOptions { block: Some(4), realtime: true, ..quiet(out.clone(), 0) };
    let h = std::thread::spawn(move || run(&opts, stop));
    std::thread::sleep(Duration::from_millis(1500));
    assert!(!h.is_finished(), "an endless stream ended by itself");
    stop.store(true, Ordering::Relaxed);
    let r = h.join().unwrap().unwrap();
    // Real time: about 45 frames in 1.5 s.
    assert!(r.frames > 10 && r.frames < 200, "{} frames", r.frames);
    let bvh = tedi_motion::bvh::Bvh::parse(&std::fs::read_to_string(out.join("stream.bvh")).unwrap()).unwrap();
    assert_eq!(bvh.num_frames, r.frames);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn ctrl_c_sends_the_servos_home_and_leaves_complete_files() {
    let out = tmp("ctrlc");
    let stop: &'static AtomicBool = Box::leak(Box::new(AtomicBool::new(false)));
    let opts = StreamOptions { servo: Some("sim".into()), realtime: true, block: Some(4), ..quiet(out.clone(), 3000) };
    let h = std::thread::spawn(move || run(&opts, stop));
    std::thread::sleep(Duration::from_millis(2500));
    stop.store(true, Ordering::Relaxed);
    let r = h.join().unwrap().unwrap();
    let s = r.servo.unwrap();
    assert!(r.frames > 20 && r.frames < 3000, "{} frames", r.frames);
    assert!(s.homed_at_end, "servos not home after Ctrl-C");
    let lines = std::fs::read_to_string(out.join("stream.jsonl")).unwrap().lines().count();
    assert_eq!(lines, r.frames, "JSON Lines has every frame handed out");
    let bvh = tedi_motion::bvh::Bvh::parse(&std::fs::read_to_string(out.join("stream.bvh")).unwrap()).unwrap();
    assert_eq!(bvh.num_frames, r.frames);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_stalled_producer_sends_the_servos_home_and_the_stream_recovers() {
    let out = tmp("stall");
    // Real time, the producer stalls for 1.2 s before frame 60 (the rig's watchdog is 200 ms).
    let opts = StreamOptions {
        servo: Some("sim".into()),
        realtime: true,
        block: Some(4),
        producer_stall: Some((60, Duration::from_millis(1200))),
        ..quiet(out.clone(), 150)
    };
    let r = run(&opts, &AtomicBool::new(false)).unwrap();
    let s = r.servo.unwrap();
    println!("watchdog ticks {} of {}", s.watchdog_ticks, s.ticks);
    assert_eq!(r.frames, 150, "the stream resumed after the stall");
    // 1.2 s stall - 200 ms watchdog = about 50 ticks at 50 Hz driven home.
    assert!(s.watchdog_ticks >= 35 && s.watchdog_ticks <= 65, "{} watchdog ticks", s.watchdog_ticks);
    // During the stall every servo heads home: the commanded angles' distance from home shrinks.
    let csv = std::fs::read_to_string(out.join("servos.csv")).unwrap();
    let rows: Vec<Vec<f64>> = csv.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    let (rig, _) = rig(UPPER_BODY_RIG, &BlobBytes::Bundled);
    let away = |row: &Vec<f64>| -> f64 {
        rig.servos.iter().enumerate().map(|(i, sv)| (row[1 + 2 * i] - sv.home as f64 / 65536.0).abs()).sum()
    };
    // Skip the one-second soft start (at home by construction) and the first frames after it.
    let min_away = rows[s.ticks as usize / 2 - 30..].iter().map(away).fold(f64::MAX, f64::min);
    assert!(away(&rows[60]) > 1.0, "already home before the stall");
    assert!(min_away < 0.5, "the servos never got home during the stall (closest {min_away} deg summed)");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn link_faults_are_counted_survived_and_recovered_from() {
    let out = tmp("faults");
    // Real time, 5 s: 5% random write errors, the device unplugged for sends 120..180 (1.2 s),
    // every 40th send stalls 45 ms (longer than a 20 ms tick), sends 200..206 time out after
    // 100 ms each (a device that stopped reading).
    let plan = servo::FaultPlan {
        seed: 3,
        error_rate: 0.05,
        unplugged: Some((120, 180)),
        slow: Some((40, 45)),
        timeouts: Some((200, 206, 100)),
    };
    let opts = StreamOptions {
        servo: Some("sim".into()),
        realtime: true,
        block: Some(4),
        link_faults: Some(plan),
        ..quiet(out.clone(), 150)
    };
    let r = run(&opts, &AtomicBool::new(false)).unwrap();
    let s = r.servo.unwrap();
    println!("{} ticks, {} link errors, {} reconnects", s.ticks, s.link_errors, s.reconnects);
    assert_eq!(r.frames, 150, "the stream continued through the faults");
    assert!(s.link_errors >= 66, "the unplugged window and the timeouts alone fail 66 sends: {}", s.link_errors);
    assert!(s.reconnects >= 1, "reconnected after the device returned");
    // The sim (behind the faults) kept receiving after the unplugged window and the servos
    // reached home at the end.
    let csv = std::fs::read_to_string(out.join("servos.csv")).unwrap();
    assert!(csv.lines().count() as u64 > s.ticks - s.link_errors, "sends after the window reached the device");
    assert!(s.homed_at_end);
    // Files complete and gap-free.
    let frames: Vec<u64> = std::fs::read_to_string(out.join("stream.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["frame"].as_u64().unwrap())
        .collect();
    assert_eq!(frames, (0..150).collect::<Vec<u64>>());
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn bad_rigs_and_arguments_are_named() {
    let blob = BlobBytes::Bundled;
    let model = blob.parse().unwrap();
    let err = |t: &str| Rig::parse(t.as_bytes(), &model).unwrap_err().to_string();
    let good = UPPER_BODY_RIG;
    assert!(err(&good.replacen("\"head\"", "\"skull\"", 1)).contains("joint"), "unknown joint");
    assert!(err(&good.replacen("\"axis\": \"y\"", "\"axis\": \"w\"", 1)).contains("axis"));
    assert!(err(&good.replacen("\"max_speed_dps\": 300,", "\"max_speed_dps\": 1e40,", 1)).contains("servo 0"));
    assert!(err(&good[..good.len() / 2]).contains("rig JSON"), "truncated");
    assert!(err("{\"name\": \"x\", \"servos\": []}").contains("at least one"));
    // Field errors name the servo and the field (serde-json-core alone says only "a field is
    // missing, unknown or repeated").
    assert_eq!(
        err(&good.replacen("\"watchdog_ms\"", "\"watchdog_msec\"", 1)),
        "rig: field \"watchdog_msec\" is not a rig field"
    );
    let third = good.match_indices("\"gain\"").nth(2).unwrap().0;
    let mut typo = good.to_string();
    typo.replace_range(third..third + 6, "\"gian\"");
    assert_eq!(err(&typo), "rig servo 2: field \"gian\" is not a rig field");
    assert_eq!(err(&good.replacen("\"min_us\": 600, ", "", 1)), "rig servo 0: field \"min_us\" is missing");
    assert_eq!(
        err(&good.replacen("\"axis\": \"y\",", "\"axis\": \"y\", \"axis\": \"x\",", 1)),
        "rig servo 0: field \"axis\" is repeated"
    );
    assert!(err(&good.replacen("\"watchdog_ms\": 200", "\"watchdog_ms\": 0", 1)).contains("watchdog_ms"));
    for gif_seconds in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = run(&StreamOptions { gif_seconds, ..quiet(tmp("bad"), 10) }, &AtomicBool::new(false)).unwrap_err();
        assert!(e.to_string().contains("--gif-seconds"), "{e}");
    }
    let e = run(&StreamOptions { rig: Some("upper-body".into()), ..quiet(tmp("bad"), 10) }, &AtomicBool::new(false))
        .unwrap_err();
    assert!(e.to_string().contains("--servo"), "--rig without --servo: {e}");
    let e = run(&StreamOptions { block: Some(3), ..quiet(tmp("bad"), 10) }, &AtomicBool::new(false)).unwrap_err();
    assert!(e.to_string().contains("3 frames per pass"), "{e}");
    let e = run(&StreamOptions { primer: Some("nope".into()), ..quiet(tmp("bad"), 10) }, &AtomicBool::new(false))
        .unwrap_err();
    assert!(e.to_string().contains("salsa_09"), "lists the bundled primers: {e}");
    let e = run(&StreamOptions { guides: vec!["x.bvh".into()], ..quiet(tmp("bad"), 10) }, &AtomicBool::new(false))
        .unwrap_err();
    assert!(e.to_string().contains("FILE@FRAME"), "{e}");
    let dir = tmp("long-traj");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("p.csv"), (0..50).map(|t| format!("0,{}\n", t as f64 * 0.01)).collect::<String>()).unwrap();
    let spec = format!("{}@20", dir.join("p.csv").display());
    let e = run(&StreamOptions { trajectory: Some(spec), ..quiet(dir.join("o"), 40) }, &AtomicBool::new(false))
        .unwrap_err();
    assert!(e.to_string().contains("only 40 frames"), "{e}");
    let clip = root().join("data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh");
    let e = run(
        &StreamOptions { guides: vec![format!("{}@500", clip.display())], ..quiet(dir.join("o"), 40) },
        &AtomicBool::new(false),
    )
    .unwrap_err();
    assert!(e.to_string().contains("only 40 frames"), "{e}");
    // A guide from another skeleton (Hahne's 25 joints) is refused by the loader.
    let hahne = root().join("data/fixtures/cmu/cmu_02_01_walk.bvh");
    let e = run(
        &StreamOptions { guides: vec![format!("{}@5", hahne.display())], ..quiet(dir.join("o"), 40) },
        &AtomicBool::new(false),
    )
    .unwrap_err();
    println!("guide from another skeleton: {e:#}");
    assert!(format!("{e:#}").contains("guide"), "{e:#}");
    let _ = std::fs::remove_dir_all(&dir);
    assert!(servo::parse_link("maestro").unwrap_err().to_string().contains("device path"));
    assert!(servo::parse_link("pca9685:/dev/i2c-1@0x99").is_err());
    assert!(servo::parse_link("telnet:x").unwrap_err().to_string().contains("unknown servo link"));
}

#[test]
fn short_soak_is_deterministic_bounded_and_alive() {
    // In a separate process (this test binary runs tests in parallel, so its own memory
    // figures would mix with theirs): the CLI's soak at its default seed.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tedi-sim"))
        .args(["soak", "--frames", "3000", "--block", "4", "--seed", "1"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    println!("{text}");
    let field = |key: &str| -> String {
        let i = text.find(key).unwrap_or_else(|| panic!("no '{key}' in {text}")) + key.len();
        text[i..].split([' ', ',', ';', '\n']).find(|t| !t.is_empty()).unwrap().to_string()
    };
    let (rss_tenth, rss_end): (u64, u64) =
        (field("resident memory ").parse().unwrap(), field("KiB after a tenth, ").parse().unwrap());
    assert!(rss_end <= rss_tenth + 256, "memory grew from {rss_tenth} to {rss_end} KiB");
    assert!(text.contains("in the sampler 0"), "sampler saturations");
    // The same run in this process gives the same frames (hash), another seed others.
    let a = tedi_sim::soak::run(None, 3000, 4, 1, false).unwrap();
    assert_eq!(format!("{:016x}", a.hash), field("frame hash "), "same seed, same frames, across processes");
    assert_ne!(a.hash, tedi_sim::soak::run(None, 300, 4, 6, false).unwrap().hash);
    assert_eq!(a.layer_saturations.iter().sum::<u32>() + a.sampler_saturations, 0, "{a:?}");
    assert!(a.worst_orthonormality < 1e-3, "{}", a.worst_orthonormality);
    assert!(a.root_height.0 > 0.2 && a.root_height.1 < 1.5, "{:?}", a.root_height);
    // Alive: the running variance over the run against the validation data's mean
    // (`data.mean_running_variance` of models/default/eval/report.json); a stream that
    // settles into a stance falls far below a quarter of it. No clamp on seed 1 is a property
    // of this blob (BENCHMARKS.md's million-frame soak gives the rate), so a quantiser change
    // that loses headroom shows here.
    assert!(a.variance_mean > 0.25 * data_variance(), "collapse: {a:?}");
}

/// The committed blob's streams, hashed frame by frame, are the ones BENCHMARKS.md gives: a
/// kernel or core change that alters a bit of the stream fails here (a new blob comes with
/// its new hashes, written there and here).
#[test]
fn the_committed_blobs_streams_hash_as_documented() {
    let benchmarks = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../BENCHMARKS.md")).unwrap();
    for (frames, block, want) in [(2000, 4, "4b29ff44ed7e599e"), (400, 1, "c5ad8a5ef4539604")] {
        let r = tedi_sim::soak::run(None, frames, block, 1, false).unwrap();
        assert_eq!(format!("{:016x}", r.hash), want, "{frames} frames at B = {block}, seed 1");
        assert!(benchmarks.contains(&format!("`{want}`")), "BENCHMARKS.md does not give {want}");
    }
}

#[test]
fn soak_json_is_the_text_report_as_one_object() {
    let soak = |json: bool| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_tedi-sim"));
        cmd.args(["soak", "--frames", "600", "--block", "4", "--seed", "2"]);
        if json {
            cmd.arg("--json");
        }
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).unwrap()
    };
    let (text, json) = (soak(false), soak(true));
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap_or_else(|e| panic!("{e}: {json}"));
    let r = tedi_sim::soak::run(None, 600, 4, 2, false).unwrap();
    assert_eq!(v["frames"], 600);
    assert_eq!((v["block"].as_u64(), v["seed"].as_u64()), (Some(4), Some(2)));
    let hash = v["hash"].as_str().unwrap();
    assert_eq!(hash, format!("{:016x}", r.hash));
    assert!(text.contains(&format!("frame hash {hash}")), "{text}");
    assert_eq!(v["variance_lowest_block_m2"].as_f64(), Some(r.variance_lowest_block));
    let layers: Vec<u64> = v["layer_saturations"].as_array().unwrap().iter().filter_map(|x| x.as_u64()).collect();
    assert_eq!(layers, r.layer_saturations.iter().map(|&x| x as u64).collect::<Vec<_>>());
    assert_eq!(v["sampler_saturations"].as_u64(), Some(r.sampler_saturations as u64));
}

#[test]
fn soak_reads_a_blob_file_like_the_bundled_model_and_names_a_missing_one() {
    let blob = root().join("models/default/model.tedi");
    let (file, bundled) = (
        tedi_sim::soak::run(Some(&blob), 200, 4, 3, false).unwrap(),
        tedi_sim::soak::run(None, 200, 4, 3, false).unwrap(),
    );
    assert_eq!(file.hash, bundled.hash, "the committed file is the bundled blob");
    let missing = root().join("models/default/no-such.tedi");
    let err = tedi_sim::soak::run(Some(&missing), 200, 4, 3, false).unwrap_err();
    assert!(format!("{err:#}").contains("no-such.tedi"), "{err:#}");
}

#[test]
fn the_integer_stream_with_one_frame_per_pass_stays_alive() {
    // Before bias correction in the quantiser, this stream (the main job's default: B = 1,
    // seed 1, first primer) settled into a stance within 1,500 frames: its lowest 500-frame
    // block fell to 3% of the data's running variance, where the float model keeps 64%.
    // Rounding the int8 weights shifted some output channels by up to 0.05 (normalised) per
    // pass, and 56 passes per frame accumulate it.
    let a = tedi_sim::soak::run(None, 1500, 1, 1, false).unwrap();
    println!("{a:?}");
    assert!(a.variance_lowest_block > 0.3 * data_variance(), "the B = 1 stream went calm: {a:?}");
}

#[test]
fn root_locking_moves_only_the_root_and_plants_the_feet() {
    let jsonl = |out: &Path| -> Vec<serde_json::Value> {
        std::fs::read_to_string(out.join("stream.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let (a, b) = (tmp("locked"), tmp("unlocked"));
    let locked = run(&quiet(a.clone(), 300), &AtomicBool::new(false)).unwrap();
    let free = run(&StreamOptions { root_lock: false, ..quiet(b.clone(), 300) }, &AtomicBool::new(false)).unwrap();
    assert_eq!(locked.frames_q, free.frames_q, "the network's frames do not depend on locking");
    let (la, lb) = (jsonl(&a), jsonl(&b));
    assert!(la.iter().zip(&lb).all(|(x, y)| x["rotations"] == y["rotations"] && x["contacts"] == y["contacts"]));
    assert_ne!(la.last().unwrap()["root"], lb.last().unwrap()["root"], "the root moved");
    // Mean horizontal slide of planted contact points, from the written BVH.
    let model = BlobBytes::Bundled.parse().unwrap();
    let skel = tedi_sim::model::skeleton(&model).unwrap();
    let slide = |out: &Path, rows: &[serde_json::Value]| {
        let m = tedi_motion::load_clip_on(&out.join("stream.bvh"), &skel).unwrap();
        let pts: Vec<_> =
            (0..m.num_frames()).map(|t| skel.contact_positions(&skel.forward_kinematics(&m, t))).collect();
        let planted = |t: usize, k: usize| rows[t]["contacts"][k].as_bool().unwrap();
        let (mut s, mut n) = (0.0, 0);
        for t in 1..pts.len() {
            for k in 0..pts[t].len() {
                if planted(t, k) && planted(t - 1, k) {
                    let d = pts[t][k] - pts[t - 1][k];
                    s += (d.x * d.x + d.z * d.z).sqrt() * 30.0;
                    n += 1;
                }
            }
        }
        s / n.max(1) as f64
    };
    let (sa, sb) = (slide(&a, &la), slide(&b, &lb));
    println!("planted-point slide: {sb:.3} m/s free, {sa:.3} m/s locked");
    assert!(sa < 0.7 * sb, "locking plants the feet: {sa} vs {sb}");
    let _ = (std::fs::remove_dir_all(&a), std::fs::remove_dir_all(&b));
}

/// `tedi-sim soak ... | head` with the reader gone before the report: status 0, no panic.
#[test]
fn a_closed_stdout_ends_the_simulator_quietly() {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tedi-sim"))
        .args(["soak", "--frames", "8", "--block", "4"])
        .stdout(writer)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "status {:?}, stderr: {stderr}", out.status);
    assert!(!stderr.contains("panicked"), "stderr: {stderr}");
}

/// The validation data's mean running variance (m^2), as the default model's evaluation
/// measured it: the reference a stream must stay alive against.
fn data_variance() -> f64 {
    let text = std::fs::read_to_string(root().join("models/default/eval/report.json")).unwrap();
    let report: serde_json::Value = serde_json::from_str(&text).unwrap();
    let v = report["data"]["mean_running_variance"].as_f64().expect("data.mean_running_variance");
    assert!(v > 1e-4 && v < 1e-1, "a plausible variance: {v}");
    v
}

/// `systemctl stop` sends SIGTERM, a dropped ssh session SIGHUP: both end the stream as Ctrl-C
/// does (servos home, files complete) and the exit status says it was interrupted.
#[test]
fn sigterm_and_sighup_send_the_servos_home_and_finish_the_files() {
    for signal in ["TERM", "HUP"] {
        let out = tmp(&format!("signal-{signal}"));
        let child = std::process::Command::new(env!("CARGO_BIN_EXE_tedi-sim"))
            .args(["stream", "--frames", "3000", "--servo", "sim", "--realtime", "--block", "4"])
            .arg(&out)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(2500));
        let killed = std::process::Command::new("kill").arg(format!("-{signal}")).arg(child.id().to_string()).status();
        assert!(killed.unwrap().success());
        let r = child.wait_with_output().unwrap();
        let stdout = String::from_utf8_lossy(&r.stdout);
        assert_eq!(r.status.code(), Some(130), "SIG{signal}: {stdout}\n{}", String::from_utf8_lossy(&r.stderr));
        assert!(stdout.contains("interrupted by a signal"), "{stdout}");
        assert!(stdout.contains("homed at end: true"), "{stdout}");
        let frames = std::fs::read_to_string(out.join("stream.jsonl")).unwrap().lines().count();
        assert!(frames > 20 && frames < 3000, "{frames} frames");
        let bvh = tedi_motion::bvh::Bvh::parse(&std::fs::read_to_string(out.join("stream.bvh")).unwrap()).unwrap();
        assert_eq!(bvh.num_frames, frames, "SIG{signal}: the BVH has every frame");
        assert!(out.join("stream.png").exists() && out.join("servos.csv").exists());
        let _ = std::fs::remove_dir_all(&out);
    }
}

/// Files are written into a staging folder and moved into OUT only when the run succeeds: each
/// early failure, and a run that produces no frame, leaves the previous run's files as they
/// were and no staging folder behind.
#[test]
fn a_failed_run_leaves_the_output_folder_as_it_was() {
    let out = tmp("atomic");
    let first =
        run(&StreamOptions { servo: Some("sim".into()), ..quiet(out.clone(), 12) }, &AtomicBool::new(false)).unwrap();
    assert!(first.files.iter().all(|f| f.parent() == Some(out.as_path()) && f.exists()), "{:?}", first.files);
    let snapshot = || {
        let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().path())
            .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap_or_default()))
            .collect();
        v.sort();
        v
    };
    let before = snapshot();
    assert!(before.iter().any(|(n, b)| n == "stream.jsonl" && b.len() > 100));
    assert!(before.iter().any(|(n, _)| n == "servos.csv"));
    let failing = [
        StreamOptions { servo: Some("maestro:/nonexistent/tty".into()), ..quiet(out.clone(), 12) },
        StreamOptions { primer: Some("no-such-primer".into()), ..quiet(out.clone(), 12) },
        StreamOptions { gif_seconds: f64::NAN, ..quiet(out.clone(), 12) },
        StreamOptions { block: Some(3), ..quiet(out.clone(), 12) },
    ];
    for opts in failing {
        let e = run(&opts, &AtomicBool::new(false)).unwrap_err();
        assert_eq!(snapshot(), before, "after the failure {e:#}");
    }
    // Interrupted before its first frame: an interrupted run (no error) that writes nothing,
    // the folder untouched.
    let r = run(&quiet(out.clone(), 12), &AtomicBool::new(true)).unwrap();
    assert_eq!((r.frames, r.files.len()), (0, 0));
    assert_eq!(snapshot(), before);
    // A later successful run replaces the files.
    let again = run(&StreamOptions { seed: 9, ..quiet(out.clone(), 12) }, &AtomicBool::new(false)).unwrap();
    assert_eq!(again.frames, 12);
    assert_ne!(
        std::fs::read(out.join("stream.jsonl")).unwrap(),
        before.iter().find(|(n, _)| n == "stream.jsonl").unwrap().1
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn rig_tools_list_the_joints_and_count_a_rigs_limit_hits() {
    let j = tedi_sim::rigtool::joints(None).unwrap();
    assert!(j.starts_with("21 joints") && j.contains("  4  head         parent neck"), "{j}");
    let wide = tedi_sim::rigtool::check(Some("upper-body"), None, 300).unwrap();
    assert!(wide.contains("12 servos at 50 Hz") && wide.contains("r_elbow"), "{wide}");
    // The same rig with the left shoulder's swing limited to +-5 degrees hits that limit more.
    let dir = tmp("rig-check");
    std::fs::create_dir_all(&dir).unwrap();
    let narrow = UPPER_BODY_RIG.replacen("\"min_deg\": -80, \"max_deg\": 80", "\"min_deg\": -5, \"max_deg\": 5", 1);
    assert_ne!(narrow, UPPER_BODY_RIG);
    let path = dir.join("narrow.json");
    std::fs::write(&path, narrow).unwrap();
    let tight = tedi_sim::rigtool::check(Some(path.to_str().unwrap()), None, 300).unwrap();
    let hits = |report: &str| -> u32 {
        let line = report.lines().find(|l| l.contains("l_shoulder_swing")).unwrap();
        line.split_whitespace().rev().nth(2).unwrap().parse().unwrap()
    };
    let aware = |report: &str| -> u32 {
        let line = report.lines().find(|l| l.contains("l_shoulder_swing")).unwrap();
        line.split_whitespace().next_back().unwrap().parse().unwrap()
    };
    assert!(hits(&tight) > hits(&wide) + 50, "{wide}\n{tight}");
    // Rig-aware sampling keeps even the narrow swing inside its limits.
    assert_eq!(aware(&tight), 0, "{tight}");
    assert!(tight.contains("rig-aware sampling (`tedi-sim stream`'s default with a rig): 0 limit hits"), "{tight}");
    assert!(tedi_sim::rigtool::check(Some("no-such-rig.json"), None, 30).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

/// An endless stream's resident memory stays flat once its bounded stores are full: from
/// frame 2,500 (the filmstrip store holds its most) to frame 6,000 it grows by less than
/// 300 bytes a frame, where keeping the motion, its contacts and the report's frames grew by
/// about 2.2 KB a frame. Linux (`/proc`) only.
#[cfg(target_os = "linux")]
#[test]
fn an_endless_stream_holds_its_memory_flat() {
    let out = tmp("rss");
    std::fs::create_dir_all(&out).unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_tedi-sim"))
        .args(["stream", out.to_str().unwrap(), "--frames", "0", "--block", "4"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let jsonl = out.join(format!(".tedi-sim-partial-{}", child.id())).join("stream.jsonl");
    let frames = || std::fs::read(&jsonl).map(|b| b.iter().filter(|&&c| c == b'\n').count()).unwrap_or(0);
    let rss_kib = || {
        let status = std::fs::read_to_string(format!("/proc/{}/status", child.id())).unwrap();
        let line = status.lines().find(|l| l.starts_with("VmRSS:")).unwrap().to_string();
        line.split_whitespace().nth(1).unwrap().parse::<i64>().unwrap()
    };
    let wait_for = |n: usize| {
        let t0 = Instant::now();
        while frames() < n {
            assert!(t0.elapsed() < Duration::from_secs(300), "the stream stopped before frame {n}");
            std::thread::sleep(Duration::from_millis(50));
        }
        (frames(), rss_kib())
    };
    let (f1, r1) = wait_for(2_500);
    let (f2, r2) = wait_for(6_000);
    let per_frame = (r2 - r1) as f64 * 1024.0 / (f2 - f1) as f64;
    println!("resident {r1} KiB at frame {f1}, {r2} KiB at frame {f2}: {per_frame:.0} bytes a frame");
    let _ = std::process::Command::new("kill").arg("-TERM").arg(child.id().to_string()).status();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "an interrupted stream exits with 130");
    assert!(per_frame < 300.0, "memory grows by {per_frame:.0} bytes a frame");
    let bvh = tedi_motion::bvh::Bvh::parse(&std::fs::read_to_string(out.join("stream.bvh")).unwrap()).unwrap();
    assert!(bvh.num_frames >= f2);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn the_status_line_counts_the_servo_loop() {
    let out = tmp("status");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_tedi-sim"))
        // The model unaware of the rig, so that there are limit hits to count.
        .args([
            "stream",
            out.to_str().unwrap(),
            "--frames",
            "600",
            "--servo",
            "sim",
            "--rig",
            "full-body-16",
            "--no-rig-limits",
        ])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let err = String::from_utf8_lossy(&run.stderr);
    let stdout = String::from_utf8_lossy(&run.stdout);
    // Every tenth: frames, rate, saturations, and the servo loop's ticks, limit hits, watchdog
    // ticks and link errors so far.
    let lines: Vec<&str> = err.lines().filter(|l| l.contains(" / 600 frames")).collect();
    assert_eq!(lines.len(), 10, "{err}");
    let field = |l: &str, name: &str| -> u64 {
        let before = l.split(&format!(" {name}")).next().unwrap();
        before.rsplit(' ').next().unwrap().parse().unwrap_or_else(|_| panic!("no count before '{name}' in {l}"))
    };
    let ticks: Vec<u64> = lines.iter().map(|l| field(l, "ticks,")).collect();
    assert!(ticks.windows(2).all(|w| w[1] > w[0]), "ticks do not grow: {ticks:?}");
    let hits: Vec<u64> = lines.iter().map(|l| field(l, "limit hits")).collect();
    assert!(hits.windows(2).all(|w| w[1] >= w[0]), "{hits:?}");
    for l in &lines {
        assert_eq!(field(l, "link errors"), 0, "{l}");
        assert!(l.contains("watchdog ticks"), "{l}");
    }
    // The last status line's limit hits are at most the summary's (which adds the homing).
    let total: u64 = stdout
        .lines()
        .find(|l| l.contains("limit hits ["))
        .and_then(|l| l.split("limit hits [").nth(1))
        .and_then(|r| r.split(']').next())
        .map(|v| v.split(", ").map(|x| x.parse::<u64>().unwrap()).sum())
        .expect("the summary's limit hits");
    assert!(*hits.last().unwrap() <= total && total > 0, "status {hits:?}, summary {total}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn max_file_frames_rotates_complete_segments_into_the_output_folder() {
    let out = tmp("rotate");
    let opts = StreamOptions { max_file_frames: Some(100), ..quiet(out.clone(), 250) };
    let r = run(&opts, &AtomicBool::new(false)).unwrap();
    assert!(!out.join("stream.bvh").exists() && !out.join("stream.jsonl").exists());
    let mut frames = Vec::new();
    for (i, n) in [100, 100, 50].into_iter().enumerate() {
        let bvh = out.join(format!("stream-{i:06}.bvh"));
        let jsonl = out.join(format!("stream-{i:06}.jsonl"));
        assert!(r.files.contains(&bvh) && r.files.contains(&jsonl), "{:?}", r.files);
        let parsed = tedi_motion::bvh::Bvh::parse(&std::fs::read_to_string(&bvh).unwrap()).unwrap();
        assert_eq!(parsed.num_frames, n, "{}", bvh.display());
        let text = std::fs::read_to_string(&jsonl).unwrap();
        assert_eq!(text.lines().count(), n);
        for l in text.lines() {
            frames.push(serde_json::from_str::<serde_json::Value>(l).unwrap()["frame"].as_u64().unwrap());
        }
    }
    assert!(!out.join("stream-000003.bvh").exists());
    assert_eq!(frames, (0..250).collect::<Vec<u64>>(), "segments lose or repeat frames");
    let _ = std::fs::remove_dir_all(&out);
}
