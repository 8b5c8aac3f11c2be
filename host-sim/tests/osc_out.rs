//! `tedi-sim stream --osc-out udp:HOST:PORT` received by python-osc (an independent OSC
//! implementation, as a visualiser would listen): every frame's bundle against the same run's
//! `stream.jsonl`, every servo tick's against its `pulses.csv`.
//!
//! Needs a Python with `python-osc` (`TEDI_OSC_PYTHON`, default `python3`); without one the test
//! prints `SKIPPED` and passes, unless `TEDI_REQUIRE_OSC=1` (set by `.ci/run`) makes it fail.

use std::sync::atomic::AtomicBool;
use tedi_sim::stream::{run, StreamOptions};

mod common;

fn python() -> Option<String> {
    common::python_with("TEDI_OSC_PYTHON", "TEDI_REQUIRE_OSC", "pythonosc", "osc_out")
}

/// Prints its port, then every message of every packet as a JSON line until 3 s of silence.
const LISTENER: &str = r#"
import json, socket, sys
from pythonosc.osc_packet import OscPacket
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
s.settimeout(3.0)
packets = 0
while True:
    try:
        data, _ = s.recvfrom(65536)
    except socket.timeout:
        break
    packets += 1
    for m in OscPacket(data).messages:
        print(json.dumps([packets, m.message.address, list(m.message.params)]))
"#;

#[test]
fn python_osc_receives_every_frame_and_tick_as_the_files_have_them() {
    let Some(py) = python() else { return };
    let (mut child, port, lines) = common::spawn_receiver(&py, &["-c", LISTENER]);
    let dir = std::env::temp_dir().join(format!("tedi-sim-osc-out-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let opts = StreamOptions {
        out: dir.clone(),
        frames: 45,
        block: Some(4),
        rig: Some("full-body-16".into()),
        servo: Some("sim".into()),
        // Paced, so the listener keeps up.
        realtime: true,
        pulse_log: true,
        osc_out: Some(format!("udp:127.0.0.1:{port}")),
        progress: false,
        pictures: false,
        ..Default::default()
    };
    run(&opts, &AtomicBool::new(false)).unwrap();
    let text = lines.join().unwrap();
    child.wait().unwrap();
    let msgs: Vec<(u64, String, Vec<serde_json::Value>)> = text
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            (v[0].as_u64().unwrap(), v[1].as_str().unwrap().to_string(), v[2].as_array().unwrap().clone())
        })
        .collect();
    let f = |v: &serde_json::Value| v.as_f64().unwrap();
    // Frames: one bundle each, in order, equal to stream.jsonl to f32 precision.
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(dir.join("stream.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 45);
    let frames: Vec<&(u64, String, Vec<serde_json::Value>)> = msgs.iter().filter(|m| m.1 == "/tedi/frame").collect();
    assert_eq!(frames.len(), 45, "every frame's bundle arrives");
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-6 * (1.0 + b.abs());
    for (k, line) in lines.iter().enumerate() {
        let (packet, _, args) = frames[k];
        assert_eq!(args[0].as_u64(), line["frame"].as_u64());
        let of = |addr: &str| msgs.iter().find(|m| m.0 == *packet && m.1 == addr).map(|m| &m.2).unwrap();
        for (i, v) in of("/tedi/root").iter().enumerate() {
            assert!(close(f(v), f(&line["root"][i])), "frame {k} root");
        }
        let contacts: Vec<bool> = of("/tedi/contacts").iter().map(|v| v.as_i64() == Some(1)).collect();
        let want: Vec<bool> = line["contacts"].as_array().unwrap().iter().map(|v| v.as_bool().unwrap()).collect();
        assert_eq!(contacts, want, "frame {k} contacts");
        for (name, q) in line["rotations"].as_object().unwrap() {
            let got = of(&format!("/tedi/joint/{name}"));
            for (a, b) in got.iter().zip(q.as_array().unwrap()) {
                assert!(close(f(a), f(b)), "frame {k} joint {name}: {got:?} against {q:?}");
            }
        }
    }
    // Ticks: one bundle each, the pulses as pulses.csv logs them (quarter-microseconds are
    // exact in f32).
    let csv = std::fs::read_to_string(dir.join("pulses.csv")).unwrap();
    let mut rows = csv.lines();
    let header: Vec<&str> = rows.next().unwrap().split(',').collect();
    let ticks: Vec<&(u64, String, Vec<serde_json::Value>)> = msgs.iter().filter(|m| m.1 == "/tedi/tick").collect();
    let rows: Vec<Vec<&str>> = rows.map(|r| r.split(',').collect()).collect();
    assert_eq!(ticks.len(), rows.len(), "every tick's bundle arrives");
    for (row, (packet, _, args)) in rows.iter().zip(&ticks) {
        assert_eq!(args[0].as_u64().unwrap().to_string(), row[0]);
        assert_eq!(args[2].as_i64().unwrap().to_string(), row[2], "home flag");
        for (col, name) in header.iter().enumerate().skip(3) {
            let servo = name.trim_end_matches("_us");
            let m = msgs.iter().find(|m| m.0 == *packet && m.1 == format!("/tedi/servo/{servo}")).unwrap();
            assert_eq!(f(&m.2[1]), row[col].parse::<f64>().unwrap(), "tick {} servo {servo}", row[0]);
        }
    }
    println!("{} frames and {} ticks received by python-osc, equal to the files", frames.len(), ticks.len());
    let _ = std::fs::remove_dir_all(dir);
}
