//! OSC (Open Sound Control 1.0) for the live commands: a packet (a message, or a bundle of
//! them with a time tag) read zero-copy and turned into the JSON command line that
//! [`crate::command::parse`] validates, so both syntaxes share one parser of meaning; and the
//! `/tedi/ok` and `/tedi/error` replies written back.
//!
//! Address space: `/tedi/COMMAND` with the command's positional arguments first, then any
//! optional field as a name/value pair (a string, then its value):
//!
//! | address | positional arguments | example |
//! |---|---|---|
//! | `/tedi/look` | yaw, pitch (numbers) | `/tedi/look 30.0 -10.0 "hold" 90` |
//! | `/tedi/guide` | clip (string) | `/tedi/guide "salsa_09" "frames" 40` |
//! | `/tedi/joints` (a `guide` with `joints`) | joint, x, y, z for each joint (a string, three numbers) | `/tedi/joints "rShldr" 0 0 80 "head" 0 -20 0 "hold" 30` |
//! | `/tedi/path` | x, z, x, z, ... (numbers: the waypoints) | `/tedi/path 0.0 1.5 1.0 2.5 "speed" 1.0` |
//! | `/tedi/seed` | value (an integer) | `/tedi/seed 42` |
//! | `/tedi/style` | name (string) | `/tedi/style "walk" "fade" 45` |
//! | `/tedi/home`, `/tedi/rest`, `/tedi/resume`, `/tedi/status` | | |
//!
//! Arguments may be `i` (int32), `h` (int64), `f` (float32), `d` (float64), `s` (string), `T`
//! and `F` (booleans, as a pair's value). A bundle's elements are read in order (nested up to
//! four deep), each with the bundle's time tag.

use core::fmt::Write;

/// The longest JSON line a message becomes (as [`crate::command::MAX_LINE`]).
pub const MAX_JSON: usize = crate::command::MAX_LINE;
/// Arguments a message may carry.
pub const MAX_ARGS: usize = 40;
/// How deep bundles may nest.
pub const MAX_DEPTH: usize = 4;

/// Why a packet was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OscError {
    /// The bytes end inside an element (what was being read).
    Truncated(&'static str),
    /// Not an OSC message or bundle, or a malformed part of one.
    Malformed(&'static str),
    /// An argument type this reader does not take (its type tag).
    UnsupportedType(u8),
    /// An address outside `/tedi/`, or a `/tedi/` command that does not exist.
    UnknownAddress,
    /// More arguments, nesting or text than the fixed capacities hold.
    TooLarge(&'static str),
}

impl core::fmt::Display for OscError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            OscError::Truncated(what) => write!(f, "OSC packet ends inside {what}"),
            OscError::Malformed(what) => write!(f, "malformed OSC: {what}"),
            OscError::UnsupportedType(t) => write!(f, "OSC argument type '{}' is not taken (i, h, f, d, s, T, F)", *t as char),
            OscError::UnknownAddress => write!(f, "unknown OSC address (the commands are /tedi/look, /tedi/guide, /tedi/joints, /tedi/path, /tedi/home, /tedi/rest, /tedi/resume, /tedi/seed, /tedi/status, /tedi/style)"),
            OscError::TooLarge(what) => write!(f, "OSC {what} too large"),
        }
    }
}

/// One argument.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Arg<'a> {
    Int(i64),
    Float(f64),
    Str(&'a str),
    Bool(bool),
}

/// A message: its address and arguments, and the time tag of the bundle it came in (NTP's 64-bit
/// fixed point: seconds since 1900 in the high word; 1, "immediately", for a message outside a
/// bundle).
#[derive(Clone, Debug, PartialEq)]
pub struct Message<'a> {
    pub address: &'a str,
    pub args: heapless::Vec<Arg<'a>, MAX_ARGS>,
    pub time_tag: u64,
}

/// The OSC string at `at` (NUL-terminated, padded to 4 bytes) and the offset after it.
fn string(b: &[u8], at: usize) -> Result<(&str, usize), OscError> {
    let rest = b.get(at..).ok_or(OscError::Truncated("a string"))?;
    let end = rest.iter().position(|&c| c == 0).ok_or(OscError::Truncated("a string"))?;
    let s = core::str::from_utf8(rest.get(..end).unwrap_or(&[]))
        .map_err(|_| OscError::Malformed("a string is not UTF-8"))?;
    let next = at + (end / 4 + 1) * 4;
    if next > b.len() {
        return Err(OscError::Truncated("a string's padding"));
    }
    Ok((s, next))
}

