//! The attention overlay on the bundled model: how a rig shares a turn, the servos' own
//! `attention` shares and their refusals, and a turn on emitted frames (exact twists, limits).

use tedi_core::attention::{Attention, Shares};
use tedi_core::blob::Model;
use tedi_core::decode::Decoder;
use tedi_core::limits::JointLimits;
use tedi_core::rig::{twist_deg, Axis, Rig, DEGREE};
use tedi_core::stream::{Primer, Streamer};

const BLOB: &[u8] = include_bytes!("../../models/default/model.tedi");

fn model() -> Model<'static> {
    // The blob's parser wants 4-byte alignment: a copy in words.
    let mut w = vec![0u32; BLOB.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut w)[..BLOB.len()].copy_from_slice(BLOB);
    let w: &'static [u32] = Box::leak(w.into_boxed_slice());
    Model::parse(&bytemuck::cast_slice::<u32, u8>(w)[..BLOB.len()]).unwrap()
}

fn joint(m: &Model, name: &str) -> usize {
    m.joints.iter().position(|j| j.name() == name).unwrap()
}

const SERVO: &str = r#""min_deg": -60, "max_deg": 60, "max_speed_dps": 300, "max_accel_dps2": 3000, "min_us": 1000, "max_us": 2000, "center_us": 1500, "us_per_deg": 10"#;

fn rig_with(servos: &[(&str, &str, &str, Option<f32>)]) -> String {
    let list: Vec<String> = servos
        .iter()
        .enumerate()
        .map(|(i, (name, j, axis, share))| {
            let share = share.map(|s| format!(", \"attention\": {s}")).unwrap_or_default();
            format!(
                "{{\"name\": \"{name}\", \"channel\": {i}, \"joint\": \"{j}\", \"axis\": \"{axis}\", {SERVO}{share}}}"
            )
        })
        .collect();
    format!("{{\"name\": \"t\", \"servos\": [{}]}}", list.join(", "))
}

#[test]
fn a_rig_shares_a_turn_over_the_joints_it_turns_or_as_its_servos_say() {
    let m = model();
    let (chest, neck, head) = (joint(&m, "chest"), joint(&m, "neck"), joint(&m, "head"));
    let shares = |s: &Shares| s.iter().map(|x| (x.joint, x.yaw, x.pitch)).collect::<Vec<_>>();
    // The default split on the model.
    let d = Shares::default_for(&m);
    assert_eq!(shares(&d), vec![(chest, 3277, 0), (neck, 6554, 13_107), (head, 22_937, 19_661)]);
    // A head pan and a neck tilt: the yaw all on the head (chest and neck have no y servo);
    // the pitch as the default (the neck has its x servo; the head, last, keeps its share).
    let json = rig_with(&[("pan", "head", "y", None), ("tilt", "neck", "x", None)]);
    let rig = Rig::parse(json.as_bytes(), &m).unwrap();
    let s = Shares::for_rig(&rig, &m);
    assert_eq!(shares(&s), vec![(chest, 0, 0), (neck, 0, 13_107), (head, 32_768, 19_661)]);
    // Servos that give shares: exactly those on their axis; the other axis by default (no x
    // servo here: the pitch goes up to the head).
    let json = rig_with(&[("pan", "head", "y", Some(0.75)), ("twist", "abdomen", "y", Some(0.25))]);
    let rig = Rig::parse(json.as_bytes(), &m).unwrap();
    let s = Shares::for_rig(&rig, &m);
    let abdomen = joint(&m, "abdomen");
    assert_eq!(shares(&s), vec![(head, 24_576, 32_768), (abdomen, 8_192, 0)]);
    // Refusals, by field.
    for (servos, what) in [
        (vec![("pan", "head", "y", Some(0.5))], "attention (each axis's shares sum to 1)"),
        (vec![("roll", "head", "z", Some(1.0))], "attention (0..1, an x or y servo"),
        (vec![("pan", "head", "y", Some(1.5))], "attention (0..1"),
    ] {
        let json = rig_with(&servos);
        let e = Rig::parse(json.as_bytes(), &m).unwrap_err().to_string();
        assert!(e.contains(what), "{e}");
    }
}

