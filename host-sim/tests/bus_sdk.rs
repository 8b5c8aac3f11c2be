//! The Dynamixel and Feetech links' bytes against the vendors' own SDKs (`dynamixel-sdk`,
//! `feetech-servo-sdk` from the Python package index, driven by `tests/sdk/bus_sdk.py`): every
//! Sync Write TEDi sends for both bundled rigs over a stream of positions, the torque
//! packets, and raw packets whose values need byte stuffing, equal byte for byte.
//!
//! The SDKs come from `TEDI_SDK_PYTHON` (a Python with both installed; `.ci/run` makes one), else
//! `python3`. Without them the test prints why and passes, unless `TEDI_REQUIRE_SDK` is set
//! (`.ci/run` sets it whenever pip reached the registry).

use std::io::Write;
use std::process::{Command, Stdio};
use tedi_core::rig::Rig;
use tedi_sim::bus::{self, Bus};
use tedi_sim::model::BlobBytes;
use tedi_sim::stream::{FULL_BODY_RIG, UPPER_BODY_RIG};

type Packet = (u16, u16, Vec<(u8, u32)>);

fn python() -> Option<String> {
    let py = std::env::var("TEDI_SDK_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&py)
        .args(["-c", "import dynamixel_sdk, scservo_sdk"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if ok {
        Some(py)
    } else {
        let why =
            format!("{py} cannot import dynamixel_sdk and scservo_sdk (pip install dynamixel-sdk feetech-servo-sdk)");
        assert!(std::env::var_os("TEDI_REQUIRE_SDK").is_none(), "TEDI_REQUIRE_SDK is set, but {why}");
        println!("SKIPPED the bus-servo SDK comparison: {why}");
        None
    }
}

fn json_packets(ps: &[Packet]) -> serde_json::Value {
    serde_json::Value::Array(
        ps.iter().map(|(a, l, items)| serde_json::json!({"address": a, "length": l, "items": items})).collect(),
    )
}

/// The SDKs' bytes for these packets, in this order (`stuffed`: see `bus_sdk.py`).
fn sdk_bytes(py: &str, dxl: &[Packet], stuffed: &[Packet], fee: &[Packet]) -> Vec<Vec<u8>> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/sdk/bus_sdk.py");
    let mut child = Command::new(py)
        .arg(script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let input = serde_json::json!({
        "dynamixel": json_packets(dxl),
        "dynamixel_stuffed": json_packets(stuffed),
        "feetech": json_packets(fee),
    });
    child.stdin.take().unwrap().write_all(input.to_string().as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "bus_sdk.py: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| (0..l.len()).step_by(2).map(|i| u8::from_str_radix(&l[i..i + 2], 16).unwrap()).collect())
        .collect()
}

/// Positions (Q16 degrees) over `ticks`: a deterministic sweep past every servo's limits.
fn positions(rig: &Rig, ticks: usize) -> Vec<Vec<i64>> {
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    (0..ticks)
        .map(|t| {
            rig.servos
                .iter()
                .map(|s| {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    match t % 4 {
                        0 => s.min + (state % (s.max - s.min + 1) as u64) as i64,
                        1 => [s.min, s.max, s.home, 180 << 16, -(180 << 16), 400 << 16][t / 4 % 6],
                        _ => (state % (720 << 16)) as i64 - (360 << 16),
                    }
                })
                .collect()
        })
        .collect()
}

#[test]
fn dynamixel_and_feetech_sync_writes_equal_the_vendors_sdks() {
    let Some(py) = python() else { return };
    let blob = BlobBytes::Bundled;
    let model = blob.parse().unwrap();
    let (mut dxl, mut fee): (Vec<Packet>, Vec<Packet>) = (Vec::new(), Vec::new());
    let mut ours: Vec<(Bus, Vec<u8>)> = Vec::new();
    for text in [UPPER_BODY_RIG, FULL_BODY_RIG] {
        let rig = Rig::parse(text.as_bytes(), &model).unwrap();
        for on in [true, false] {
            for bus in [Bus::Dynamixel, Bus::Feetech] {
                let items = rig.servos.iter().map(|s| (tedi_sim::servo::channel_u8(s), on as u32)).collect();
                let p = (bus.torque(), 1, items);
                if bus == Bus::Dynamixel {
                    dxl.push(p)
                } else {
                    fee.push(p)
                }
                ours.push((bus, bus::torque_bytes(bus, &rig, on)));
            }
        }
        for pos in positions(&rig, 200) {
            for bus in [Bus::Dynamixel, Bus::Feetech] {
                let (address, len) = bus.goal();
                let items = rig
                    .servos
                    .iter()
                    .zip(&pos)
                    .map(|(s, &p)| (tedi_sim::servo::channel_u8(s), bus::position_step(p, s.direction)))
                    .collect();
                let p = (address, len, items);
                if bus == Bus::Dynamixel {
                    dxl.push(p)
                } else {
                    fee.push(p)
                }
                ours.push((bus, bus::goal_bytes(bus, &rig, &pos)));
            }
        }
    }
    // Values whose bytes hold the header pattern FF FF FD: Dynamixel must stuff them.
    let mut stuffing = Vec::new();
    let mut ours_stuffed = Vec::new();
    for items in [vec![(1u8, 0xFDFF_FF00u32)], vec![(0xFD, 0xFFFF_FDFF), (2, 0xFFFD_FFFF)], vec![(0xFF, 0xFDFF_FFFF)]] {
        stuffing.push((116, 4, items.clone()));
        ours_stuffed.push(bus::dynamixel_sync_write(116, 4, &items));
    }
    let theirs = sdk_bytes(&py, &dxl, &stuffing, &fee);
    // Ours in the script's order: Dynamixel packets, the stuffing cases, Feetech packets.
    let pick = |b: Bus| ours.iter().filter(move |(x, _)| *x == b).map(|(_, v)| v.clone());
    let ours: Vec<Vec<u8>> = pick(Bus::Dynamixel).chain(ours_stuffed).chain(pick(Bus::Feetech)).collect();
    assert_eq!(theirs.len(), ours.len());
    let stuffed = ours.iter().filter(|p| p.windows(4).any(|w| w == [0xFF, 0xFF, 0xFD, 0xFD])).count();
    assert!(stuffed >= 3, "the stuffing cases were not stuffed: {stuffed}");
    for (i, (a, b)) in ours.iter().zip(&theirs).enumerate() {
        assert_eq!(a, b, "packet {i}: TEDi {a:02x?}\nSDK  {b:02x?}");
    }
    println!("{} Dynamixel and {} Feetech packets equal the SDKs' bytes ({stuffed} stuffed)", dxl.len(), fee.len());
}