fn word<const N: usize>(b: &[u8], at: usize, what: &'static str) -> Result<[u8; N], OscError> {
    let mut w = [0u8; N];
    w.copy_from_slice(b.get(at..at + N).ok_or(OscError::Truncated(what))?);
    Ok(w)
}

/// Reads one message.
///
/// # Errors
/// [`OscError`] naming what was wrong.
pub fn parse_message(b: &[u8], time_tag: u64) -> Result<Message<'_>, OscError> {
    let (address, mut at) = string(b, 0)?;
    if !address.starts_with('/') {
        return Err(OscError::Malformed("an address must start with '/'"));
    }
    let (tags, next) = if at < b.len() { string(b, at)? } else { (",", at) };
    at = next;
    let tags = tags.strip_prefix(',').ok_or(OscError::Malformed("the type tags must start with ','"))?;
    let mut args = heapless::Vec::new();
    for t in tags.bytes() {
        let arg = match t {
            b'i' => {
                let v = i32::from_be_bytes(word(b, at, "an int32")?);
                at += 4;
                Arg::Int(v as i64)
            }
            b'h' => {
                let v = i64::from_be_bytes(word(b, at, "an int64")?);
                at += 8;
                Arg::Int(v)
            }
            b'f' => {
                let v = f32::from_be_bytes(word(b, at, "a float32")?);
                at += 4;
                Arg::Float(v as f64)
            }
            b'd' => {
                let v = f64::from_be_bytes(word(b, at, "a float64")?);
                at += 8;
                Arg::Float(v)
            }
            b's' => {
                let (s, next) = string(b, at)?;
                at = next;
                Arg::Str(s)
            }
            b'T' => Arg::Bool(true),
            b'F' => Arg::Bool(false),
            other => return Err(OscError::UnsupportedType(other)),
        };
        args.push(arg).map_err(|_| OscError::TooLarge("argument list"))?;
    }
    if at != b.len() {
        return Err(OscError::Malformed("bytes after the last argument"));
    }
    Ok(Message { address, args, time_tag })
}

/// Every message of a packet (a message, or a bundle's elements in order), each to `each`.
///
/// # Errors
/// [`OscError`] naming what was wrong; messages before the bad part have been handed over.
pub fn parse_packet<'a>(b: &'a [u8], each: &mut dyn FnMut(Message<'a>)) -> Result<(), OscError> {
    packet(b, 1, 0, each)
}

fn packet<'a>(b: &'a [u8], tag: u64, depth: usize, each: &mut dyn FnMut(Message<'a>)) -> Result<(), OscError> {
    if b.len() % 4 != 0 {
        return Err(OscError::Malformed("a packet's size must be a multiple of 4"));
    }
    if !b.starts_with(b"#bundle\0") {
        each(parse_message(b, tag)?);
        return Ok(());
    }
    if depth >= MAX_DEPTH {
        return Err(OscError::TooLarge("bundle nesting"));
    }
    let tag = u64::from_be_bytes(word(b, 8, "a bundle's time tag")?);
    let mut at = 16;
    while at < b.len() {
        let size = u32::from_be_bytes(word(b, at, "a bundle element's size")?) as usize;
        let end = (at + 4).checked_add(size).ok_or(OscError::Truncated("a bundle element"))?;
        let body = b.get(at + 4..end).ok_or(OscError::Truncated("a bundle element"))?;
        packet(body, tag, depth + 1, each)?;
        at = end;
    }
    Ok(())
}

/// The positional fields of each command (after `/tedi/`), in order.
fn positional(cmd: &str) -> Option<&'static [&'static str]> {
    Some(match cmd {
        "look" => &["yaw", "pitch"],
        "guide" => &["clip"],
        "seed" => &["value"],
        "style" => &["name"],
        "gaze" | "track" => &["x", "y", "z"],
        "path" | "home" | "rest" | "resume" | "status" | "joints" => &[],
        _ => return None,
    })
}

