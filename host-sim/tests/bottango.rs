//! `--servo bottango-tcp:...` against Bottango's own networked driver (Python, unchanged, from
//! `tests/clients/`): a copy of it connects, its `handleEffectorSetSignal` records every signal,
//! and every servo's signals must be the rig's pulses as `pulses.csv` logs them, through soft
//! start, a watchdog home while the producer stalls, and the stop.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::Duration;
use tedi_sim::stream::{run, StreamOptions};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dest = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            if e.file_name() != "__pycache__" {
                copy_dir(&e.path(), &dest);
            }
        } else {
            std::fs::copy(e.path(), dest).unwrap();
        }
    }
}

/// Every file of `a` equals the same file of `b`.
fn same_tree(a: &Path, b: &Path) -> Result<(), String> {
    for e in std::fs::read_dir(a).map_err(|e| e.to_string())? {
        let e = e.map_err(|e| e.to_string())?;
        if e.file_name() == "__pycache__" {
            continue;
        }
        let (x, y) = (e.path(), b.join(e.file_name()));
        if x.is_dir() {
            same_tree(&x, &y)?;
        } else if std::fs::read(&x).ok() != std::fs::read(&y).ok() {
            return Err(format!("{} differs from {}", x.display(), y.display()));
        }
    }
    Ok(())
}

#[test]
fn the_vendored_driver_is_bottangos_unchanged() {
    let vendored = repo().join("tests/clients/bottango-networked-driver");
    let shared = repo().join("../shared/clients/bottango-networked-driver");
    assert!(vendored.join("LICENSE").exists(), "the driver's licence travels with it");
    if !shared.exists() {
        println!("SKIPPED the_vendored_driver_is_bottangos_unchanged: no {} to compare with", shared.display());
        return;
    }
    same_tree(&shared, &vendored).unwrap();
    same_tree(&vendored, &shared).unwrap();
}

/// A free loopback port.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// The driver's copy, pointed at `port`, recording registrations and signals to `record`.
fn driver_copy(dir: &Path, port: u16, record: &Path) {
    copy_dir(&repo().join("tests/clients/bottango-networked-driver"), dir);
    let cfg = dir.join("src/CallbacksAndConfiguration.py");
    let text = std::fs::read_to_string(&cfg).unwrap();
    let recorder = format!(
        "def _record(*fields):\n\twith open({record:?}, 'a') as f:\n\t\tf.write(','.join(str(x) for x in fields) + '\\n')\n\n",
        record = record.display().to_string()
    );
    let edited = text
        .replace("port = 59225", &format!("port = {port}"))
        .replace(
            "def handleEffectorRegistered(effectorType, identifier, minSignal, maxSignal, startingSignal):\n",
            "def handleEffectorRegistered(effectorType, identifier, minSignal, maxSignal, startingSignal):\n\t_record('register', identifier, minSignal, maxSignal, startingSignal)\n",
        )
        .replace(
            "def handleEffectorSetSignal(effectorType, identifier, signal):\n",
            "def handleEffectorSetSignal(effectorType, identifier, signal):\n\t_record('signal', identifier, signal)\n",
        )
        .replace("## callbacks -- !! Put your custom code here !! -- ##\n", &format!("## callbacks -- !! Put your custom code here !! -- ##\n\n{recorder}"));
    assert_eq!(edited.matches("_record(").count(), 3, "the callbacks file changed shape:\n{edited}");
    std::fs::write(&cfg, edited).unwrap();
    // The driver tries to connect once and exits when nothing listens yet: retry until the
    // stream listens (the driver's own code runs unchanged).
    std::fs::write(
        dir.join("retry.py"),
        format!(
            "import sys, time\nsys.path.insert(0, '.')\nimport src.MainLoop, src.CommandParse, src.SocketDriverTime\n\
             _parse = src.CommandParse.parseCommand\n\
             def parse(command, effectors):\n    with open({record:?}, 'a') as f:\n        f.write('command,' + command.split(',')[0] + ',' + str(src.SocketDriverTime.getTimeOnServer()) + ',' + command.replace(',', ' ') + '\\n')\n    return _parse(command, effectors)\n\
             src.MainLoop.src.CommandParse.parseCommand = parse\n\
             for _ in range(400):\n    try:\n        src.MainLoop.startLoop()\n        break\n    except SystemExit:\n        time.sleep(0.05)\n",
            record = record.display().to_string()
        ),
    )
    .unwrap();
}

