//! The live command language: one JSON object a line ([`parse`]), each command checked for
//! every field it takes and every value's range before anything acts on it; a line that
//! cannot be read is refused with what was wrong ([`Refusal`]). The commands and their
//! fields are listed in [`crate::live`], which applies them.

use core::fmt::Write;
use serde::Deserialize;

/// Live guides at once (`guide`, `look` and `rest` share them).
pub const MAX_LIVE_GUIDES: usize = 4;
/// Frames of one path (20 s at 30 fps).
pub const MAX_PATH_FRAMES: usize = 600;
pub const MAX_WAYPOINTS: usize = 16;
pub const MAX_INLINE_JOINTS: usize = 8;
/// The fastest path, metres per second (the dance data stay under 3).
pub const MAX_SPEED_MPS: f32 = 2.0;
pub const DEFAULT_SPEED_MPS: f32 = 0.8;
/// Frames a pose, `joints` or `look` guide is held unless `hold` says.
pub const DEFAULT_HOLD: u32 = 60;
pub const MAX_HOLD: u32 = 900;
/// Frames of a clip guide unless `frames` says.
pub const DEFAULT_CLIP_FRAMES: u32 = 24;
/// How far ahead `at` may reach (a minute at 30 fps).
pub const MAX_AHEAD: u32 = 1800;
/// Frames `rest` takes to reach its pose before holding.
pub const REST_FRAMES: u32 = 30;
/// Frames a `joints` or `look` guide fades in and out over unless `fade` says.
pub const RAMP_FRAMES: u32 = 24;
pub const MAX_FADE: u32 = 120;
/// Frames a `style` switch blends over unless `fade` says (a second at 30 fps).
pub const STYLE_FADE_FRAMES: u32 = 30;
/// The largest style strength (a Q15 weight below 2^16).
pub const MAX_STYLE_STRENGTH: f32 = 1.99;
/// Frames a `track` target is held after its last point unless `hold` says (a second).
pub const TRACK_HOLD: u32 = 30;
/// How far a `gaze` or `track` point may be from the figure, metres.
pub const MAX_POINT_M: f32 = 50.0;
/// The longest line read (longer ones are refused whole).
pub const MAX_LINE: usize = 1024;

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct JointJson<'a> {
    joint: &'a str,
    x: Option<f32>,
    y: Option<f32>,
    z: Option<f32>,
}

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct CommandJson<'a> {
    cmd: &'a str,
    frame: Option<u64>,
    at: Option<u32>,
    hold: Option<u32>,
    fade: Option<u32>,
    clip: Option<&'a str>,
    from: Option<u32>,
    frames: Option<u32>,
    #[serde(borrow)]
    joints: Option<heapless::Vec<JointJson<'a>, MAX_INLINE_JOINTS>>,
    yaw: Option<f32>,
    pitch: Option<f32>,
    points: Option<heapless::Vec<[f32; 2], MAX_WAYPOINTS>>,
    speed: Option<f32>,
    value: Option<u64>,
    name: Option<&'a str>,
    strength: Option<f32>,
    x: Option<f32>,
    y: Option<f32>,
    z: Option<f32>,
}

/// One joint's rotation of a `joints` guide, degrees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointRotation<'a> {
    pub joint: &'a str,
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Command<'a> {
    Clip {
        clip: &'a str,
        from: u32,
        frames: u32,
        at: Option<u32>,
    },
    Joints {
        joints: heapless::Vec<JointRotation<'a>, MAX_INLINE_JOINTS>,
        hold: u32,
        fade: u32,
        at: Option<u32>,
    },
    Look {
        yaw: f32,
        pitch: f32,
        hold: u32,
        fade: u32,
        at: Option<u32>,
    },
    /// A point to look at (`x`, `y`, `z`), metres in the figure's frame (x to its left, y up, z ahead, from
    /// the floor under its root).
    Gaze {
        point: [f32; 3],
        hold: u32,
        fade: u32,
        at: Option<u32>,
    },
    /// One point of a moving target (as `gaze`), followed by the attention overlay alone,
    /// held `hold` frames after it unless another point comes.
    Track {
        point: [f32; 3],
        hold: u32,
    },
    Path {
        points: heapless::Vec<[f32; 2], MAX_WAYPOINTS>,
        speed: f32,
    },
    Home,
    Rest,
    Resume,
    Seed(u64),
    Status,
    /// A style of the blob's table by name, blended in over `fade` frames, at `strength` (1:
    /// as trained; up to 1.99, further from "any").
    Style {
        name: &'a str,
        fade: u32,
        strength: f32,
    },
}

