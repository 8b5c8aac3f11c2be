//! Live commands end to end (`tedi-sim stream --commands`): each command's effect on the
//! stream and the servos, refusals, and the three ways in (a timed script, stdin, TCP).

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};
use tedi_core::decode::Decoder;
use tedi_core::live::RAMP_FRAMES;
use tedi_core::rig::{twist_deg, Axis, DEGREE};
use tedi_sim::model::BlobBytes;
use tedi_sim::stream::{run, StreamOptions, StreamReport};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tedi-sim-cmd-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Streams `frames` frames at B = 4 on virtual `full-body-16` servos with `script`.
fn with_script(name: &str, script: &str, frames: usize) -> (StreamReport, PathBuf) {
    let dir = tmp(name);
    let path = dir.join("script.jsonl");
    std::fs::write(&path, script).unwrap();
    let opts = StreamOptions {
        out: dir.join("out"),
        frames,
        block: Some(4),
        rig: Some("full-body-16".into()),
        servo: Some("sim".into()),
        commands: Some(path.to_str().unwrap().into()),
        progress: false,
        pictures: false,
        ..Default::default()
    };
    (run(&opts, &AtomicBool::new(false)).unwrap(), dir)
}

/// An answer's integer field.
fn field(answer: &str, name: &str) -> u64 {
    let v: serde_json::Value = serde_json::from_str(answer).unwrap_or_else(|e| panic!("{answer}: {e}"));
    v[name].as_u64().unwrap_or_else(|| panic!("no {name} in {answer}"))
}

/// Twist (degrees) of joint `joint` about `axis` in every reported frame.
fn twists(r: &StreamReport, joint: &str, axis: Axis) -> Vec<f64> {
    let blob = BlobBytes::Bundled;
    let model = blob.parse().unwrap();
    let j = model.joints.iter().position(|m| m.name() == joint).unwrap();
    let mut dec = Decoder::new();
    r.frames_q.iter().map(|f| twist_deg(&dec.decode(&model, f).rotations[j], axis) as f64 / DEGREE as f64).collect()
}