fn value(out: &mut heapless::String<MAX_JSON>, a: &Arg) -> Result<(), OscError> {
    let full = OscError::TooLarge("command text");
    match a {
        Arg::Int(v) => write!(out, "{v}").map_err(|_| full),
        // Finite values only: JSON has no inf or NaN (the parser would refuse the line anyway).
        Arg::Float(v) if v.is_finite() => write!(out, "{v}").map_err(|_| full),
        Arg::Float(_) => Err(OscError::Malformed("a number that is not finite")),
        Arg::Bool(v) => write!(out, "{v}").map_err(|_| full),
        Arg::Str(s) => {
            if s.chars().any(|c| c == '"' || c == '\\' || c.is_control()) {
                return Err(OscError::Malformed("a string with a quote, backslash or control character"));
            }
            write!(out, "\"{s}\"").map_err(|_| full)
        }
    }
}

/// The JSON command line of a `/tedi/` message, for [`crate::command::parse`].
///
/// # Errors
/// [`OscError::UnknownAddress`], a malformed name/value pair, or a line too long.
pub fn to_json(m: &Message) -> Result<heapless::String<MAX_JSON>, OscError> {
    let cmd = m.address.strip_prefix("/tedi/").ok_or(OscError::UnknownAddress)?;
    let fields = positional(cmd).ok_or(OscError::UnknownAddress)?;
    let full = OscError::TooLarge("command text");
    let mut out: heapless::String<MAX_JSON> = heapless::String::new();
    // `/tedi/joints` is the `guide` with `joints`: (name, x, y, z) for each joint.
    write!(out, "{{\"cmd\":\"{}\"", if cmd == "joints" { "guide" } else { cmd }).map_err(|_| full)?;
    let mut args = m.args.iter().peekable();
    let number = |a: &&Arg| matches!(a, Arg::Int(_) | Arg::Float(_));
    if cmd == "joints" {
        out.push_str(",\"joints\":[").map_err(|_| full)?;
        let mut n = 0;
        // A joint's name is followed by numbers; a field name by its one value.
        while let Some(Arg::Str(name)) = args.peek().copied() {
            let mut ahead = args.clone();
            ahead.next();
            let angles: heapless::Vec<&Arg, 3> = ahead.take_while(number).take(3).collect();
            if angles.len() < 3 {
                break;
            }
            args.next();
            write!(out, "{}{{\"joint\":", if n == 0 { "" } else { "," }).map_err(|_| full)?;
            value(&mut out, &Arg::Str(name))?;
            for (axis, a) in ["x", "y", "z"].iter().zip(angles) {
                write!(out, ",\"{axis}\":").map_err(|_| full)?;
                value(&mut out, a)?;
                args.next();
            }
            out.push('}').map_err(|_| full)?;
            n += 1;
        }
        out.push(']').map_err(|_| full)?;
    }
    if cmd == "path" {
        out.push_str(",\"points\":[").map_err(|_| full)?;
        let mut first = true;
        while let Some(x) = args.next_if(number) {
            let z = args.next_if(number).ok_or(OscError::Malformed("/tedi/path takes x, z pairs"))?;
            out.push_str(if first { "[" } else { ",[" }).map_err(|_| full)?;
            value(&mut out, x)?;
            out.push(',').map_err(|_| full)?;
            value(&mut out, z)?;
            out.push(']').map_err(|_| full)?;
            first = false;
        }
        out.push(']').map_err(|_| full)?;
    }
    for f in fields {
        // Positionals are numbers but for a clip's and a style's name: a string where a number
        // goes starts the name/value pairs.
        let takes_text = matches!(*f, "clip" | "name");
        match args.peek() {
            Some(Arg::Str(_)) if !takes_text => break,
            Some(a) => {
                write!(out, ",\"{f}\":").map_err(|_| full)?;
                value(&mut out, a)?;
                args.next();
            }
            None => break,
        }
    }
    while let Some(a) = args.next() {
        let Arg::Str(name) = a else {
            return Err(OscError::Malformed("an optional field must be a name (a string) and its value"));
        };
        if !name.chars().all(|c| c.is_ascii_lowercase() || c == '_') || name.is_empty() {
            return Err(OscError::Malformed("a field name must be lower-case letters"));
        }
        let v = args.next().ok_or(OscError::Malformed("a field name without its value"))?;
        write!(out, ",\"{name}\":").map_err(|_| full)?;
        value(&mut out, v)?;
    }
    out.push('}').map_err(|_| full)?;
    Ok(out)
}