impl Command<'_> {
    pub fn name(&self) -> &'static str {
        match self {
            Command::Clip { .. } | Command::Joints { .. } => "guide",
            Command::Look { .. } => "look",
            Command::Gaze { .. } => "gaze",
            Command::Track { .. } => "track",
            Command::Path { .. } => "path",
            Command::Home => "home",
            Command::Rest => "rest",
            Command::Resume => "resume",
            Command::Seed(_) => "seed",
            Command::Status => "status",
            Command::Style { .. } => "style",
        }
    }
}

/// A parsed line: the command, and the output frame a script issues it at.
#[derive(Clone, Debug, PartialEq)]
pub struct Parsed<'a> {
    pub frame: Option<u64>,
    pub command: Command<'a>,
}

/// Why a line was refused: `command` (when known) and the problem, with the offending name
/// where there is one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Refusal<'a> {
    pub command: &'a str,
    pub problem: &'static str,
    pub name: Option<&'a str>,
}

impl core::fmt::Display for Refusal<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if !self.command.is_empty() {
            write!(f, "{}: ", self.command)?;
        }
        f.write_str(self.problem)?;
        if let Some(n) = self.name {
            // Names come from the line: only plain characters are echoed.
            f.write_str(" '")?;
            for c in n.chars().take(40) {
                f.write_char(if c.is_ascii_alphanumeric() || "_-.".contains(c) { c } else { '?' })?;
            }
            f.write_str("'")?;
        }
        Ok(())
    }
}

fn refuse<'a>(command: &'a str, problem: &'static str) -> Refusal<'a> {
    Refusal { command, problem, name: None }
}

/// The first top-level key of a flat JSON object that `known` does not list (serde-json-core
/// says only that a field is unknown, not which).
fn unknown_key<'a>(line: &'a str, known: &[&str]) -> Option<&'a str> {
    let b = line.as_bytes();
    let (mut depth, mut i) = (0i32, 0usize);
    let mut expect_key = false;
    while let Some(&c) = b.get(i) {
        match c {
            b'{' | b'[' => {
                depth += 1;
                expect_key = c == b'{' && depth == 1;
            }
            b'}' | b']' => depth -= 1,
            b',' if depth == 1 => expect_key = true,
            b'"' => {
                let start = i + 1;
                let mut j = start;
                while let Some(&d) = b.get(j) {
                    if d == b'"' {
                        break;
                    }
                    j += if d == b'\\' { 2 } else { 1 };
                }
                let s = line.get(start..j.min(line.len())).unwrap_or("");
                if depth == 1 && expect_key && !known.contains(&s) {
                    return Some(s);
                }
                expect_key = false;
                i = j;
            }
            _ => {}
        }
        i += 1;
    }
    None
}

const KEYS: [&str; 19] = [
    "cmd", "frame", "at", "hold", "fade", "clip", "from", "frames", "joints", "yaw", "pitch", "points", "speed",
    "value", "name", "strength", "x", "y", "z",
];

