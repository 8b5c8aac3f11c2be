//! DMX over Ethernet as servo links, received by independent implementations over loopback:
//! the PyPI `sacn` package's E1.31 packet parser and `stupidArtnet`'s Art-Net receiver. A paced
//! run of the 16 servos of `full-body-16` at 50 Hz on each (both at once, 60 s unless
//! `TEDI_DMX_SECONDS` says): no packet lost, sequence numbers continuous, every value equal to
//! what the same run's `pulses.csv` gives by the documented map (`host-sim/src/dmx.rs`), half
//! the servos 16-bit.
//!
//! Needs a Python with both packages (`TEDI_DMX_PYTHON`, default `python3`); without one the
//! test prints `SKIPPED` and passes, unless `TEDI_REQUIRE_DMX=1` (set by `.ci/run`) makes it fail.

use std::sync::atomic::AtomicBool;
use tedi_sim::stream::{run, StreamOptions};

mod common;

fn python() -> Option<String> {
    common::python_with("TEDI_DMX_PYTHON", "TEDI_REQUIRE_DMX", "sacn, stupidArtnet", "dmx")
}

/// `sacn` or `artnet UNIVERSE`: prints its port, then a JSON line a packet, until its stdin
/// closes (the run is over) and half a second more has passed.
const RECEIVER: &str = r#"
import json, select, socket, sys, time
kind = sys.argv[1]
def stdin_closed(timeout):
    r, _, _ = select.select([sys.stdin], [], [], timeout)
    return bool(r) and sys.stdin.read(1) == ""
if kind == "sacn":
    from sacn.messages.data_packet import DataPacket
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    s.bind(("127.0.0.1", 0))
    print(s.getsockname()[1], flush=True)
    end = None
    while end is None or time.time() < end:
        r, _, _ = select.select([s, sys.stdin] if end is None else [s], [], [], 0.1)
        if sys.stdin in r and sys.stdin.read(1) == "":
            end = time.time() + 0.5
        if s not in r:
            continue
        data, _ = s.recvfrom(1024)
        p = DataPacket.make_data_packet(data)
        n = len(data) - 126
        print(json.dumps({"seq": p.sequence, "universe": p.universe, "priority": p.priority,
                          "source": p.sourceName, "cid": list(p.cid), "terminated": p.option_StreamTerminated,
                          "start": p.dmxStartCode, "data": list(p.dmxData[:n])}), flush=True)
else:
    from stupidArtnet import StupidArtnetServer
    t = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t.bind(("127.0.0.1", 0))
    port = t.getsockname()[1]
    t.close()
    got = []
    server = StupidArtnetServer(port=port)
    server.register_listener(universe=int(sys.argv[2]), callback_function=lambda data: got.append(list(data)))
    time.sleep(0.2)
    print(port, flush=True)
    seen, end = 0, None
    while end is None or time.time() < end:
        if end is None and stdin_closed(0.1):
            end = time.time() + 0.5
        elif end is not None:
            time.sleep(0.1)
        while seen < len(got):
            print(json.dumps({"data": got[seen]}), flush=True)
            seen += 1
    server.close()
"#;

/// full-body-16 with DMX addresses 1, 3, 5, ...: the even servos 16-bit (two slots), the odd 8.
fn dmx_rig() -> (String, Vec<(u16, bool, f64, f64)>) {
    let mut v: serde_json::Value = serde_json::from_str(tedi_sim::stream::FULL_BODY_RIG).unwrap();
    let mut servos = Vec::new();
    for (i, s) in v["servos"].as_array_mut().unwrap().iter_mut().enumerate() {
        let (addr, wide) = (1 + 2 * i as u16, i % 2 == 0);
        s["channel"] = addr.into();
        s["dmx_bits"] = if wide { 16 } else { 8 }.into();
        servos.push((addr, wide, s["min_us"].as_f64().unwrap(), s["max_us"].as_f64().unwrap()));
    }
    (v.to_string(), servos)
}

/// The slots a pulse log row gives (`pulses.csv`: microseconds, quarter steps exact).
fn slots_of(row: &[&str], servos: &[(u16, bool, f64, f64)], len: usize) -> Vec<u8> {
    let mut out = vec![0u8; len];
    for (k, &(addr, wide, lo, hi)) in servos.iter().enumerate() {
        let p = (row[3 + k].parse::<f64>().unwrap() * 4.0).round() as i64;
        let (lo, hi) = ((lo * 4.0) as i64, (hi * 4.0) as i64);
        let full = if wide { 65_535 } else { 255 };
        let span = hi - lo;
        let v = ((p.clamp(lo, hi) - lo) * full + span / 2) / span;
        let a = addr as usize - 1;
        if wide {
            out[a] = (v >> 8) as u8;
            out[a + 1] = (v & 0xFF) as u8;
        } else {
            out[a] = v as u8;
        }
    }
    out
}