/// Writes the reply message `/tedi/ok s` (or `/tedi/error s`) carrying `text` into `out`;
/// returns its length (`None` when `out` is too small).
pub fn reply(ok: bool, text: &str, out: &mut [u8]) -> Option<usize> {
    let address: &[u8] = if ok { b"/tedi/ok" } else { b"/tedi/error" };
    let mut at = 0;
    let mut put = |bytes: &[u8], out: &mut [u8]| -> Option<()> {
        let padded = (bytes.len() / 4 + 1) * 4;
        let dst = out.get_mut(at..at + padded)?;
        dst.fill(0);
        dst.get_mut(..bytes.len())?.copy_from_slice(bytes);
        at += padded;
        Some(())
    };
    put(address, out)?;
    put(b",s", out)?;
    put(text.as_bytes(), out)?;
    Some(at)
}

/// An argument [`Writer::message`] writes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Out<'a> {
    Int(i32),
    Float(f32),
    Str(&'a str),
}

/// Writes OSC 1.0 packets into a buffer: one message, or a bundle of them (each element's
/// size before it). Every string is padded with zeros to a multiple of 4 bytes, every number
/// big-endian. [`Writer::finish`] is `None` when the buffer was too small.
pub struct Writer<'b> {
    buf: &'b mut [u8],
    at: usize,
    ok: bool,
    bundle: bool,
}