#[test]
fn bottangos_networked_driver_plays_the_rigs_pulses() {
    if Command::new("python3").arg("--version").output().is_err() {
        assert!(std::env::var_os("CI").is_none(), "python3 is needed for the Bottango test under CI");
        println!("SKIPPED bottangos_networked_driver_plays_the_rigs_pulses: no python3");
        return;
    }
    let base = std::env::temp_dir().join(format!("tedi-bottango-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let (dir, out, record) = (base.join("driver"), base.join("out"), base.join("record.csv"));
    let port = free_port();
    driver_copy(&dir, port, &record);
    let mut driver = Command::new("python3")
        .args(["-u", "retry.py"])
        .current_dir(&dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting the Bottango driver");
    // Drained as it goes: the driver logs every command, and a full pipe would stall it.
    let drain = |r: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut s = String::new();
            let mut r = r;
            let _ = r.read_to_string(&mut s);
            s
        })
    };
    let out_reader = drain(Box::new(driver.stdout.take().unwrap()));
    let err_reader = drain(Box::new(driver.stderr.take().unwrap()));
    let opts = StreamOptions {
        out: out.clone(),
        // 10 s at 30 fps; the producer stalls 1 s before frame 150 (the rig's watchdog: 200 ms).
        frames: 300,
        servo: Some(format!("bottango-tcp:127.0.0.1:{port}")),
        rig: Some("upper-body".into()),
        pulse_log: true,
        producer_stall: Some((150, Duration::from_millis(1000))),
        progress: false,
        pictures: false,
        ..Default::default()
    };
    let result = run(&opts, &AtomicBool::new(false));
    // Let the driver log the last commands, then stop it (it keeps its loop after STOP).
    std::thread::sleep(Duration::from_millis(300));
    let _ = driver.kill();
    let _ = driver.wait();
    let (stdout, stderr) = (out_reader.join().unwrap(), err_reader.join().unwrap());
    let report = result.unwrap_or_else(|e| panic!("stream: {e:#}\ndriver stderr:\n{stderr}"));
    let servo = report.servo.as_ref().unwrap();
    println!(
        "{} ticks, {} watchdog ticks, {} link errors; driver printed {} lines",
        servo.ticks,
        servo.watchdog_ticks,
        servo.link_errors,
        stdout.lines().count()
    );
    assert_eq!(servo.link_errors, 0, "driver stderr:\n{stderr}");
    assert!(servo.watchdog_ticks > 10, "the stall did not trip the watchdog: {}", servo.watchdog_ticks);
    assert!(servo.homed_at_end);

    // What tedi-sim sent: per tick, its time, whether homing and pulses in µs (quarter-µs decimals).
    let log = std::fs::read_to_string(out.join("pulses.csv")).unwrap();
    let mut lines = log.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let n = header.len() - 3;
    assert_eq!(n, 12, "upper-body has 12 servos: {header:?}");
    let ticks: Vec<(bool, Vec<i64>)> = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let us = f[3..].iter().map(|v| (v.parse::<f64>().unwrap() * 4.0).round() as i64).collect();
            (f[2] == "1", us)
        })
        .collect();
    assert_eq!(ticks.len() as u64, servo.ticks);
    // Bottango's signal is whole microseconds, rounded as the link rounds.
    let us = |q: i64| (q + 2).div_euclid(4);
    let home: Vec<i64> = ticks[0].1.iter().map(|&q| us(q)).collect();
    // Soft start: the first second (50 ticks at 50 Hz) holds home.
    assert!(ticks[..50].iter().all(|(h, p)| *h && p.iter().map(|&q| us(q)).eq(home.iter().copied())));
    // The watchdog: ticks driven home between streamed ones.
    let first_free = ticks.iter().position(|(h, _)| !h).unwrap();
    let last_free = ticks.iter().rposition(|(h, _)| !h).unwrap();
    assert!(ticks[first_free..last_free].iter().any(|(h, _)| *h), "no watchdog homing inside the stream");

    // What the driver played.
    let rec = std::fs::read_to_string(&record).unwrap();
    let mut registered = BTreeMap::new();
    let mut signals: BTreeMap<String, Vec<i64>> = BTreeMap::new();
    for l in rec.lines() {
        let f: Vec<&str> = l.split(',').collect();
        match f[0] {
            "register" => {
                registered.insert(f[1].to_string(), (f[2].parse::<i64>().unwrap(), f[3].parse::<i64>().unwrap()));
            }
            "signal" => signals.entry(f[1].to_string()).or_default().push(f[2].parse().unwrap()),
            "command" => {}
            other => panic!("unexpected record {other}"),
        }
    }
    assert_eq!(registered.len(), n, "registered {registered:?}");
    let mut moves = 0;
    for (i, name) in header[3..].iter().enumerate() {
        let id = i.to_string(); // upper-body's channels are 0..=11 in order
        assert_eq!(registered[&id], (600, 2400), "{name}: registered range");
        // Every change of the servo's microsecond signal, starting at its registered home.
        let mut expected = vec![home[i]];
        for (_, p) in &ticks {
            if *expected.last().unwrap() != us(p[i]) {
                expected.push(us(p[i]));
            }
        }
        let got = &signals[&id];
        if got != &expected {
            // Where they part, for the failure message.
            let at = got.iter().zip(&expected).position(|(a, b)| a != b).unwrap_or(got.len().min(expected.len()));
            let lo = at.saturating_sub(3);
            println!(
                "{name}: from change {at}: played {:?}, sent {:?}",
                &got[lo..(at + 6).min(got.len())],
                &expected[lo..(at + 6).min(expected.len())]
            );
        }
        assert_eq!(got.len(), expected.len(), "{name}: {} signals played, {} sent", got.len(), expected.len());
        assert_eq!(got, &expected, "{name}: the played signals differ from the rig's pulses");
        assert_eq!(*got.last().unwrap(), home[i], "{name} did not end at home");
        moves += got.len();
    }
    assert!(moves > 12 * 100, "the stream hardly moved: {moves} signal changes");
    // The clean stop.
    assert!(stdout.contains("<- clear all curves") && stdout.contains("<- Stop"), "no xC / STOP:\n{stdout}");
    let _ = std::fs::remove_dir_all(&base);
}
