//! Hostile inputs (property tests): random bytes, truncations, bit flips, huge numbers, NaN and
//! infinities in text, for every parser a user can feed: BVH, weight blobs, rig JSON,
//! trajectory CSV, servo-link and guide specs, live command lines. Each must return a value or a specific error,
//! never panic; memory stays bounded by the input (no parser trusts a declared count).
//! Every property prints how many inputs it tried.

use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use std::path::Path;
use tedi_core::blob::{crc32, Model};
use tedi_core::blob_write::AlignedBlob;
use tedi_core::rig::Rig;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap()
}

fn fixture_bvh() -> String {
    std::fs::read_to_string(root().join("data/fixtures/cmu/cmu_02_01_walk.bvh")).unwrap()
}

/// Text surgery: truncate, replace a whitespace-separated token, or flip a byte.
#[derive(Clone, Debug)]
enum Edit {
    Truncate(usize),
    Token(usize, &'static str),
    Flip(usize, u8),
}

const NASTY: &[&str] = &[
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e309",
    "-1e400",
    "99999999999999999999999",
    "",
    "{",
    "}",
    "\u{0}",
    "é",
    "0x10",
    "-0",
];

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    prop::collection::vec(
        prop_oneof![
            any::<usize>().prop_map(Edit::Truncate),
            (any::<usize>(), prop::sample::select(NASTY)).prop_map(|(i, t)| Edit::Token(i, t)),
            (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Flip(i, b)),
        ],
        1..4,
    )
}

fn apply(text: &str, edits: &[Edit]) -> String {
    let mut s = text.to_string();
    for e in edits {
        match e {
            Edit::Truncate(i) => {
                let mut n = i % (s.len() + 1);
                while !s.is_char_boundary(n) {
                    n -= 1;
                }
                s.truncate(n);
            }
            Edit::Token(i, t) => {
                let tokens: Vec<&str> = s.split_whitespace().collect();
                if !tokens.is_empty() {
                    let k = i % tokens.len();
                    let mut out = String::new();
                    for (j, tok) in tokens.iter().enumerate() {
                        out.push_str(if j == k { t } else { tok });
                        out.push(if j % 7 == 6 { '\n' } else { ' ' });
                    }
                    s = out;
                }
            }
            Edit::Flip(i, b) => {
                let mut bytes = s.into_bytes();
                if !bytes.is_empty() {
                    let k = i % bytes.len();
                    bytes[k] ^= b | 1;
                }
                s = String::from_utf8_lossy(&bytes).into_owned();
            }
        }
    }
    s
}

fn run(name: &str, cases: u32, f: impl FnOnce(&mut TestRunner) -> Result<(), String>) {
    let mut runner = TestRunner::new(Config { cases, failure_persistence: None, ..Config::default() });
    if let Err(e) = f(&mut runner) {
        panic!("{name}: {e}");
    }
    println!("{name}: {cases} inputs, no panic");
}

#[test]
fn bvh_parser_survives_random_and_mutated_files() {
    let good = fixture_bvh();
    run("BVH mutations", 1500, |r| {
        r.run(&edits(), |e| {
            let text = apply(&good, &e);
            if let Err(err) = tedi_motion::bvh::Bvh::parse(&text) {
                prop_assert!(err.line >= 1 && !err.message.is_empty());
            }
            Ok(())
        })
        .map_err(|e| e.to_string())
    });
    run("BVH random text", 1500, |r| {
        r.run(&"(HIERARCHY|ROOT|JOINT|End Site|OFFSET|CHANNELS|MOTION|Frames:|Frame Time:|[ -~]|\n|\t){0,200}", |t| {
            let _ = tedi_motion::bvh::Bvh::parse(&t);
            Ok(())
        })
        .map_err(|e| e.to_string())
    });
}

fn aligned(bytes: &[u8]) -> AlignedBlob {
    AlignedBlob::new(bytes)
}

#[test]
fn blob_parser_survives_random_bytes_truncation_and_flips() {
    let blob = std::fs::read(root().join("models/default/model.tedi")).unwrap();
    run("blob random bytes", 2000, |r| {
        r.run(&prop::collection::vec(any::<u8>(), 0..300), |b| {
            let w = aligned(&b);
            prop_assert!(Model::parse(w.bytes()).is_err());
            Ok(())
        })
        .map_err(|e| e.to_string())
    });
    run("blob truncations", 300, |r| {
        r.run(&(0..blob.len()), |n| {
            let w = aligned(&blob[..n]);
            prop_assert!(Model::parse(w.bytes()).is_err());
            Ok(())
        })
        .map_err(|e| e.to_string())
    });
    run("blob bit flips (CRC catches)", 300, |r| {
        r.run(&(0..blob.len() * 8), |bit| {
            let mut b = blob.clone();
            b[bit / 8] ^= 1 << (bit % 8);
            let w = aligned(&b);
            prop_assert!(Model::parse(w.bytes()).is_err());
            Ok(())
        })
        .map_err(|e| e.to_string())
    });
    run("blob header flips with a valid CRC", 300, |r| {
        r.run(&(0..64usize * 8), |bit| {
            let mut b = blob.clone();
            b[bit / 8] ^= 1 << (bit % 8);
            let n = b.len();
            let crc = crc32(&b[..n - 4]);
            b[n - 4..].copy_from_slice(&crc.to_le_bytes());
            let w = aligned(&b);
            if let Ok(m) = Model::parse(w.bytes()) {
                // Still consistent: a streamer either refuses or runs.
                let mut arena = vec![0i16; tedi_core::stream::Streamer::arena_len(&m)];
                if let Ok(mut s) =
                    tedi_core::stream::Streamer::new(&m, 0, &mut arena, tedi_core::stream::Primer::Bundled(0), 1)
                {
                    let mut f = vec![0i16; m.dims.channels];
                    let _ = s.next_frame(&mut f);
                }
            }
            Ok(())
        })
        .map_err(|e| e.to_string())
    });
}

