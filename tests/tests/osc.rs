//! OSC against an independent implementation: python-osc (PyPI) builds the messages and
//! bundles a show controller would send; `tedi_core::osc` reads them into the JSON command
//! lines the live-command parser validates; python-osc reads the `/tedi/ok` and `/tedi/error`
//! replies back.
//!
//! Needs a Python with `python-osc` (`TEDI_OSC_PYTHON`, default `python3`); without one the test
//! prints `SKIPPED` and passes, unless `TEDI_REQUIRE_OSC=1` (set by `.ci/run`) makes it fail.

use std::process::Command;
use tedi_core::osc::{parse_packet, reply, to_json, Message};

fn python() -> Option<String> {
    let py = std::env::var("TEDI_OSC_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&py).args(["-c", "import pythonosc"]).output().is_ok_and(|o| o.status.success());
    if ok {
        return Some(py);
    }
    if std::env::var("TEDI_REQUIRE_OSC").is_ok_and(|v| v == "1") {
        panic!("TEDI_REQUIRE_OSC=1 but {py} has no python-osc");
    }
    println!("SKIPPED osc: {py} has no python-osc (pip install python-osc)");
    None
}

fn run_py(py: &str, script: &str) -> String {
    let out = Command::new(py).args(["-c", script]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
}

/// Each line of the script's output: one packet in hex.
const BUILD: &str = r#"
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.osc_bundle_builder import OscBundleBuilder
def msg(addr, *args):
    b = OscMessageBuilder(address=addr)
    for a in args:
        b.add_arg(a)
    return b.build()
packets = [
    msg("/tedi/look", 30.0, -10.0, "hold", 90),
    msg("/tedi/guide", "salsa_09", "frames", 40, "at", 12),
    msg("/tedi/path", 0.0, 1.5, 1.0, 2.5, "speed", 1.0),
    msg("/tedi/home"),
    msg("/tedi/seed", 42),
    msg("/tedi/style", "walk", "fade", 45, "strength", 1.5),
    msg("/tedi/joints", "rShldr", 0.0, 0.0, 80.0, "head", 0, -20, 0, "hold", 30),
    msg("/tedi/look", 400.0),
    msg("/tedi/dance"),
]
for p in packets:
    print(p.dgram.hex())
bb = OscBundleBuilder(123456789)
bb.add_content(msg("/tedi/rest"))
bb.add_content(msg("/tedi/status"))
print(bb.build().dgram.hex())
"#;

#[test]
fn python_oscs_messages_and_bundles_become_the_same_commands() {
    let Some(py) = python() else { return };
    let out = run_py(&py, BUILD);
    let packets: Vec<Vec<u8>> = out.lines().map(hex).collect();
    assert_eq!(packets.len(), 10);
    let one = |b: &[u8]| {
        let mut v: Vec<Message> = Vec::new();
        parse_packet(b, &mut |m| v.push(m.clone())).unwrap();
        assert_eq!(v.len(), 1);
        to_json(&v[0]).map(|s| s.to_string())
    };
    let want = [
        r#"{"cmd":"look","yaw":30,"pitch":-10,"hold":90}"#,
        r#"{"cmd":"guide","clip":"salsa_09","frames":40,"at":12}"#,
        r#"{"cmd":"path","points":[[0,1.5],[1,2.5]],"speed":1}"#,
        r#"{"cmd":"home"}"#,
        r#"{"cmd":"seed","value":42}"#,
        r#"{"cmd":"style","name":"walk","fade":45,"strength":1.5}"#,
        r#"{"cmd":"guide","joints":[{"joint":"rShldr","x":0,"y":0,"z":80},{"joint":"head","x":0,"y":-20,"z":0}],"hold":30}"#,
    ];
    for (p, w) in packets.iter().zip(want) {
        let json = one(p).unwrap();
        assert_eq!(json, w);
        // The same validation as a JSON line.
        tedi_core::live::parse(&json).unwrap_or_else(|e| panic!("{json}: {e}"));
    }
    // A value out of range is refused by the command parser, as for JSON.
    let e = tedi_core::live::parse(&one(&packets[7]).unwrap()).unwrap_err().to_string();
    assert!(e.contains("yaw must be within -180..180"), "{e}");
    assert!(one(&packets[8]).unwrap_err().to_string().contains("unknown OSC address"));
    // A bundle: both messages, in order, with its time tag (python-osc takes Unix seconds; the
    // tag is NTP's: seconds since 1900 in the high word).
    let mut v: Vec<(String, u64)> = Vec::new();
    parse_packet(&packets[9], &mut |m| v.push((to_json(&m).unwrap().to_string(), m.time_tag))).unwrap();
    let tag = (123_456_789u64 + 2_208_988_800) << 32;
    assert_eq!(v, [(r#"{"cmd":"rest"}"#.to_string(), tag), (r#"{"cmd":"status"}"#.to_string(), tag)]);
    // Truncated and malformed packets are refused by name.
    for cut in [3, 8, packets[0].len() - 4] {
        assert!(parse_packet(&packets[0][..cut], &mut |_| {}).is_err(), "cut at {cut}");
    }
}

#[test]
fn the_replies_read_back_in_python_osc() {
    let Some(py) = python() else { return };
    let mut buf = [0u8; 256];
    let n = reply(true, "look", &mut buf).unwrap();
    let m = reply(false, "look: yaw must be within -180..180 degrees", &mut buf[n..]).unwrap();
    let script = format!(
        "from pythonosc.osc_message import OscMessage\nfor h in ['{}', '{}']:\n    m = OscMessage(bytes.fromhex(h))\n    print(m.address, m.params)",
        buf[..n].iter().map(|b| format!("{b:02x}")).collect::<String>(),
        buf[n..n + m].iter().map(|b| format!("{b:02x}")).collect::<String>()
    );
    let out = run_py(&py, &script);
    assert_eq!(out, "/tedi/ok ['look']\n/tedi/error ['look: yaw must be within -180..180 degrees']\n");
    assert!(reply(true, "x", &mut [0u8; 8]).is_none(), "too small a buffer");
}
