//! Tools for makers writing a rig: `tedi-sim joints` (what a servo can follow) and `tedi-sim
//! rig check` (how a rig maps, and how often a minute of the default stream hits its limits,
//! as the model streams unaware of the rig and with rig-aware sampling).

use crate::model::BlobBytes;
use crate::stream::{rig_json, run, StreamOptions};
use anyhow::Result;
use std::fmt::Write as _;
use std::path::Path;
use std::sync::atomic::AtomicBool;

/// The model's joints: index, name and parent, the names a rig's `joint` field takes.
pub fn joints(model: Option<&Path>) -> Result<String> {
    let blob = BlobBytes::load(model)?;
    let m = blob.parse()?;
    let mut s = String::new();
    writeln!(
        s,
        "{} joints (a rig servo follows the twist of one joint's local rotation about its x, y or z axis):",
        m.joints.len()
    )?;
    for (i, j) in m.joints.iter().enumerate() {
        let parent = usize::try_from(j.parent).ok().and_then(|p| m.joints.get(p)).map_or("-", |p| p.name());
        writeln!(s, "{i:3}  {:<12} parent {parent}", j.name())?;
    }
    match &m.styles {
        Some(t) => {
            let names: Vec<&str> = t.names().collect();
            writeln!(s, "styles (--style, the live style command): {}", names.join(", "))?;
        }
        None => writeln!(s, "styles: none (this model has no style input; only any)")?,
    }
    Ok(s)
}

/// Quarter-microseconds to microseconds.
fn us(q: u16) -> f64 {
    q as f64 / 4.0
}

/// A rig's mapping servo by servo and the limit hits and pulse clamps of `frames` frames of
/// the model's stream (B = 4, seed 1, the first primer) through it with virtual servos: the
/// stream unaware of the rig, then with rig-aware sampling (the hits it leaves).
pub fn check(rig: Option<&str>, model: Option<&Path>, frames: usize) -> Result<String> {
    let text = rig_json(rig)?;
    let blob = BlobBytes::load(model)?;
    let m = blob.parse()?;
    let r = crate::rig_check::parse_rig(&text, rig.unwrap_or("upper-body"), &m)?;
    let out = std::env::temp_dir().join(format!("tedi-sim-rig-check-stream-{}", std::process::id()));
    let servos_of = |rig_limits: bool| -> Result<crate::stream::ServoReport> {
        let opts = StreamOptions {
            out: out.clone(),
            frames,
            rig: Some(rig.unwrap_or("upper-body").to_string()),
            servo: Some("sim".into()),
            model: model.map(Path::to_path_buf),
            block: m.schedule_for_block(4).ok().map(|_| 4),
            progress: false,
            pictures: false,
            rig_limits,
            ..Default::default()
        };
        let report = run(&opts, &AtomicBool::new(false));
        let _ = std::fs::remove_dir_all(&out);
        report?.servo.ok_or_else(|| anyhow::anyhow!("the stream drove no servos"))
    };
    let servo = servos_of(false)?;
    let aware = servos_of(true)?;
    let q16 = |v: i64| v as f64 / 65536.0;
    let mut s = String::new();
    writeln!(s, "rig \"{}\": {} servos at {} Hz, watchdog {} ms", r.name, r.servos.len(), r.update_hz, r.watchdog_ms)?;
    writeln!(
        s,
        "{:>2} {:<18} {:>3} {:<10} {:>4} {:>6} {:>7}  {:>15}  {:>22}  {:>8} {:>9}  over {frames} frames: limit hits, pulse clamps; limit hits rig-aware",
        "#", "name", "ch", "joint", "axis", "gain", "offset", "soft limits deg", "pulse us at min/0/max", "deg/s", "deg/s^2"
    )?;
    for (i, sv) in r.servos.iter().enumerate() {
        let joint = m.joints.get(sv.joint).map_or("?", |j| j.name());
        let (lo, _) = r.pulse(i, sv.min);
        let (mid, _) = r.pulse(i, 0);
        let (hi, _) = r.pulse(i, sv.max);
        let rate = r.update_hz as f64;
        writeln!(
            s,
            "{i:>2} {:<18} {:>3} {joint:<10} {:>4} {:>6.2} {:>7.1}  {:>7.1}..{:<7.1}  {:>6.0}/{:>6.0}/{:<8.0}  {:>8.0} {:>9.0}  {:>8} {:>6} {:>6}",
            sv.name,
            sv.channel,
            format!("{:?}", sv.axis).to_lowercase(),
            q16(sv.gain),
            q16(sv.offset),
            q16(sv.min),
            q16(sv.max),
            us(lo),
            us(mid),
            us(hi),
            q16(sv.max_speed) * rate,
            q16(sv.max_accel) * rate * rate,
            servo.limit_hits.get(i).copied().unwrap_or(0),
            servo.pulse_clamps.get(i).copied().unwrap_or(0),
            aware.limit_hits.get(i).copied().unwrap_or(0),
        )?;
    }
    let hits: u32 = servo.limit_hits.iter().sum();
    writeln!(
        s,
        "{} ticks: {hits} limit hits ({:.1}% of servo ticks), {} pulse clamps; positions inside the soft limits: {}",
        servo.ticks,
        100.0 * hits as f64 / (servo.ticks as f64 * r.servos.len().max(1) as f64).max(1.0),
        servo.pulse_clamps.iter().sum::<u32>(),
        servo.positions_in_limits
    )?;
    writeln!(
        s,
        "rig-aware sampling (`tedi-sim stream`'s default with a rig): {} limit hits, {} pulse clamps",
        aware.limit_hits.iter().sum::<u32>(),
        aware.pulse_clamps.iter().sum::<u32>()
    )?;
    // A clamped pulse means the pulse range cannot reach an angle the rig allows: an error
    // (the loader refuses such rigs before this, so it cannot happen through it).
    let clamps: u32 = servo.pulse_clamps.iter().chain(&aware.pulse_clamps).sum();
    if clamps > 0 {
        anyhow::bail!("{s}error: {clamps} pulse clamps: a servo's pulse range does not cover its angle limits");
    }
    Ok(s)
}