#[test]
fn rig_json_survives_mutations() {
    let blob = tedi_sim::model::BlobBytes::Bundled;
    let model = blob.parse().unwrap();
    let good = tedi_sim::stream::UPPER_BODY_RIG;
    run("rig JSON mutations", 3000, |r| {
        r.run(&edits(), |e| {
            let text = apply(good, &e);
            if let Ok(rig) = Rig::parse(text.as_bytes(), &model) {
                // A rig that parses has sane numbers: finite limits in order.
                for s in &rig.servos {
                    prop_assert!(s.min < s.max && s.max_speed > 0 && s.max_accel > 0);
                }
            }
            Ok(())
        })
        .map_err(|e| e.to_string())
    });
}

#[test]
fn trajectory_csv_and_specs_survive_random_text() {
    run("trajectory CSV", 3000, |r| {
        r.run(&"([-0-9.,e]|nan|inf|NaN|1e400|#|\n| ){0,120}", |t| {
            if let Ok(points) = tedi_motion::trajectory::read_trajectory_csv(&t) {
                prop_assert!(points.len() >= 2 && points.iter().all(|(x, z)| x.is_finite() && z.is_finite()));
                let ch = tedi_motion::trajectory::trajectory_root_channels(&points);
                prop_assert!(ch.iter().flatten().all(|v| v.is_finite()));
            }
            Ok(())
        })
        .map_err(|e| e.to_string())
    });
    run("servo link specs", 3000, |r| {
        r.run(&"(sim|maestro|ssc32|pca9685|:|@|/dev/tty|0x|[0-9a-z]){0,12}", |t| {
            let _ = tedi_sim::servo::parse_link(&t);
            Ok(())
        })
        .map_err(|e| e.to_string())
    });
}

/// Live command lines: mutations of every kind of command, each parsed and, where it parses,
/// applied to a running streamer, whose next frames still come; a refusal always names what
/// was wrong, and an applied command is answered with one `ok` line.
#[test]
fn live_commands_survive_mutations() {
    use tedi_core::live::{parse, Live};
    use tedi_core::stream::{Primer, Streamer};
    let good = [
        r#"{"frame": 3, "cmd": "look", "yaw": 40, "pitch": -10, "hold": 30, "fade": 5, "at": 30}"#,
        r#"{"cmd": "guide", "joints": [{"joint": "rShldr", "z": -75}, {"joint": "rForeArm", "y": 40}], "hold": 20}"#,
        r#"{"cmd": "guide", "clip": "salsa_09", "from": 10, "frames": 20, "at": 40}"#,
        r#"{"cmd": "path", "points": [[0.3, 0.8], [0.9, 1.35]], "speed": 1.2}"#,
        r#"{"cmd": "seed", "value": 99}"#,
        r#"{"cmd": "rest"}"#,
    ];
    let blob = aligned(&std::fs::read(root().join("models/default/model.tedi")).unwrap());
    let model = Model::parse(blob.bytes()).unwrap();
    let mut arena = vec![0i16; Streamer::arena_len(&model)];
    // The closure proptest runs is `Fn`: the running state in a cell.
    let st = std::cell::RefCell::new(Streamer::new(&model, 1, &mut arena, Primer::Bundled(0), 1).unwrap());
    let live = std::cell::RefCell::new(Box::new(Live::new()));
    let frame = std::cell::RefCell::new(vec![0i16; model.dims.channels]);
    let counts = std::cell::Cell::new((0u32, 0u32));
    let parsed = std::cell::Cell::new(0u32);
    run("live command mutations", 1500, |r| {
        // One case in three unedited: the controller fills its slots, replaces paths, rests.
        r.run(&(0..good.len(), edits(), 0..3u8), |(i, e, keep)| {
            let line = if keep == 0 { good[i].to_string() } else { apply(good[i], &e) };
            let (mut st, mut live) = (st.borrow_mut(), live.borrow_mut());
            let (mut applied, mut refused) = counts.get();
            let mut answer = String::new();
            match parse(&line) {
                Ok(p) => {
                    parsed.set(parsed.get() + 1);
                    if live.handle(&p.command, &mut st, &model, &mut answer) {
                        prop_assert!(answer.starts_with("{\"ok\""), "{answer}");
                        applied += 1;
                    } else {
                        prop_assert!(answer.starts_with("{\"error\":\"") && answer.len() > 14, "{answer}");
                        refused += 1;
                    }
                    // Out of rest and home again, so the stream keeps moving.
                    if live.mode() != tedi_core::live::Mode::Streaming {
                        let _ = live.handle(&tedi_core::live::Command::Resume, &mut st, &model, &mut String::new());
                    }
                }
                Err(refusal) => {
                    prop_assert!(!refusal.problem.is_empty());
                    Live::refuse(&refusal, &mut answer);
                    prop_assert!(answer.starts_with("{\"error\":\"") && answer.ends_with("\"}\n"), "{answer}");
                    refused += 1;
                }
            }
            counts.set((applied, refused));
            prop_assert!(live.next_frame(&mut st, &model, &mut frame.borrow_mut()).is_ok());
            Ok(())
        })
        .map_err(|e| e.to_string())
    });
    let (applied, refused) = counts.get();
    let parsed = parsed.get();
    println!("{parsed} parsed, {applied} applied, {refused} refused");
    // Both paths taken: lines that parse (and some applied), lines refused.
    assert!(parsed > 300 && applied > 100 && refused > 300, "{parsed} parsed, {applied} applied, {refused} refused");
}