#[test]
fn a_held_turn_sets_the_shared_twists_exactly_and_the_limits_hold() {
    let m = model();
    let mut arena = vec![0i16; Streamer::arena_len(&m)];
    let mut st = Streamer::new(&m, m.schedule_for_block(4).unwrap(), &mut arena, Primer::Bundled(0), 1).unwrap();
    let c = m.dims.channels;
    let mut frame = vec![0i16; c];
    st.next_frame(&mut frame).unwrap();
    let head = joint(&m, "head");
    let json = rig_with(&[("pan", "head", "y", None)]);
    let rig = Rig::parse(json.as_bytes(), &m).unwrap();
    let mut a = Attention::new();
    a.set_shares(Shares::for_rig(&rig, &m));
    // Held for ever, looked at long after the turn has settled: the head's yaw is the target.
    a.turn(0, [25 * DEGREE, 0], i64::MAX);
    let mut row = frame.clone();
    assert!(a.apply(&m, 5_000_000, &mut row, &JointLimits::new()));
    let pose = Decoder::new().decode(&m, &row);
    let yaw = twist_deg(&pose.rotations[head], Axis::Y) as f64 / DEGREE as f64;
    assert!((yaw - 25.0).abs() < 0.05, "{yaw}");
    // Only the head's six rotation channels changed.
    let changed: Vec<usize> = (0..c).filter(|&k| row[k] != frame[k]).collect();
    assert!(!changed.is_empty() && changed.len() <= 6, "{changed:?}");
    // Past the pan's 60 degrees: kept inside by the projection.
    let limits = JointLimits::from_rig(&rig, &m, tedi_core::limits::DEFAULT_MARGIN);
    let mut b = Attention::new();
    b.set_shares(Shares::for_rig(&rig, &m));
    let (reached, limited) = b.reach([80 * DEGREE, 0], &limits);
    assert!(limited && (reached[0] - 59 * DEGREE - DEGREE / 2).abs() < DEGREE / 10, "{reached:?}");
    b.turn(0, [80 * DEGREE, 0], i64::MAX);
    let mut row = frame.clone();
    b.apply(&m, 5_000_000, &mut row, &limits);
    let yaw = twist_deg(&Decoder::new().decode(&m, &row).rotations[head], Axis::Y) as f64 / DEGREE as f64;
    assert!(yaw <= 60.0 && yaw > 59.0, "{yaw}");
}

#[test]
fn a_gaze_servo_looks_at_once_and_comes_back_to_the_middle_as_the_head_arrives() {
    let m = model();
    let json = rig_with(&[("pan", "head", "y", None), ("eyes", "head", "gaze_y", None)]);
    let rig = Rig::parse(json.as_bytes(), &m).unwrap();
    assert!(rig.servos[1].gaze && !rig.servos[0].gaze);
    // The eyes constrain no joint and take no share.
    assert_eq!(JointLimits::from_rig(&rig, &m, 0).iter().count(), 1);
    let mut arena = vec![0i16; Streamer::arena_len(&m)];
    let mut st = Streamer::new(&m, m.schedule_for_block(4).unwrap(), &mut arena, Primer::Bundled(0), 1).unwrap();
    let mut live = tedi_core::live::Live::new();
    live.set_attention(Shares::for_rig(&rig, &m));
    let mut frame = vec![0i16; m.dims.channels];
    let mut dec = Decoder::new();
    let mut eyes = Vec::new();
    let mut tgt = [0i64; 2];
    for f in 0..60 {
        if f == 10 {
            let mut answer = String::new();
            let cmd = tedi_core::live::parse(r#"{"cmd":"look","yaw":30,"hold":200}"#).unwrap();
            assert!(live.handle(&cmd.command, &mut st, &m, &mut answer), "{answer}");
        }
        live.next_frame(&mut st, &m, &mut frame).unwrap();
        let pose = dec.decode(&m, &frame);
        tedi_core::rig::targets_with_gaze(&rig, &pose, live.gaze_lead(), &mut tgt);
        eyes.push(tgt[1] as f64 / DEGREE as f64);
    }
    assert!(eyes[..10].iter().all(|e| *e == 0.0), "{:?}", &eyes[..10]);
    // The frame after the look the eyes are most of the way (the head a few degrees on).
    assert!(eyes[10] > 10.0, "{:?}", &eyes[9..14]);
    let peak = eyes.iter().cloned().fold(f64::MIN, f64::max);
    assert!(peak < 45.0, "{peak}");
    // Back in the middle once the head is there.
    assert!(eyes[30..].iter().all(|e| e.abs() < 1.0), "{:?}", &eyes[25..35]);
    // Refused: a share on a gaze servo, an unknown axis.
    let json = rig_with(&[("eyes", "head", "gaze_y", Some(1.0))]);
    assert!(Rig::parse(json.as_bytes(), &m).unwrap_err().to_string().contains("attention"));
    let json = rig_with(&[("eyes", "head", "gaze_z", None)]);
    assert!(Rig::parse(json.as_bytes(), &m).unwrap_err().to_string().contains("gaze_x or gaze_y"));
}