impl<'b> Writer<'b> {
    pub fn new(buf: &'b mut [u8]) -> Writer<'b> {
        Writer { buf, at: 0, ok: true, bundle: false }
    }

    fn put(&mut self, bytes: &[u8]) {
        match self.buf.get_mut(self.at..self.at + bytes.len()) {
            Some(d) if self.ok => d.copy_from_slice(bytes),
            _ => self.ok = false,
        }
        self.at += bytes.len();
    }

    fn put_str(&mut self, s: &[u8]) {
        self.put(s);
        let pad = 4 - s.len() % 4;
        self.put([0u8; 4].get(..pad).unwrap_or(&[]));
    }

    /// Starts a bundle with time tag `tag` (1: at once); the messages after it are its elements.
    pub fn bundle(&mut self, tag: u64) {
        self.put(b"#bundle\0");
        self.put(&tag.to_be_bytes());
        self.bundle = true;
    }

    /// One message: `address`, then `args` in order.
    pub fn message(&mut self, address: &str, args: &[Out]) {
        let size_at = self.at;
        if self.bundle {
            self.put(&[0; 4]);
        }
        let start = self.at;
        self.put_str(address.as_bytes());
        let mut tags: heapless::Vec<u8, 64> = heapless::Vec::new();
        let _ = tags.push(b',');
        for a in args {
            let t = match a {
                Out::Int(_) => b'i',
                Out::Float(_) => b'f',
                Out::Str(_) => b's',
            };
            self.ok &= tags.push(t).is_ok();
        }
        self.put_str(&tags);
        for a in args {
            match a {
                Out::Int(v) => self.put(&v.to_be_bytes()),
                Out::Float(v) => self.put(&v.to_be_bytes()),
                Out::Str(v) => self.put_str(v.as_bytes()),
            }
        }
        if self.bundle {
            let size = ((self.at - start) as u32).to_be_bytes();
            if let Some(d) = self.buf.get_mut(size_at..size_at + 4) {
                d.copy_from_slice(&size);
            }
        }
    }

    /// The packet's length.
    pub fn finish(self) -> Option<usize> {
        self.ok.then_some(self.at)
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    #[test]
    fn what_the_writer_writes_the_reader_reads_back() {
        let mut buf = [0u8; 256];
        let mut w = Writer::new(&mut buf);
        w.bundle(1);
        w.message("/tedi/frame", &[Out::Int(7), Out::Float(0.25)]);
        w.message("/tedi/joint/head", &[Out::Float(1.0), Out::Float(-0.5), Out::Str("x")]);
        let n = w.finish().unwrap();
        let mut got = Vec::new();
        parse_packet(&buf[..n], &mut |m| got.push((m.address.into(), m.args.iter().cloned().collect::<Vec<Arg>>())))
            .unwrap();
        let got: Vec<(std::string::String, Vec<Arg>)> = got;
        assert_eq!(got[0], ("/tedi/frame".into(), std::vec![Arg::Int(7), Arg::Float(0.25)]));
        assert_eq!(got[1], ("/tedi/joint/head".into(), std::vec![Arg::Float(1.0), Arg::Float(-0.5), Arg::Str("x")]));
        // Too small a buffer: refused, not cut.
        let mut small = [0u8; 20];
        let mut w = Writer::new(&mut small);
        w.message("/tedi/frame", &[Out::Int(7), Out::Float(0.25)]);
        assert_eq!(w.finish(), None);
    }

    /// A message as OSC bytes (the tests' own writer; the interoperability test against
    /// python-osc is `tests/tests/osc.rs`).
    fn message(address: &str, tags: &str, args: &[u8]) -> Vec<u8> {
        let mut b = Vec::new();
        for s in [address, tags] {
            b.extend_from_slice(s.as_bytes());
            b.resize((b.len() / 4 + 1) * 4, 0);
        }
        b.extend_from_slice(args);
        b
    }

    #[test]
    fn a_message_becomes_its_json_line() {
        let mut args = Vec::new();
        args.extend_from_slice(&30f32.to_be_bytes());
        args.extend_from_slice(b"hold\0\0\0\0");
        args.extend_from_slice(&90i32.to_be_bytes());
        let b = message("/tedi/look", ",fsi", &args);
        let m = parse_message(&b, 1).unwrap();
        assert_eq!(to_json(&m).unwrap().as_str(), r#"{"cmd":"look","yaw":30,"hold":90}"#);
        crate::command::parse(to_json(&m).unwrap().as_str()).unwrap();
        assert_eq!(
            parse_message(&message("/tedi/home", ",", &[]), 1).map(|m| to_json(&m).unwrap()).unwrap().as_str(),
            r#"{"cmd":"home"}"#
        );
        assert_eq!(parse_message(&message("/tedi/look", ",b", &[0, 0, 0, 0]), 1), Err(OscError::UnsupportedType(b'b')));
        assert_eq!(to_json(&parse_message(&message("/other", ",", &[]), 1).unwrap()), Err(OscError::UnknownAddress));
        // A joints guide: (name, x, y, z) groups, then name/value pairs.
        let mut args = Vec::new();
        args.extend_from_slice(b"rShldr\0\0");
        for v in [0i32, 0, 80] {
            args.extend_from_slice(&v.to_be_bytes());
        }
        args.extend_from_slice(b"hold\0\0\0\0");
        args.extend_from_slice(&30i32.to_be_bytes());
        let bytes = message("/tedi/joints", ",siiisi", &args);
        let m = parse_message(&bytes, 1).unwrap();
        let json = to_json(&m).unwrap();
        assert_eq!(json.as_str(), r#"{"cmd":"guide","joints":[{"joint":"rShldr","x":0,"y":0,"z":80}],"hold":30}"#);
        crate::command::parse(json.as_str()).unwrap();
        // A track point: x, y, z.
        let mut args = Vec::new();
        for v in [1.5f32, 1.25, 2.0] {
            args.extend_from_slice(&v.to_be_bytes());
        }
        let json = to_json(&parse_message(&message("/tedi/track", ",fff", &args), 1).unwrap()).unwrap();
        assert_eq!(json.as_str(), r#"{"cmd":"track","x":1.5,"y":1.25,"z":2}"#);
        crate::command::parse(json.as_str()).unwrap();
        // Without its z: refused by the command's own check.
        let bytes = message("/tedi/gaze", ",ff", &args[..8]);
        let json = to_json(&parse_message(&bytes, 1).unwrap()).unwrap();
        assert!(crate::command::parse(json.as_str()).is_err());
    }

    #[test]
    fn no_bytes_make_the_reader_panic() {
        let mut s = 0x9E37_79B9u32;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            s
        };
        let seeds =
            [message("/tedi/look", ",ff", &[0; 8]), b"#bundle\0\0\0\0\0\0\0\0\x01\0\0\0\x0c/a\0\0,\0\0\0".to_vec()];
        for i in 0..20_000 {
            let mut b = seeds[i % 2].clone();
            for _ in 0..(next() % 4) {
                let k = next() as usize % b.len();
                b[k] = next() as u8;
            }
            b.truncate(next() as usize % (b.len() + 1));
            let _ = parse_packet(&b, &mut |m| {
                let _ = to_json(&m);
            });
        }
    }
}