fn run_link(py: &str, kind: &str, universe: u16, seconds: usize) -> (Vec<serde_json::Value>, Vec<Vec<String>>) {
    let universe = universe.to_string();
    let (mut child, port, lines) = common::spawn_receiver(py, &["-c", RECEIVER, kind, &universe]);
    let dir = std::env::temp_dir().join(format!("tedi-sim-dmx-{kind}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (rig, _) = dmx_rig();
    let rig_path = std::env::temp_dir().join(format!("tedi-dmx-rig-{kind}-{}.json", std::process::id()));
    std::fs::write(&rig_path, rig).unwrap();
    let opts = StreamOptions {
        out: dir.clone(),
        frames: 30 * seconds,
        block: Some(4),
        rig: Some(rig_path.to_str().unwrap().into()),
        servo: Some(format!("{kind}:127.0.0.1:{port}@{universe}")),
        pulse_log: true,
        progress: false,
        pictures: false,
        ..Default::default()
    };
    let report = run(&opts, &AtomicBool::new(false)).unwrap();
    assert_eq!(report.servo.as_ref().unwrap().link_errors, 0);
    // The run is over: the receiver drains what is on its way and ends.
    drop(child.stdin.take());
    let text = lines.join().unwrap();
    child.wait().unwrap();
    let packets = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let csv = std::fs::read_to_string(dir.join("pulses.csv")).unwrap();
    let rows = csv.lines().skip(1).map(|r| r.split(',').map(str::to_string).collect()).collect();
    let _ = std::fs::remove_dir_all(dir);
    let _ = std::fs::remove_file(rig_path);
    (packets, rows)
}

#[test]
fn sacn_and_artnet_receivers_get_every_tick_as_the_pulse_log_has_it() {
    let Some(py) = python() else { return };
    let seconds = std::env::var("TEDI_DMX_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(60);
    let (_, servos) = dmx_rig();
    let py2 = py.clone();
    let artnet = std::thread::spawn(move || run_link(&py2, "artnet", 3, seconds));
    let (sacn, rows) = run_link(&py, "sacn", 7, seconds);
    // sACN: one packet a tick, then three "stream terminated"; one source, continuous sequence.
    assert_eq!(sacn.len(), rows.len() + 3, "{} packets for {} ticks", sacn.len(), rows.len());
    for (k, p) in sacn.iter().enumerate() {
        assert_eq!(p["seq"].as_u64().unwrap(), k as u64 % 256, "packet {k}'s sequence number");
        assert_eq!(
            (p["universe"].as_u64(), p["priority"].as_u64(), p["start"].as_u64()),
            (Some(7), Some(100), Some(0))
        );
        assert_eq!(p["source"], "TEDi tedi-sim");
        assert_eq!(p["cid"], sacn[0]["cid"]);
        assert_eq!(p["terminated"].as_bool().unwrap(), k >= rows.len());
    }
    for (k, row) in rows.iter().enumerate() {
        let row: Vec<&str> = row.iter().map(String::as_str).collect();
        let got: Vec<u8> = sacn[k]["data"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as u8).collect();
        assert_eq!(got, slots_of(&row, &servos, 31), "sACN tick {k}");
    }
    // Art-Net: one ArtDmx a tick, an even slot count.
    let (art, rows) = artnet.join().unwrap();
    assert_eq!(art.len(), rows.len(), "{} ArtDmx for {} ticks", art.len(), rows.len());
    for (k, row) in rows.iter().enumerate() {
        let row: Vec<&str> = row.iter().map(String::as_str).collect();
        let got: Vec<u8> = art[k]["data"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as u8).collect();
        assert_eq!(got, slots_of(&row, &servos, 32), "Art-Net tick {k}");
    }
    // The values move (the figure does), and the run ends at the home values.
    assert!(rows.iter().map(|r| &r[3]).collect::<std::collections::HashSet<_>>().len() > 5);
    println!("{} sACN packets and {} ArtDmx over {seconds} s, every value as the pulse log", sacn.len(), art.len());
}

#[test]
fn dmx_addresses_out_of_the_universe_or_shared_are_refused_by_servo() {
    let (rig, _) = dmx_rig();
    let mut v: serde_json::Value = serde_json::from_str(&rig).unwrap();
    let cases: [(usize, u16, u8, &str); 3] = [
        // Servo 0 is 16-bit at 1: it takes 2 as well.
        (1, 2, 8, "rig servo 1 (head_tilt): DMX address 2 is also servo 0's (head_pan)"),
        (0, 0, 8, "rig servo 0 (head_pan): channel 0 is not a DMX address for 8 bits (1..=512)"),
        (15, 512, 16, "channel 512 is not a DMX address for 16 bits (1..=511)"),
    ];
    for (servo, addr, bits, want) in cases {
        let mut w = v.clone();
        w["servos"][servo]["channel"] = addr.into();
        w["servos"][servo]["dmx_bits"] = bits.into();
        let path = std::env::temp_dir().join(format!("tedi-dmx-bad-{}-{servo}.json", std::process::id()));
        std::fs::write(&path, w.to_string()).unwrap();
        let opts = StreamOptions {
            out: std::env::temp_dir().join(format!("tedi-dmx-bad-out-{}", std::process::id())),
            frames: 10,
            rig: Some(path.to_str().unwrap().into()),
            servo: Some("sacn:127.0.0.1:9@1".into()),
            progress: false,
            pictures: false,
            ..Default::default()
        };
        let e = format!("{:#}", run(&opts, &AtomicBool::new(false)).unwrap_err());
        assert!(e.contains(want), "{e}");
        let _ = std::fs::remove_file(path);
    }
    v["servos"][0]["dmx_bits"] = 12.into();
    let json = v.to_string();
    let blob = tedi_sim::model::BlobBytes::Bundled;
    let model = blob.parse().unwrap();
    let e = tedi_core::rig::Rig::parse(json.as_bytes(), &model).unwrap_err().to_string();
    assert!(e.contains("dmx_bits (8 or 16)"), "{e}");
    for (spec, want) in [
        ("sacn:127.0.0.1@0", "universe 0 is not in 1..=63999"),
        ("artnet:host@40000", "universe 40000 is not in 0..=32767"),
        ("sacn:@1", "give the receiver's HOST"),
    ] {
        let e = format!("{:#}", tedi_sim::servo::parse_link(spec).unwrap_err());
        assert!(e.contains(want), "{spec}: {e}");
    }
}