#[test]
fn look_turns_the_head_at_once_holds_and_lets_go_without_a_snap() {
    // At B = 4, where a guide reaches frames 20-23 ahead only: the attention overlay turns the
    // head from the next frame (`tedi_core::attention`).
    let script = r#"
{"frame": 30, "cmd": "look", "yaw": 40, "pitch": -10, "hold": 60}
{"frame": 31, "cmd": "look", "yaw": 20, "at": 2}
"#;
    let (r, dir) = with_script("look", script, 240);
    assert_eq!(r.answers.len(), 2, "{:?}", r.answers);
    let from = field(&r.answers[0], "from") as usize;
    let until = field(&r.answers[0], "until") as usize;
    assert_eq!(until - from, 60);
    assert!(r.answers[0].contains("\"yaw\":40.0,\"pitch\":-10.0}"), "{}", r.answers[0]);
    // A guide inside the protected blocks is refused whole, with the earliest frame.
    assert!(r.answers[1].contains("protected blocks") && field(&r.answers[1], "earliest") > 33, "{}", r.answers[1]);
    let yaw = twists(&r, "head", Axis::Y);
    // The first frame a tenth of the way to 40 degrees, and the first within 1 degree.
    let start_err = (yaw[29] - 40.0).abs();
    let moves = (30..240).find(|&f| (yaw[f] - 40.0).abs() < 0.9 * start_err).unwrap();
    let reached = (30..240).find(|&f| (yaw[f] - 40.0).abs() < 1.0).unwrap();
    println!("look at frame 30: guide from {from}, moves at {moves}, within 1 degree at {reached}, held to {until}");
    assert!(from >= 50, "B = 4: the guide is {} frames ahead", from - 30);
    assert!(moves <= 32, "the head starts turning at {moves}");
    assert!(reached <= 45, "within 1 degree at {reached}");
    for (f, y) in yaw.iter().enumerate().take(until).skip(reached + 3) {
        assert!((y - 40.0).abs() < 0.5, "frame {f}: yaw {y}");
    }
    // Let go: by the release's end the head is the model's again, not held at 40.
    let after = &yaw[until + RAMP_FRAMES as usize + 10..];
    assert!(after.iter().any(|y| (y - 40.0).abs() > 5.0), "still at 40 after the release");
    // From the command through the hand-over to the guide and the release: no step beyond the
    // head servo's 300 deg/s (10 degrees a frame). The turn itself peaks near 7.4 degrees a
    // frame; late in the release the largest steps are the stream's own head motion, which the
    // head goes back to (8.4 here).
    let worst = yaw[29..until + RAMP_FRAMES as usize + 10].windows(2).map(|w| (w[1] - w[0]).abs()).fold(0.0, f64::max);
    println!("largest step {worst:.2} degrees a frame");
    assert!(worst < 10.0, "a step of {worst} degrees a frame");
    // The turn itself, command to hand-over: within its own peak speed.
    let turn = yaw[29..from + 10].windows(2).map(|w| (w[1] - w[0]).abs()).fold(0.0, f64::max);
    assert!(turn < 8.0, "a step of {turn} degrees a frame while turning");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_look_past_the_rigs_limits_is_reached_as_far_as_they_allow_and_the_answer_says_so() {
    // full-body-16's head_pan: -60..60 degrees.
    let (r, dir) = with_script("look-limit", "{\"frame\": 20, \"cmd\": \"look\", \"yaw\": 90, \"hold\": 60}\n", 120);
    assert!(r.answers[0].contains("\"limited\":true"), "{}", r.answers[0]);
    let v: serde_json::Value = serde_json::from_str(&r.answers[0]).unwrap();
    let reached = v["yaw"].as_f64().unwrap();
    assert!((59.0..60.0).contains(&reached), "{reached}");
    let yaw = twists(&r, "head", Axis::Y);
    assert!(yaw.iter().all(|y| *y <= 60.0), "beyond the limit: {:?}", yaw.iter().cloned().fold(f64::MIN, f64::max));
    assert!(yaw[50..80].iter().all(|y| (y - reached).abs() < 1.0), "{:?}", &yaw[50..80]);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn track_follows_a_moving_point_and_gaze_aims_at_one() {
    // A point 20 m away sweeping from -45 to 45 degrees at 60 deg/s, a line a frame.
    let sweep: String = (0..46)
        .map(|k| {
            let d = (-45.0f64 + 2.0 * k as f64).to_radians();
            format!(
                "{{\"frame\": {}, \"cmd\": \"track\", \"x\": {:.4}, \"y\": 1.6, \"z\": {:.4}}}\n",
                40 + k,
                20.0 * d.sin(),
                20.0 * d.cos()
            )
        })
        .collect();
    let (r, dir) = with_script("track", &sweep, 130);
    let yaw = twists(&r, "head", Axis::Y);
    let targets: Vec<f64> = r
        .answers
        .iter()
        .map(|a| serde_json::from_str::<serde_json::Value>(a).unwrap()["yaw"].as_f64().unwrap())
        .collect();
    // The lag over the last second, in frames (the target moves 2 degrees a frame).
    let lag: f64 = (15..46).map(|k| (targets[k] - yaw[40 + k]) / 2.0).sum::<f64>() / 31.0;
    println!("track lags {lag:.2} frames");
    assert!(lag > 0.0 && lag <= 6.0, "lag {lag} frames");
    // Let go a second after the last point: back to the stream's own motion.
    assert!(yaw[120..].iter().any(|y| (y - 45.0).abs() > 5.0));
    // A point to the figure's left (+x) at head height turns the head left (positive yaw).
    let (g, dir2) = with_script("gaze", "{\"frame\": 10, \"cmd\": \"gaze\", \"x\": 2, \"y\": 1.55, \"z\": 2}\n", 60);
    let v: serde_json::Value = serde_json::from_str(&g.answers[0]).unwrap();
    let aim = v["yaw"].as_f64().unwrap();
    assert!((40.0..50.0).contains(&aim), "{aim}");
    assert!(v["pitch"].as_f64().unwrap().abs() < 5.0, "{v}");
    let yaw = twists(&g, "head", Axis::Y);
    assert!((yaw[30] - aim).abs() < 1.0, "{} against {aim}", yaw[30]);
    let _ = std::fs::remove_dir_all(dir);
    let _ = std::fs::remove_dir_all(dir2);
}

#[test]
fn a_joints_guide_imposes_its_rotations() {
    let script = r#"{"frame": 20, "cmd": "guide", "joints": [{"joint": "rForeArm", "y": 70}, {"joint": "lForeArm", "y": -70}], "hold": 40}"#;
    let (r, dir) = with_script("joints", script, 150);
    let from = field(&r.answers[0], "from") as usize;
    let (right, left) = (twists(&r, "rForeArm", Axis::Y), twists(&r, "lForeArm", Axis::Y));
    for f in from + RAMP_FRAMES as usize..from + 40 {
        assert!((right[f] - 70.0).abs() < 0.5 && (left[f] + 70.0).abs() < 0.5, "frame {f}: {} {}", right[f], left[f]);
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn home_homes_the_servos_within_their_limits_and_resume_streams_again() {
    let script = "{\"frame\": 60, \"cmd\": \"home\"}\n{\"frame\": 240, \"cmd\": \"resume\"}\n";
    let (r, dir) = with_script("home", script, 420);
    assert!(r.answers[0].contains("\"ok\":\"home\"") && r.answers[1].contains("\"ok\":\"resume\""), "{:?}", r.answers);
    let s = r.servo.as_ref().unwrap();
    assert!(s.positions_in_limits, "a servo left its limits while homing");
    let csv = std::fs::read_to_string(dir.join("out/servos.csv")).unwrap();
    let rows: Vec<Vec<f64>> = csv.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    // 50 Hz ticks, frame f at tick f * 5 / 3 (the soft start's second holds the first 30).
    let tick = |f: usize| f * 5 / 3;
    let reached = |row: &Vec<f64>| row.iter().skip(2).step_by(2).copied().collect::<Vec<f64>>();
    // Home is 0 degrees for every servo of full-body-16; within 2 s every servo is there.
    // The resampler reads two frames ahead: the resume's frame shows three frames early.
    for t in tick(60) + 100..tick(237) {
        assert!(reached(&rows[t]).iter().all(|v| v.abs() < 1e-9), "tick {t}: {:?}", reached(&rows[t]));
    }
    // Streaming again: the servos move away from home.
    let later: Vec<f64> = (tick(300)..tick(410)).map(|t| reached(&rows[t]).iter().map(|v| v.abs()).sum()).collect();
    assert!(later.iter().any(|&v| v > 10.0), "still at home after resume");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn rest_streams_into_a_calm_pose_then_holds() {
    let (r, dir) =
        with_script("rest", "{\"frame\": 40, \"cmd\": \"rest\"}\n{\"frame\": 150, \"cmd\": \"status\"}\n", 200);
    let until = field(&r.answers[0], "until") as usize;
    assert!(r.answers[1].contains("\"mode\":\"held\""), "{}", r.answers[1]);
    // Held: every frame from the end of the rest guide on is the same.
    let held = &r.frames_q[until];
    assert!(r.frames_q[until..].iter().all(|f| f == held), "frames change while held");
    assert_ne!(&r.frames_q[until - 20], held, "the stream did not move before holding");
    // Standing still: the root does not drift while held.
    let a = r.root[until];
    let b = r.root[199];
    assert!((a[0] - b[0]).abs() < 1e-6 && (a[2] - b[2]).abs() < 1e-6, "root drifted from {a:?} to {b:?}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_path_moves_the_root_along_its_points() {
    let script = "{\"frame\": 30, \"cmd\": \"path\", \"points\": [[0, 1.5], [1.5, 2.5]], \"speed\": 1.0}\n";
    let (r, dir) = with_script("path", script, 300);
    let from = field(&r.answers[0], "from") as usize;
    let until = field(&r.answers[0], "until") as usize;
    let blob = BlobBytes::Bundled;
    let model = blob.parse().unwrap();
    // The heading at the frame before the path, from the decoder.
    let mut dec = Decoder::new();
    let poses: Vec<_> = r.frames_q.iter().map(|f| dec.decode(&model, f)).collect();
    let h = poses[from - 1].heading as f64 / 4294967296.0 * std::f64::consts::TAU;
    let p0 = poses[from - 1].root.map(|v| v.to_num::<f64>());
    let p1 = poses[until - 1].root.map(|v| v.to_num::<f64>());
    // The last point in the world: the figure's frame rotated by its heading.
    let (x, z) = (1.5, 2.5);
    let want = (h.cos() * x + h.sin() * z, -h.sin() * x + h.cos() * z);
    let got = (p1[0] - p0[0], p1[2] - p0[2]);
    println!("path: {:.3}, {:.3} m, wanted {:.3}, {:.3} m", got.0, got.1, want.0, want.1);
    assert!((got.0 - want.0).hypot(got.1 - want.1) < 0.05, "ended {got:?}, wanted {want:?}");
    // 1.5 + 1.80 m at 1 m/s: about 99 frames.
    assert!((until - from).abs_diff(100) <= 2, "{} frames", until - from);
    let _ = std::fs::remove_dir_all(dir);
}

/// Root locking (on by default) and a live path work together: the path's frames keep the
/// path's steps exactly (the lock only carries its offset through them), the frames around it
/// are locked to planted feet.
#[test]
fn root_locking_carries_a_live_paths_frames_and_locks_the_rest() {
    let script = "{\"frame\": 60, \"cmd\": \"path\", \"points\": [[0, 1.0]], \"speed\": 0.8}\n";
    let (r, dir) = with_script("path-lock", script, 240);
    let (from, until) = (field(&r.answers[0], "from") as usize, field(&r.answers[0], "until") as usize);
    let model = BlobBytes::Bundled.parse().unwrap();
    let mut dec = Decoder::new();
    let net: Vec<[f64; 3]> = r.frames_q.iter().map(|f| dec.decode(&model, f).root.map(|v| v.to_num::<f64>())).collect();
    assert_eq!(r.root.len(), net.len());
    let step = |p: &[[f64; 3]], t: usize| [p[t][0] - p[t - 1][0], p[t][2] - p[t - 1][2]];
    let differs = |t: usize| {
        let (a, b) = (step(&r.root, t), step(&net, t));
        (a[0] - b[0]).hypot(a[1] - b[1])
    };
    let inside = (from + 1..until).map(differs).fold(0f64, f64::max);
    let outside = (1..from).chain(until + 1..net.len()).map(differs).fold(0f64, f64::max);
    println!("path frames {from}..{until}: largest step change {inside:.2e} m inside, {outside:.2e} m outside");
    assert!(inside < 1e-6, "the lock moved the path's own steps by {inside} m");
    assert!(outside > 1e-4, "no frame outside the path was locked");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_script_with_a_bad_line_is_refused_naming_the_line() {
    let dir = tmp("bad-script");
    let path = dir.join("s.jsonl");
    std::fs::write(&path, "{\"cmd\":\"status\"}\n\n# a comment\n{\"cmd\":\"look\",\"yw\":4}\n").unwrap();
    let opts = StreamOptions {
        out: dir.join("out"),
        frames: 30,
        commands: Some(path.to_str().unwrap().into()),
        progress: false,
        pictures: false,
        ..Default::default()
    };
    let e = format!("{:#}", run(&opts, &AtomicBool::new(false)).unwrap_err());
    assert!(e.contains("s.jsonl line 4: look: unknown field 'yw'"), "{e}");
    assert!(!dir.join("out").join("stream.bvh").exists(), "a refused run wrote files");
    let _ = std::fs::remove_dir_all(dir);
}

/// Lines in, one answer line out for each, and the stream to its end.
const LIVE_LINES: [&str; 6] = [
    r#"{"cmd":"status"}"#,
    r#"{"cmd":"look","yaw":30}"#,
    r#"not json"#,
    r#"{"cmd":"look","yaw":400}"#,
    r#"{"cmd":"fly"}"#,
    r#"{"cmd":"seed","value":3}"#,
];

fn check_live_answers(answers: &[String]) {
    assert_eq!(answers.len(), LIVE_LINES.len(), "{answers:?}");
    assert!(answers[0].starts_with("{\"ok\":\"status\""), "{}", answers[0]);
    assert!(answers[1].starts_with("{\"ok\":\"look\""), "{}", answers[1]);
    assert_eq!(answers[2], "{\"error\":\"not a JSON object of a command\"}");
    assert_eq!(answers[3], "{\"error\":\"look: yaw must be within -180..180 degrees\"}");
    assert_eq!(answers[4], "{\"error\":\"unknown command 'fly'\"}");
    assert!(answers[5].starts_with("{\"ok\":\"seed\""), "{}", answers[5]);
}

#[test]
fn stdin_commands_are_answered_and_bad_ones_do_not_stop_the_stream() {
    let dir = tmp("stdin");
    let mut child = Command::new(env!("CARGO_BIN_EXE_tedi-sim"))
        .args([
            "stream",
            dir.to_str().unwrap(),
            "--frames",
            "60",
            "--realtime",
            "--commands",
            "-",
            "--gif-seconds",
            "1",
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    {
        let mut stdin = child.stdin.take().unwrap();
        for l in LIVE_LINES {
            writeln!(stdin, "{l}").unwrap();
        }
    }
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let answers: Vec<String> = text.lines().filter(|l| l.starts_with('{')).map(str::to_string).collect();
    check_live_answers(&answers);
    assert!(text.contains("streamed 60 frames"), "{text}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn tcp_commands_are_answered_on_the_socket() {
    let dir = tmp("tcp");
    // A free port: bind, read it, let go.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_tedi-sim"))
        .args(["stream", dir.to_str().unwrap(), "--frames", "150", "--realtime", "--gif-seconds", "1"])
        .args(["--commands", &format!("tcp:127.0.0.1:{port}")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let conn = loop {
        match std::net::TcpStream::connect(("127.0.0.1", port)) {
            Ok(c) => break c,
            Err(_) if t0.elapsed() < Duration::from_secs(10) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => panic!("connecting: {e}"),
        }
    };
    let mut w = conn.try_clone().unwrap();
    for l in LIVE_LINES {
        writeln!(w, "{l}").unwrap();
    }
    conn.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut answers = Vec::new();
    let mut reader = BufReader::new(conn);
    while answers.len() < LIVE_LINES.len() {
        let mut line = String::new();
        if reader.read_line(&mut line).unwrap() == 0 {
            break;
        }
        answers.push(line.trim_end().to_string());
    }
    check_live_answers(&answers);
    assert!(child.wait().unwrap().success());
    // Only loopback addresses are listened on.
    let opts = StreamOptions { commands: Some("tcp:0.0.0.0:9".into()), frames: 10, ..Default::default() };
    let e = format!("{:#}", run(&opts, &AtomicBool::new(false)).unwrap_err());
    assert!(e.contains("loopback address only"), "{e}");
    let _ = std::fs::remove_dir_all(dir);
}
