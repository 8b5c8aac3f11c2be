//! The host's rig loading: the core's parser (`tedi_core::rig::Rig::parse`, the firmware's)
//! behind a diagnosis that names what a person wiring a figure needs: the file, the servo by
//! index and name, the field, its value and what would be accepted; a JSON syntax error's line
//! and column; an unknown joint with the model's joints. Two rigs the core accepts are refused
//! here too: two servos of one name, and angle limits whose pulses fall outside the servo's
//! pulse range (every tick there would clamp).

use anyhow::{anyhow, bail, Result};
use serde_json::Value;
use tedi_core::blob::Model;
use tedi_core::rig::Rig;
use tedi_core::Error;

/// The integer fields of a servo and their ranges (the core's types: the parser refuses a
/// value outside them only as "a value has the wrong type").
const INTEGER_FIELDS: [(&str, i64, i64); 6] = [
    ("channel", 0, 512),
    ("min_us", 0, 65535),
    ("max_us", 0, 65535),
    ("center_us", 0, 65535),
    ("direction", -1, 1),
    ("dmx_bits", 0, 255),
];

/// Parses `text` (from `label`) for `model` and checks it as the tools require.
///
/// # Errors
/// Every refusal names the file, the servo (index and name), the field, the value and what
/// would be accepted.
pub fn parse_rig<'a>(text: &'a str, label: &str, model: &Model) -> Result<Rig<'a>> {
    let rig = match Rig::parse(text.as_bytes(), model) {
        Ok(r) => r,
        Err(e) => {
            let json: Value = match serde_json::from_str(text) {
                Ok(v) => v,
                // The core names a field it could read; a syntax error gets its place.
                Err(j) if !matches!(e, Error::RigField { .. }) => {
                    bail!("rig {label}: JSON syntax error at line {}, column {}: {j}", j.line(), j.column())
                }
                Err(_) => Value::Null,
            };
            let servos = json.get("servos").and_then(Value::as_array).cloned().unwrap_or_default();
            let who = |i: usize| match servos.get(i).and_then(|s| s.get("name")).and_then(Value::as_str) {
                Some(name) => format!("servo {i} (\"{name}\")"),
                None => format!("servo {i}"),
            };
            return Err(explain(e, label, &servos, model, &who));
        }
    };
    for (i, s) in rig.servos.iter().enumerate() {
        if let Some(j) = rig.servos.iter().take(i).position(|o| o.name == s.name) {
            bail!("rig {label}: servo {i} (\"{}\"): name is also servo {j}'s; each servo needs its own name", s.name);
        }
        // The angle limits' pulses must lie inside the pulse range, else every tick there clamps.
        for (field, deg) in [("min_deg", s.min), ("max_deg", s.max)] {
            let (pulse, clamped) = rig.pulse(i, deg);
            if clamped {
                let want = rig.pulse_unclamped(i, deg);
                bail!(
                    "rig {label}: servo {i} (\"{}\"): {field} {:.1} maps to {:.1} us, outside min_us..max_us {}..{} (clamped to {:.1}); widen the pulse range or narrow the angle limits",
                    s.name,
                    deg as f64 / 65536.0,
                    want as f64 / 4.0,
                    s.min_pulse / 4,
                    s.max_pulse / 4,
                    pulse as f64 / 4.0
                );
            }
        }
    }
    Ok(rig)
}