/// Parses one command line (without its newline).
///
/// # Errors
/// A [`Refusal`] naming the command (when it could be read) and the field or value.
pub fn parse(line: &str) -> Result<Parsed<'_>, Refusal<'_>> {
    if line.len() > MAX_LINE {
        return Err(refuse("", "line longer than 1024 bytes"));
    }
    if !line.trim_start().starts_with('{') && !line.trim().is_empty() {
        return Err(refuse("", "not a JSON object of a command"));
    }
    let j = match serde_json_core::from_str::<CommandJson>(line) {
        Ok((j, _)) => j,
        Err(e) => {
            let name = command_name(line);
            if let Some(k) = unknown_key(line, &KEYS) {
                return Err(Refusal { command: name, problem: "unknown field", name: Some(k) });
            }
            let problem = match e {
                serde_json_core::de::Error::CustomError => {
                    "a field is missing or repeated, a joint entry has an unknown field, or a list is too long"
                }
                serde_json_core::de::Error::InvalidNumber | serde_json_core::de::Error::InvalidType => {
                    "a value has the wrong type or is not a valid number"
                }
                serde_json_core::de::Error::TrailingCharacters => "unexpected text after the command object",
                serde_json_core::de::Error::EofWhileParsingObject
                | serde_json_core::de::Error::EofWhileParsingList
                | serde_json_core::de::Error::EofWhileParsingString
                | serde_json_core::de::Error::EofWhileParsingNumber
                | serde_json_core::de::Error::EofWhileParsingValue => "the line ends inside the object",
                _ => "not a JSON object of a command",
            };
            return Err(refuse(name, problem));
        }
    };
    let cmd = j.cmd;
    let finite = |v: f32, lo: f32, hi: f32, what: &'static str| {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(v)
        } else {
            Err(refuse(cmd, what))
        }
    };
    let hold = match j.hold {
        Some(h) if h == 0 || h > MAX_HOLD => return Err(refuse(cmd, "hold must be 1..=900 frames")),
        Some(h) => h,
        None => DEFAULT_HOLD,
    };
    let fade = match j.fade {
        Some(f) if f > MAX_FADE => return Err(refuse(cmd, "fade must be 0..=120 frames")),
        Some(f) => f,
        None => RAMP_FRAMES,
    };
    if j.at.is_some_and(|a| a > MAX_AHEAD) {
        return Err(refuse(cmd, "at must be at most 1800 frames from now"));
    }
    // Fields another command takes are refused, not ignored.
    let only = |allowed: &[&str]| -> Result<(), Refusal<'_>> {
        let given = [
            ("at", j.at.is_some()),
            ("hold", j.hold.is_some()),
            ("fade", j.fade.is_some()),
            ("clip", j.clip.is_some()),
            ("from", j.from.is_some()),
            ("frames", j.frames.is_some()),
            ("joints", j.joints.is_some()),
            ("yaw", j.yaw.is_some()),
            ("pitch", j.pitch.is_some()),
            ("points", j.points.is_some()),
            ("speed", j.speed.is_some()),
            ("value", j.value.is_some()),
            ("name", j.name.is_some()),
            ("strength", j.strength.is_some()),
            ("x", j.x.is_some()),
            ("y", j.y.is_some()),
            ("z", j.z.is_some()),
        ];
        match given.iter().find(|(k, set)| *set && !allowed.contains(k)) {
            Some((k, _)) => Err(Refusal { command: cmd, problem: "does not take the field", name: Some(k) }),
            None => Ok(()),
        }
    };
    let command = match cmd {
        "guide" => match (j.clip, &j.joints) {
            (Some(clip), None) => {
                only(&["at", "clip", "from", "frames"])?;
                let frames = j.frames.unwrap_or(DEFAULT_CLIP_FRAMES);
                if frames == 0 {
                    return Err(refuse(cmd, "frames must be at least 1"));
                }
                Command::Clip { clip, from: j.from.unwrap_or(0), frames, at: j.at }
            }
            (None, Some(list)) => {
                only(&["at", "hold", "fade", "joints"])?;
                if list.is_empty() {
                    return Err(refuse(cmd, "joints is empty"));
                }
                let mut joints = heapless::Vec::new();
                for r in list {
                    let deg = |v: Option<f32>| {
                        finite(v.unwrap_or(0.0), -180.0, 180.0, "joint angles must be within -180..180 degrees")
                    };
                    let _ = joints.push(JointRotation { joint: r.joint, x: deg(r.x)?, y: deg(r.y)?, z: deg(r.z)? });
                }
                Command::Joints { joints, hold, fade, at: j.at }
            }
            _ => return Err(refuse(cmd, "give either clip or joints")),
        },
        "look" => {
            only(&["at", "hold", "fade", "yaw", "pitch"])?;
            let yaw = finite(j.yaw.unwrap_or(0.0), -180.0, 180.0, "yaw must be within -180..180 degrees")?;
            let pitch = finite(j.pitch.unwrap_or(0.0), -90.0, 90.0, "pitch must be within -90..90 degrees")?;
            if j.yaw.is_none() && j.pitch.is_none() {
                return Err(refuse(cmd, "give yaw, pitch or both"));
            }
            Command::Look { yaw, pitch, hold, fade, at: j.at }
        }
        "gaze" | "track" => {
            only(if cmd == "gaze" { &["at", "hold", "fade", "x", "y", "z"] } else { &["hold", "x", "y", "z"] })?;
            let (Some(x), Some(y), Some(z)) = (j.x, j.y, j.z) else {
                return Err(refuse(cmd, "give the point's x, y and z (metres)"));
            };
            let point = [x, y, z];
            for v in point {
                finite(v, -MAX_POINT_M, MAX_POINT_M, "point must be within 50 m of the figure")?;
            }
            if cmd == "gaze" {
                Command::Gaze { point, hold, fade, at: j.at }
            } else {
                Command::Track { point, hold: j.hold.unwrap_or(TRACK_HOLD) }
            }
        }
        "path" => {
            only(&["points", "speed"])?;
            let Some(points) = j.points else { return Err(refuse(cmd, "points is missing")) };
            if points.is_empty() {
                return Err(refuse(cmd, "points is empty"));
            }
            for p in &points {
                for v in p {
                    finite(*v, -100.0, 100.0, "points must be within 100 m of the figure")?;
                }
            }
            let speed = j.speed.unwrap_or(DEFAULT_SPEED_MPS);
            if !(speed.is_finite() && speed > 0.0) {
                return Err(refuse(cmd, "speed must be above 0 m/s"));
            }
            if speed > MAX_SPEED_MPS {
                return Err(refuse(cmd, "too fast: speed must be at most 2 m/s"));
            }
            Command::Path { points, speed }
        }
        "home" | "rest" | "resume" | "status" => {
            only(&[])?;
            match cmd {
                "home" => Command::Home,
                "rest" => Command::Rest,
                "resume" => Command::Resume,
                _ => Command::Status,
            }
        }
        "seed" => {
            only(&["value"])?;
            Command::Seed(j.value.ok_or(refuse(cmd, "value is missing"))?)
        }
        "style" => {
            only(&["name", "fade", "strength"])?;
            let name = j.name.ok_or(refuse(cmd, "name is missing"))?;
            if name.is_empty() {
                return Err(refuse(cmd, "name is empty"));
            }
            let strength =
                finite(j.strength.unwrap_or(1.0), 0.0, MAX_STYLE_STRENGTH, "strength must be within 0..1.99")?;
            Command::Style { name, fade: j.fade.unwrap_or(STYLE_FADE_FRAMES), strength }
        }
        other => return Err(Refusal { command: "", problem: "unknown command", name: Some(other) }),
    };
    Ok(Parsed { frame: j.frame, command })
}

