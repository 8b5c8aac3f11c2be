//! `tedi-sim stream --osc-in udp:HOST:PORT` driven by python-osc (an independent OSC
//! implementation, as a show controller would send): messages and a bundle in, `/tedi/ok` and
//! `/tedi/error` replies back to the sender's address.
//!
//! Needs a Python with `python-osc` (`TEDI_OSC_PYTHON`, default `python3`); without one the test
//! prints `SKIPPED` and passes, unless `TEDI_REQUIRE_OSC=1` (set by `.ci/run`) makes it fail.

use std::process::{Command, Stdio};

mod common;

fn python() -> Option<String> {
    common::python_with("TEDI_OSC_PYTHON", "TEDI_REQUIRE_OSC", "pythonosc", "osc_in")
}

const CLIENT: &str = r#"
import socket, sys, time
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.osc_bundle_builder import OscBundleBuilder, IMMEDIATELY
from pythonosc.osc_message import OscMessage
port = int(sys.argv[1])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
s.settimeout(0.5)
def msg(addr, *args):
    b = OscMessageBuilder(address=addr)
    for a in args:
        b.add_arg(a)
    return b.build()
def replies(n):
    out = []
    end = time.time() + 10
    while len(out) < n and time.time() < end:
        try:
            data, _ = s.recvfrom(65536)
        except socket.timeout:
            continue
        m = OscMessage(data)
        out.append((m.address, m.params[0]))
    return out
# Until the stream listens: status, answered.
for _ in range(40):
    s.sendto(msg("/tedi/status").dgram, ("127.0.0.1", port))
    if replies(1):
        break
s.sendto(msg("/tedi/look", 30.0, -10.0, "hold", 60).dgram, ("127.0.0.1", port))
print(replies(1)[0])
s.sendto(msg("/tedi/look", 400.0).dgram, ("127.0.0.1", port))
print(replies(1)[0])
b = OscBundleBuilder(IMMEDIATELY)
b.add_content(msg("/tedi/seed", 7))
b.add_content(msg("/tedi/dance"))
s.sendto(b.build().dgram, ("127.0.0.1", port))
for r in sorted(replies(2)):
    print(r)
# A cue two seconds ahead: its messages issued together, in order, at that time.
t0 = time.time()
b = OscBundleBuilder(t0 + 2.0)
b.add_content(msg("/tedi/seed", 5))
b.add_content(msg("/tedi/status"))
s.sendto(b.build().dgram, ("127.0.0.1", port))
r = replies(1)
delay = time.time() - t0
r += replies(1)
print("delay", delay, r[0][0], r[0][1].split(",")[0], r[1][1].split(",")[0])
"#;

#[test]
fn python_osc_drives_the_stream_and_reads_the_replies() {
    let Some(py) = python() else { return };
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let out = std::env::temp_dir().join(format!("tedi-sim-osc-in-{}", std::process::id()));
    let mut sim = Command::new(env!("CARGO_BIN_EXE_tedi-sim"))
        .args(["stream", "--frames", "1800", "--realtime", "--block", "4", "--osc-in"])
        .arg(format!("udp:127.0.0.1:{port}"))
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let client = Command::new(&py).args(["-c", CLIENT, &port.to_string()]).output().unwrap();
    let _ = sim.kill();
    let _ = sim.wait();
    let _ = std::fs::remove_dir_all(&out);
    let text = String::from_utf8_lossy(&client.stdout);
    assert!(client.status.success(), "{text}\n{}", String::from_utf8_lossy(&client.stderr));
    let lines: Vec<&str> = text.lines().collect();
    println!("{lines:#?}");
    assert_eq!(lines.len(), 5, "{lines:?}");
    assert!(lines[0].starts_with("('/tedi/ok', '{\"ok\":\"look\",\"from\":"), "{}", lines[0]);
    assert_eq!(lines[1], "('/tedi/error', 'look: yaw must be within -180..180 degrees')");
    assert!(lines[2].starts_with("('/tedi/error', 'unknown OSC address"), "{}", lines[2]);
    assert!(lines[3].starts_with("('/tedi/ok', '{\"ok\":\"seed\""), "{}", lines[3]);
    // The time-tagged cue waited for its time and was issued within about a frame of it (33 ms,
    // and as much again for a busy machine), its two messages in their order.
    let f: Vec<&str> = lines[4].split_whitespace().collect();
    let delay: f64 = f[1].parse().unwrap();
    println!("a cue 2 s ahead answered after {delay:.3} s");
    assert!((2.0..2.1).contains(&delay) && f[2] == "/tedi/ok", "{}", lines[4]);
    assert_eq!(&f[3..], ["{\"ok\":\"seed\"", "{\"ok\":\"status\""], "{}", lines[4]);
}

#[test]
fn osc_in_and_commands_are_one_source_and_a_udp_spec() {
    for (args, says) in [
        (vec!["--osc-in", "udp:127.0.0.1:1", "--commands", "-"], "give either --commands or --osc-in"),
        (vec!["--osc-in", "127.0.0.1:9000"], "expected udp:HOST:PORT"),
    ] {
        let r = Command::new(env!("CARGO_BIN_EXE_tedi-sim"))
            .arg("stream")
            .args(&args)
            .arg("/tmp/unused-osc")
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && e.contains(says), "{e}");
    }
}
