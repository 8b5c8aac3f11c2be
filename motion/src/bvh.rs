//! A small, strict BVH reader and writer.
//!
//! Accepts what real exporters write: LF or CRLF, tabs or spaces, any channel order, roots and
//! joints with 3 or 6 channels, `End Site` blocks, exponent notation. Everything else is an error
//! that names the (1-based) line and what was expected there; the parser never panics and keeps
//! memory bounded by the input size (the declared frame count is only trusted as far as the
//! lines that follow it).

use std::fmt;

/// Upper bound on joints, so a hostile file cannot make the hierarchy arbitrarily deep or wide
/// before the motion data is seen.
pub const MAX_JOINTS: usize = 1024;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

impl Channel {
    fn parse(s: &str) -> Option<Channel> {
        Some(match s.to_ascii_lowercase().as_str() {
            "xposition" => Channel::Xposition,
            "yposition" => Channel::Yposition,
            "zposition" => Channel::Zposition,
            "xrotation" => Channel::Xrotation,
            "yrotation" => Channel::Yrotation,
            "zrotation" => Channel::Zrotation,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Channel::Xposition => "Xposition",
            Channel::Yposition => "Yposition",
            Channel::Zposition => "Zposition",
            Channel::Xrotation => "Xrotation",
            Channel::Yrotation => "Yrotation",
            Channel::Zrotation => "Zrotation",
        }
    }

    /// Axis index 0..3 and whether it is a rotation channel.
    pub fn axis(self) -> (usize, bool) {
        match self {
            Channel::Xposition => (0, false),
            Channel::Yposition => (1, false),
            Channel::Zposition => (2, false),
            Channel::Xrotation => (0, true),
            Channel::Yrotation => (1, true),
            Channel::Zrotation => (2, true),
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct BvhJoint {
    pub name: String,
    pub parent: Option<usize>,
    pub offset: [f64; 3],
    pub channels: Vec<Channel>,
    /// Index of this joint's first channel within a frame.
    pub channel_start: usize,
    /// Offsets of `End Site` children (usually zero or one).
    pub end_sites: Vec<[f64; 3]>,
}

impl BvhJoint {
    /// Rotation axes in channel order, when the joint has exactly three distinct rotation
    /// channels (the only case the rest of the pipeline accepts).
    pub fn rotation_order(&self) -> Option<[usize; 3]> {
        let axes: Vec<usize> = self
            .channels
            .iter()
            .filter_map(|c| match c.axis() {
                (a, true) => Some(a),
                _ => None,
            })
            .collect();
        match axes.as_slice() {
            [a, b, c] if a != b && b != c && a != c => Some([*a, *b, *c]),
            _ => None,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Bvh {
    pub joints: Vec<BvhJoint>,
    pub frame_time: f64,
    pub num_frames: usize,
    /// Channel values, frame-major: `motion[frame * num_channels + channel]`.
    pub motion: Vec<f64>,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BvhError {
    /// 1-based line number; 0 when the error is not tied to a line.
    pub line: usize,
    pub message: String,
}

impl fmt::Display for BvhError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line == 0 {
            write!(f, "BVH: {}", self.message)
        } else {
            write!(f, "BVH line {}: {}", self.line, self.message)
        }
    }
}

impl std::error::Error for BvhError {}

fn err<T>(line: usize, message: impl Into<String>) -> Result<T, BvhError> {
    Err(BvhError { line, message: message.into() })
}

struct Token<'a> {
    text: &'a str,
    line: usize,
}

/// Tokens of the hierarchy section, each with its line number; stops before `MOTION`.
struct Tokens<'a> {
    items: Vec<Token<'a>>,
    pos: usize,
    last_line: usize,
}

impl<'a> Tokens<'a> {
    fn next(&mut self, expected: &str) -> Result<&Token<'a>, BvhError> {
        match self.items.get(self.pos) {
            Some(t) => {
                self.pos += 1;
                Ok(t)
            }
            None => err(self.last_line, format!("expected {expected}, found end of file")),
        }
    }

    fn expect(&mut self, word: &str) -> Result<usize, BvhError> {
        let t = self.next(&format!("'{word}'"))?;
        if t.text == word {
            Ok(t.line)
        } else {
            err(t.line, format!("expected '{word}', found '{}'", t.text))
        }
    }

    fn number(&mut self, what: &str) -> Result<f64, BvhError> {
        let t = self.next(what)?;
        parse_finite(t.text).ok_or_else(|| BvhError {
            line: t.line,
            message: format!("expected {what} (a finite number), found '{}'", t.text),
        })
    }
}

fn parse_finite(s: &str) -> Option<f64> {
    // Rust's parser accepts "inf" and "NaN"; BVH numbers must be finite.
    s.parse::<f64>().ok().filter(|v| v.is_finite())
}

impl Bvh {
    pub fn num_channels(&self) -> usize {
        self.joints.iter().map(|j| j.channels.len()).sum()
    }

    pub fn frame(&self, f: usize) -> &[f64] {
        let c = self.num_channels();
        &self.motion[f * c..(f + 1) * c]
    }

    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    pub fn parse(text: &str) -> Result<Bvh, BvhError> {
        // Split off the hierarchy: everything before the line whose first word is MOTION.
        let lines: Vec<&str> = text.lines().collect();
        let motion_line = lines.iter().position(|l| l.split_whitespace().next() == Some("MOTION"));
        let hierarchy_end = motion_line.unwrap_or(lines.len());
        let mut items = Vec::new();
        for (i, l) in lines[..hierarchy_end].iter().enumerate() {
            for w in l.split_whitespace() {
                items.push(Token { text: w, line: i + 1 });
            }
        }
        let mut tokens = Tokens { items, pos: 0, last_line: hierarchy_end.max(1) };
        tokens.expect("HIERARCHY")?;
        let mut joints = Vec::new();
        tokens.expect("ROOT")?;
        parse_hierarchy(&mut tokens, &mut joints)?;
        if let Some(t) = tokens.items.get(tokens.pos) {
            let message = if t.text == "ROOT" {
                "found a second 'ROOT'; only one skeleton per file is supported".to_string()
            } else {
                format!("expected 'MOTION' after the hierarchy, found '{}'", t.text)
            };
            return err(t.line, message);
        }
        let Some(motion_line) = motion_line else {
            return err(lines.len().max(1), "expected 'MOTION', found end of file");
        };
        if lines[motion_line].split_whitespace().nth(1).is_some() {
            return err(motion_line + 1, "expected nothing after 'MOTION'");
        }

        // Header lines: "Frames: N" and "Frame Time: T", skipping blank lines.
        let mut rest = lines.iter().enumerate().skip(motion_line + 1).filter(|(_, l)| !l.trim().is_empty());
        let (frames_line, l) = rest.next().ok_or_else(|| BvhError {
            line: lines.len(),
            message: "expected 'Frames: <count>', found end of file".into(),
        })?;
        let w: Vec<&str> = l.split_whitespace().collect();
        let num_frames = match w.as_slice() {
            ["Frames:", n] => n.parse::<usize>().ok(),
            _ => None,
        }
        .ok_or_else(|| BvhError {
            line: frames_line + 1,
            message: format!("expected 'Frames: <count>', found '{}'", l.trim()),
        })?;
        let (time_line, l) = rest.next().ok_or_else(|| BvhError {
            line: lines.len(),
            message: "expected 'Frame Time: <seconds>', found end of file".into(),
        })?;
        let w: Vec<&str> = l.split_whitespace().collect();
        let frame_time = match w.as_slice() {
            ["Frame", "Time:", t] => parse_finite(t).filter(|t| *t > 0.0),
            _ => None,
        }
        .ok_or_else(|| BvhError {
            line: time_line + 1,
            message: format!("expected 'Frame Time: <positive seconds>', found '{}'", l.trim()),
        })?;

        let num_channels: usize = joints.iter().map(|j: &BvhJoint| j.channels.len()).sum();
        let mut motion = Vec::new();
        let mut frames_read = 0usize;
        for (i, l) in rest {
            if frames_read == num_frames {
                return err(i + 1, format!("expected end of file after {num_frames} frames, found more data"));
            }
            let before = motion.len();
            for w in l.split_whitespace() {
                let Some(v) = parse_finite(w) else {
                    return err(i + 1, format!("expected a finite number, found '{w}'"));
                };
                if motion.len() - before == num_channels {
                    return err(
                        i + 1,
                        format!("expected {num_channels} values in frame {}, found more", frames_read + 1),
                    );
                }
                motion.push(v);
            }
            let found = motion.len() - before;
            if found != num_channels {
                return err(
                    i + 1,
                    format!("expected {num_channels} values in frame {}, found {found}", frames_read + 1),
                );
            }
            frames_read += 1;
        }
        if frames_read != num_frames {
            return err(
                lines.len(),
                format!("expected {num_frames} frames (declared on line {}), found {frames_read}", frames_line + 1),
            );
        }
        Ok(Bvh { joints, frame_time, num_frames, motion })
    }

    /// Writes the file with tabs, LF line ends and six decimals (1e-6 degrees, 1e-6 units).
    pub fn write(&self) -> String {
        let mut s = self.header(&self.num_frames.to_string());
        let c = self.num_channels();
        for f in 0..self.num_frames {
            s += &frame_line(&self.motion[f * c..(f + 1) * c]);
        }
        s
    }

    /// The hierarchy and the motion header, with `frames` as the frame count's text.
    fn header(&self, frames: &str) -> String {
        let mut s = String::from("HIERARCHY\n");
        let children = |p: usize| self.joints.iter().enumerate().filter(move |(_, j)| j.parent == Some(p));
        fn fmt_offset(o: &[f64; 3]) -> String {
            format!("{:.6} {:.6} {:.6}", o[0], o[1], o[2])
        }
        // Iterative depth-first write, so a deep hierarchy cannot overflow the stack.
        enum Step {
            Open(usize, usize),
            Close(usize), // indentation depth
        }
        let mut stack: Vec<Step> =
            self.joints.iter().enumerate().filter(|(_, j)| j.parent.is_none()).map(|(i, _)| Step::Open(i, 0)).collect();
        stack.reverse();
        while let Some(step) = stack.pop() {
            match step {
                Step::Open(i, depth) => {
                    let j = &self.joints[i];
                    let ind = "\t".repeat(depth);
                    let kw = if j.parent.is_none() { "ROOT" } else { "JOINT" };
                    s += &format!("{ind}{kw} {}\n{ind}{{\n", j.name);
                    s += &format!("{ind}\tOFFSET {}\n", fmt_offset(&j.offset));
                    let names: Vec<&str> = j.channels.iter().map(|c| c.name()).collect();
                    s += &format!("{ind}\tCHANNELS {} {}\n", j.channels.len(), names.join(" "));
                    stack.push(Step::Close(depth));
                    let kids: Vec<usize> = children(i).map(|(c, _)| c).collect();
                    for &c in kids.iter().rev() {
                        stack.push(Step::Open(c, depth + 1));
                    }
                    if kids.is_empty() {
                        // BVH readers expect a leaf to end in exactly one End Site.
                        let o = j.end_sites.first().copied().unwrap_or([0.0; 3]);
                        s += &format!("{ind}\tEnd Site\n{ind}\t{{\n{ind}\t\tOFFSET {}\n{ind}\t}}\n", fmt_offset(&o));
                    }
                }
                Step::Close(depth) => s += &format!("{}}}\n", "\t".repeat(depth)),
            }
        }
        s += &format!("MOTION\nFrames: {frames}\nFrame Time: {:.8}\n", self.frame_time);
        s
    }
}

/// One motion line: the channel values with six decimals.
fn frame_line(values: &[f64]) -> String {
    let row: Vec<String> = values.iter().map(|v| format!("{v:.6}")).collect();
    row.join(" ") + "\n"
}

/// Width of the frame count field a [`BvhStream`] reserves (any `usize` fits).
const COUNT_FIELD: usize = 20;

/// A BVH file written frame by frame, for streams of unknown length: the hierarchy and a
/// `Frames:` field reserved wide enough for any count (the number, then spaces, which BVH
/// readers skip as white space), one line per frame as it comes, and the count written into
/// the field by [`BvhStream::finish`]. Memory stays constant however long the stream runs.
pub struct BvhStream<W: std::io::Write + std::io::Seek> {
    out: W,
    count_at: u64,
    channels: usize,
    frames: usize,
}

impl<W: std::io::Write + std::io::Seek> BvhStream<W> {
    /// Writes the header of `layout` (its joints and frame time; its frames are ignored).
    pub fn new(mut out: W, layout: &Bvh) -> std::io::Result<Self> {
        let header = layout.header(&" ".repeat(COUNT_FIELD));
        out.write_all(header.as_bytes())?;
        let tail = format!("\nFrame Time: {:.8}\n", layout.frame_time);
        let count_at = (header.len() - tail.len() - COUNT_FIELD) as u64;
        Ok(BvhStream { out, count_at, channels: layout.num_channels(), frames: 0 })
    }

    /// Appends one frame's channel values (as many as the hierarchy has channels).
    pub fn push(&mut self, values: &[f64]) -> std::io::Result<()> {
        if values.len() != self.channels {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("a BVH frame of {} values for {} channels", values.len(), self.channels),
            ));
        }
        self.out.write_all(frame_line(values).as_bytes())?;
        self.frames += 1;
        Ok(())
    }

    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Writes the frame count into its field and flushes; returns the writer.
    pub fn finish(mut self) -> std::io::Result<W> {
        let end = self.out.stream_position()?;
        self.out.seek(std::io::SeekFrom::Start(self.count_at))?;
        self.out.write_all(format!("{:<width$}", self.frames, width = COUNT_FIELD).as_bytes())?;
        self.out.seek(std::io::SeekFrom::Start(end))?;
        self.out.flush()?;
        Ok(self.out)
    }
}

/// Parses the ROOT block (after its keyword) iteratively, with an explicit stack of open joints,
/// so a deeply nested file cannot overflow the call stack.
fn parse_hierarchy(tokens: &mut Tokens, joints: &mut Vec<BvhJoint>) -> Result<(), BvhError> {
    let name_tok = tokens.next("a joint name")?;
    if name_tok.text == "{" {
        return err(name_tok.line, "expected a joint name, found '{'");
    }
    let mut open: Vec<usize> = Vec::new();
    let mut pending = Some((name_tok.text.to_string(), None));
    loop {
        if let Some((name, parent)) = pending.take() {
            if joints.len() >= MAX_JOINTS {
                return err(tokens.last_line, format!("more than {MAX_JOINTS} joints"));
            }
            tokens.expect("{")?;
            tokens.expect("OFFSET")?;
            let offset = [tokens.number("OFFSET x")?, tokens.number("OFFSET y")?, tokens.number("OFFSET z")?];
            let ch_line = tokens.expect("CHANNELS")?;
            let count_tok = tokens.next("a channel count")?;
            let count = match count_tok.text.parse::<usize>() {
                Ok(n @ (3 | 6)) => n,
                _ => {
                    return err(
                        count_tok.line,
                        format!("expected a channel count of 3 or 6, found '{}'", count_tok.text),
                    )
                }
            };
            let mut channels = Vec::with_capacity(count);
            for k in 0..count {
                let t = tokens.next("a channel name")?;
                let Some(c) = Channel::parse(t.text) else {
                    return err(
                        t.line,
                        format!(
                            "expected channel {} of {count} (e.g. Xposition, Zrotation), found '{}'",
                            k + 1,
                            t.text
                        ),
                    );
                };
                if channels.contains(&c) {
                    return err(t.line, format!("channel '{}' listed twice", t.text));
                }
                channels.push(c);
            }
            let rotations = channels.iter().filter(|c| c.axis().1).count();
            if rotations != 3 {
                return err(ch_line, format!("expected 3 rotation channels, found {rotations}"));
            }
            let channel_start = joints.iter().map(|j: &BvhJoint| j.channels.len()).sum();
            joints.push(BvhJoint { name, parent, offset, channels, channel_start, end_sites: Vec::new() });
            open.push(joints.len() - 1);
        }
        let Some(&current) = open.last() else {
            return Ok(());
        };
        let t = tokens.next("'JOINT', 'End Site' or '}'")?;
        match t.text {
            "JOINT" => {
                let n = tokens.next("a joint name")?;
                if n.text == "{" {
                    return err(n.line, "expected a joint name, found '{'");
                }
                pending = Some((n.text.to_string(), Some(current)));
            }
            "End" => {
                let s = tokens.next("'Site'")?;
                if s.text != "Site" {
                    return err(s.line, format!("expected 'Site' after 'End', found '{}'", s.text));
                }
                tokens.expect("{")?;
                tokens.expect("OFFSET")?;
                let o = [tokens.number("OFFSET x")?, tokens.number("OFFSET y")?, tokens.number("OFFSET z")?];
                tokens.expect("}")?;
                if let Some(j) = joints.get_mut(current) {
                    j.end_sites.push(o);
                }
            }
            "}" => {
                open.pop();
                if open.is_empty() {
                    return Ok(());
                }
            }
            other => {
                return err(t.line, format!("expected 'JOINT', 'End Site' or '}}', found unknown keyword '{other}'"));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = "HIERARCHY\r\nROOT hip\r\n{\r\n\tOFFSET 0 0 0\r\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\r\n\tJOINT knee\r\n\t{\r\n\t\tOFFSET 0 -1.5e1 0\r\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\r\n\t\tEnd Site\r\n\t\t{\r\n\t\t\tOFFSET 0 -4 0\r\n\t\t}\r\n\t}\r\n}\r\nMOTION\r\nFrames: 2\r\nFrame Time: 0.0333333\r\n1 2 3 4 5 6 7 8 9\r\n-1 -2 -3 -4 -5 -6 -7 -8 -9\r\n";

    #[test]
    fn a_bvh_written_frame_by_frame_reads_back_as_the_whole_file() {
        let b = Bvh::parse(SMALL).unwrap();
        let mut stream = BvhStream::new(std::io::Cursor::new(Vec::new()), &b).unwrap();
        for f in 0..b.num_frames {
            stream.push(b.frame(f)).unwrap();
        }
        assert_eq!(stream.frames(), 2);
        assert!(stream.push(&[0.0; 3]).is_err(), "a frame of the wrong width is refused");
        let text = String::from_utf8(stream.finish().unwrap().into_inner()).unwrap();
        assert_eq!(Bvh::parse(&text).unwrap(), Bvh::parse(&b.write()).unwrap());
        // The same text as the whole-file writer but for the padding of the count field.
        assert_eq!(text.replace("Frames: 2                   \n", "Frames: 2\n"), b.write());
        // No frames: a valid empty motion.
        let empty = BvhStream::new(std::io::Cursor::new(Vec::new()), &b).unwrap().finish().unwrap().into_inner();
        assert_eq!(Bvh::parse(&String::from_utf8(empty).unwrap()).unwrap().num_frames, 0);
    }

    #[test]
    fn parses_crlf_tabs_exponents() {
        let b = Bvh::parse(SMALL).unwrap();
        assert_eq!(b.joints.len(), 2);
        assert_eq!(b.joints[1].offset, [0.0, -15.0, 0.0]);
        assert_eq!(b.joints[1].end_sites, vec![[0.0, -4.0, 0.0]]);
        assert_eq!(b.joints[1].rotation_order(), Some([2, 0, 1]));
        assert_eq!(b.frame(1)[8], -9.0);
    }

    #[test]
    fn write_then_parse_is_identical() {
        let b = Bvh::parse(SMALL).unwrap();
        let again = Bvh::parse(&b.write()).unwrap();
        assert_eq!(again.joints, b.joints);
        assert_eq!(again.motion, b.motion);
    }

    fn error_of(text: &str) -> BvhError {
        Bvh::parse(text).unwrap_err()
    }

    #[test]
    fn malformed_inputs_name_the_line() {
        let lf = SMALL.replace("\r\n", "\n");
        // Truncated in the middle of the hierarchy.
        let cut: String = lf.lines().take(7).collect::<Vec<_>>().join("\n");
        let e = error_of(&cut);
        assert_eq!(e.line, 7, "{e}");
        assert!(e.message.contains("end of file"), "{e}");
        // Wrong channel count.
        let e = error_of(&lf.replace("CHANNELS 3 Zrotation", "CHANNELS 4 Zrotation"));
        assert_eq!(e.line, 9);
        assert!(e.message.contains("3 or 6"), "{e}");
        // Fewer channel names than declared.
        let e = error_of(&lf.replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Xrotation"));
        assert_eq!(e.line, 10, "{e}");
        // Non-numeric value in the motion data.
        let e = error_of(&lf.replace("-1 -2 -3", "-1 abc -3"));
        assert_eq!(e.line, 20);
        assert!(e.message.contains("'abc'"), "{e}");
        // NaN is rejected.
        let e = error_of(&lf.replace("OFFSET 0 -4 0", "OFFSET 0 NaN 0"));
        assert_eq!(e.line, 12);
        // Unknown keyword.
        let e = error_of(&lf.replace("\t\tEnd Site", "\t\tBONE Site"));
        assert_eq!(e.line, 10);
        assert!(e.message.contains("unknown keyword 'BONE'"), "{e}");
        // Missing frames.
        let e = error_of(&lf.replace("Frames: 2", "Frames: 3"));
        assert!(e.message.contains("expected 3 frames"), "{e}");
        // Too many values on a frame line.
        let e = error_of(&lf.replace("7 8 9", "7 8 9 10"));
        assert_eq!(e.line, 19);
        // Bad frame time.
        let e = error_of(&lf.replace("Frame Time: 0.0333333", "Frame Time: -1"));
        assert_eq!(e.line, 18);
    }

    #[test]
    fn every_prefix_errors_without_panic() {
        for cut in 0..SMALL.len() {
            if SMALL.is_char_boundary(cut) {
                let _ = Bvh::parse(&SMALL[..cut]);
            }
        }
    }
}