/// The `cmd` value of a line that did not parse, for its refusal ("" when there is none).
fn command_name(line: &str) -> &str {
    let Some(at) = line.find("\"cmd\"") else { return "" };
    let rest = line.get(at + 5..).unwrap_or("");
    let rest = rest.trim_start().strip_prefix(':').unwrap_or("").trim_start();
    let Some(rest) = rest.strip_prefix('"') else { return "" };
    let name = rest.split('"').next().unwrap_or("");
    if matches!(
        name,
        "guide" | "look" | "gaze" | "track" | "path" | "home" | "rest" | "resume" | "seed" | "status" | "style"
    ) {
        name
    } else {
        ""
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::string::ToString;

    #[test]
    fn every_command_parses() {
        let ok = [
            (r#"{"cmd":"guide","clip":"salsa_09","from":10,"frames":20,"at":40}"#, "guide"),
            (
                r#"{"cmd":"guide","joints":[{"joint":"rShldr","z":80},{"joint":"head","y":-20,"x":5}],"hold":30}"#,
                "guide",
            ),
            (r#"{"cmd":"look","yaw":30}"#, "look"),
            (r#"{"cmd":"gaze","x":0.5,"y":1.6,"z":2.0,"hold":90}"#, "gaze"),
            (r#"{"cmd":"track","x":-1,"y":1.5,"z":3}"#, "track"),
            (r#"{"frame":90,"cmd":"look","pitch":-10,"yaw":-45,"hold":120,"at":30}"#, "look"),
            (r#"{"cmd":"path","points":[[0,1],[1,2.5]],"speed":1.2}"#, "path"),
            (r#"{"cmd":"home"}"#, "home"),
            (r#" {"cmd":"rest"} "#, "rest"),
            (r#"{"cmd":"resume"}"#, "resume"),
            (r#"{"cmd":"seed","value":12345678901}"#, "seed"),
            (r#"{"cmd":"status"}"#, "status"),
            (r#"{"cmd":"style","name":"walk"}"#, "style"),
            (r#"{"cmd":"style","name":"any","fade":0}"#, "style"),
            (r#"{"cmd":"style","name":"athletic","strength":1.5}"#, "style"),
        ];
        for (line, name) in ok {
            let p = parse(line).unwrap_or_else(|e| panic!("{line}: {e}"));
            assert_eq!(p.command.name(), name, "{line}");
        }
        assert_eq!(parse(r#"{"frame":90,"cmd":"home"}"#).unwrap().frame, Some(90));
        assert_eq!(parse(r#"{"cmd":"seed","value":7}"#).unwrap().command, Command::Seed(7));
        assert_eq!(
            parse(r#"{"cmd":"style","name":"walk"}"#).unwrap().command,
            Command::Style { name: "walk", fade: STYLE_FADE_FRAMES, strength: 1.0 }
        );
        match parse(r#"{"cmd":"guide","joints":[{"joint":"rShldr","z":80}]}"#).unwrap().command {
            Command::Joints { joints, hold, fade, at } => {
                assert_eq!((joints.len(), hold, fade, at), (1, DEFAULT_HOLD, RAMP_FRAMES, None));
                assert_eq!(joints[0], JointRotation { joint: "rShldr", x: 0.0, y: 0.0, z: 80.0 });
            }
            c => panic!("{c:?}"),
        }
    }

    #[test]
    fn every_malformed_command_is_refused_with_what_was_wrong() {
        let bad = [
            (r#"{"cmd":"look","yw":30}"#, "look: unknown field 'yw'"),
            (r#"{"cmd":"dance"}"#, "unknown command 'dance'"),
            (r#"{"cmd":"look","yaw":200}"#, "look: yaw must be within -180..180 degrees"),
            (r#"{"cmd":"look","pitch":-95}"#, "look: pitch must be within -90..90 degrees"),
            (r#"{"cmd":"look"}"#, "look: give yaw, pitch or both"),
            (r#"{"cmd":"gaze","x":0,"y":1}"#, "gaze: give the point's x, y and z (metres)"),
            (r#"{"cmd":"gaze","x":0,"y":1,"z":80}"#, "gaze: point must be within 50 m of the figure"),
            (r#"{"cmd":"look","yaw":3,"x":1}"#, "look: does not take the field 'x'"),
            (r#"{"cmd":"track","x":0,"y":1,"z":2,"at":4}"#, "track: does not take the field 'at'"),
            (r#"{"cmd":"track","x":0,"y":1,"z":2,"yaw":4}"#, "track: does not take the field 'yaw'"),
            (r#"{"cmd":"look","yaw":"left"}"#, "look: a value has the wrong type or is not a valid number"),
            (r#"{"cmd":"look","yaw":10,"points":[[0,1]]}"#, "look: does not take the field 'points'"),
            (r#"{"cmd":"path","points":[[0,1]],"speed":3}"#, "path: too fast: speed must be at most 2 m/s"),
            (r#"{"cmd":"path","points":[[0,1]],"speed":0}"#, "path: speed must be above 0 m/s"),
            (r#"{"cmd":"path"}"#, "path: points is missing"),
            (r#"{"cmd":"path","points":[]}"#, "path: points is empty"),
            (r#"{"cmd":"path","points":[[0,500]]}"#, "path: points must be within 100 m of the figure"),
            (r#"{"cmd":"guide"}"#, "guide: give either clip or joints"),
            (r#"{"cmd":"guide","clip":"a","joints":[{"joint":"head"}]}"#, "guide: give either clip or joints"),
            (r#"{"cmd":"guide","clip":"salsa_09","frames":0}"#, "guide: frames must be at least 1"),
            (r#"{"cmd":"guide","joints":[{"joint":"head","w":1}]}"#, "guide: a field is missing or repeated"),
            (
                r#"{"cmd":"guide","joints":[{"joint":"head","x":400}]}"#,
                "guide: joint angles must be within -180..180 degrees",
            ),
            (r#"{"cmd":"look","yaw":10,"hold":0}"#, "look: hold must be 1..=900 frames"),
            (r#"{"cmd":"look","yaw":10,"fade":500}"#, "look: fade must be 0..=120 frames"),
            (r#"{"cmd":"path","points":[[0,1]],"fade":5}"#, "path: does not take the field 'fade'"),
            (r#"{"cmd":"look","yaw":10,"at":5000}"#, "look: at must be at most 1800 frames from now"),
            (r#"{"cmd":"seed"}"#, "seed: value is missing"),
            (r#"{"cmd":"style"}"#, "style: name is missing"),
            (r#"{"cmd":"style","name":""}"#, "style: name is empty"),
            (r#"{"cmd":"style","name":"walk","fade":121}"#, "style: fade must be 0..=120 frames"),
            (r#"{"cmd":"style","name":"walk","hold":5}"#, "style: does not take the field 'hold'"),
            (r#"{"cmd":"style","name":"walk","strength":2.5}"#, "style: strength must be within 0..1.99"),
            (r#"{"cmd":"look","yaw":1,"strength":1}"#, "look: does not take the field 'strength'"),
            (r#"{"cmd":"look","yaw":1,"name":"walk"}"#, "look: does not take the field 'name'"),
            (r#"{"cmd":"home","yaw":3}"#, "home: does not take the field 'yaw'"),
            (r#"{"cmd":"look","yaw":10"#, "look: the line ends inside the object"),
            (r#"{"cmd":"look","yaw":10} x"#, "look: unexpected text after the command object"),
            (r#"[1,2]"#, "not a JSON object of a command"),
            ("", "the line ends inside the object"),
        ];
        for (line, want) in bad {
            let e = parse(line).err().unwrap_or_else(|| panic!("accepted {line}")).to_string();
            assert!(e.starts_with(want), "{line}: {e}");
        }
        let long = std::format!(r#"{{"cmd":"status","pad":"{}"}}"#, "x".repeat(2000));
        assert!(parse(&long).unwrap_err().to_string().contains("longer than 1024"));
    }

    #[test]
    fn unknown_keys_are_found_at_the_top_level_only() {
        assert_eq!(unknown_key(r#"{"cmd":"a","joints":[{"joint":"x","q":1}],"zz":2}"#, &KEYS), Some("zz"));
        assert_eq!(unknown_key(r#"{"cmd":"a","joints":[{"joint":"x","q":1}]}"#, &KEYS), None);
        assert_eq!(unknown_key(r#"{"cmd":"a\"b","w":1}"#, &KEYS), Some("w"));
    }
}