/// The core's refusal with the values that caused it.
fn explain(e: Error, label: &str, servos: &[Value], model: &Model, who: &dyn Fn(usize) -> String) -> anyhow::Error {
    let values = |i: usize, what: &str| -> String {
        let Some(obj) = servos.get(i).and_then(Value::as_object) else { return String::new() };
        // The fields the message names, in its order.
        let mut shown: Vec<String> = Vec::new();
        for w in what.split(|c: char| !(c.is_alphanumeric() || c == '_')) {
            if let Some(v) = obj.get(w) {
                let line = format!("{w} is {v}");
                if !shown.contains(&line) {
                    shown.push(line);
                }
            }
        }
        if shown.is_empty() {
            String::new()
        } else {
            format!(" ({})", shown.join(", "))
        }
    };
    match e {
        Error::RigUnknownJoint { servo } => {
            let joint = servos.get(servo).and_then(|s| s.get("joint")).map(Value::to_string).unwrap_or_default();
            let joints: Vec<&str> = model.joints.iter().skip(1).map(|j| j.name()).collect();
            anyhow!(
                "rig {label}: {}: joint {joint} is not in the model's skeleton; its joints: {} (`tedi-sim joints`)",
                who(servo),
                joints.join(", ")
            )
        }
        Error::RigValue { servo, what } if servo != usize::MAX => {
            anyhow!("rig {label}: {}: {what}{}", who(servo), values(servo, what))
        }
        Error::RigField { servo, field, problem } if servo != usize::MAX => {
            let f = field.as_str();
            let value = servos.get(servo).and_then(|s| s.get(f)).map(|v| format!(" ({f} is {v})")).unwrap_or_default();
            anyhow!("rig {label}: {}: field \"{field}\" {problem}{value}", who(servo))
        }
        Error::RigJson { problem } if problem.contains("wrong type") => {
            // Which integer field is out of its type's range, or which value is not a number.
            for (i, s) in servos.iter().enumerate() {
                for (field, lo, hi) in INTEGER_FIELDS {
                    if let Some(v) = s.get(field) {
                        if v.as_i64().is_none_or(|n| n < lo || n > hi) {
                            return anyhow!("rig {label}: {}: {field} is {v}, must be an integer {lo}..={hi}", who(i));
                        }
                    }
                }
                if let Some((k, v)) = s.as_object().and_then(|o| {
                    o.iter().find(|(k, v)| !matches!(k.as_str(), "name" | "joint" | "axis") && !v.is_number())
                }) {
                    return anyhow!("rig {label}: {}: {k} is {v}, must be a number", who(i));
                }
            }
            anyhow!("rig {label}: {e}")
        }
        e => anyhow!("rig {label}: {e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> crate::model::BlobBytes {
        crate::model::BlobBytes::Bundled
    }

    fn edited(f: impl Fn(&mut Value)) -> String {
        let mut v: Value = serde_json::from_str(crate::stream::UPPER_BODY_RIG).unwrap();
        f(&mut v);
        v.to_string()
    }

    #[test]
    fn every_refusal_names_the_servo_the_field_and_the_value() {
        let blob = model();
        let m = blob.parse().unwrap();
        let err = |text: String| format!("{:#}", parse_rig(&text, "r.json", &m).map(|_| ()).unwrap_err());
        let name = |v: &Value, i: usize| v["servos"][i]["name"].as_str().unwrap().to_string();
        let base: Value = serde_json::from_str(crate::stream::UPPER_BODY_RIG).unwrap();
        let s2 = name(&base, 2);
        let cases = [
            (
                edited(|v| v["servos"][2]["channel"] = 70_000.into()),
                format!("servo 2 (\"{s2}\"): channel is 70000, must be an integer 0..=512"),
            ),
            (
                edited(|v| v["servos"][2]["joint"] = "elbow_left".into()),
                format!("servo 2 (\"{s2}\"): joint \"elbow_left\" is not in the model's skeleton; its joints: abdomen"),
            ),
            (
                edited(|v| {
                    v["servos"][2]["min_deg"] = 40.into();
                    v["servos"][2]["max_deg"] = (-40).into();
                }),
                format!("servo 2 (\"{s2}\"): min_deg < max_deg, within +-360 (min_deg is 40, max_deg is -40)"),
            ),
            (
                edited(|v| v["servos"][3]["name"] = name(&base, 2).into()),
                format!("servo 3 (\"{s2}\"): name is also servo 2's"),
            ),
            (
                edited(|v| {
                    v["servos"][2]["min_us"] = 1400.into();
                    v["servos"][2]["max_us"] = 1600.into();
                }),
                format!("servo 2 (\"{s2}\"): min_deg"),
            ),
            (
                edited(|v| v["servos"][2]["gain"] = "x".into()),
                format!("servo 2 (\"{s2}\"): field \"gain\" must be a number, not a string (gain is \"x\")"),
            ),
            (
                crate::stream::UPPER_BODY_RIG.replacen("\"channel\": 3,", "\"channel\": 3", 1),
                "r.json: JSON syntax error at line".into(),
            ),
        ];
        for (text, want) in cases {
            let e = err(text);
            assert!(e.contains(&want), "{e}\nwanted: {want}");
            assert!(e.starts_with("rig r.json: "), "{e}");
        }
        parse_rig(crate::stream::UPPER_BODY_RIG, "upper-body", &m).unwrap();
        parse_rig(crate::stream::FULL_BODY_RIG, "full-body-16", &m).unwrap();
    }
}
