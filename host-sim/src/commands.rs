//! `tedi-sim stream --commands`: live commands (`tedi_core::live`, one JSON object a line)
//! from a timed script, stdin or a loopback TCP port, each answered with one line.
//!
//! - `FILE`: a script; a line's `frame` is the output frame it is issued at (lines without
//!   one go at frame 0, in order). Every line is parsed before the stream starts: a script
//!   with a bad line is refused, naming the line. Answers go to stdout.
//! - `-`: stdin, issued as read; answers to stdout.
//! - `tcp:HOST:PORT`: a loopback address to listen on (one client at a time, more queue);
//!   answers go back to the client.
//! - `osc:udp:HOST:PORT` (`tedi-sim stream --osc-in udp:HOST:PORT`): OSC packets on a UDP port
//!   (any address: show controllers are on the show's network), each message read into its
//!   JSON line by `tedi_core::osc` and answered to its sender with `/tedi/ok` (the answer line)
//!   or `/tedi/error` (what was wrong). A bundle whose time tag lies ahead is issued at that
//!   time (at most 64 waiting at once).

use anyhow::{bail, Context, Result};
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::time::Duration;

/// Where an answer goes.
pub enum Reply {
    Stdout,
    Socket(TcpStream),
    /// An OSC message's sender.
    Osc(UdpSocket, SocketAddr),
}

impl Reply {
    fn send(&mut self, line: &str) {
        match self {
            Reply::Stdout => {
                let mut o = std::io::stdout().lock();
                let _ = o.write_all(line.as_bytes());
                let _ = o.flush();
            }
            // A client that stopped reading loses its answers, not the stream.
            Reply::Socket(s) => {
                let _ = s.write_all(line.as_bytes());
            }
            Reply::Osc(sock, to) => osc_reply(sock, *to, line),
        }
    }
}

/// An answer line as an OSC reply: `/tedi/error` with the error's text, else `/tedi/ok` with
/// the whole answer line.
fn osc_reply(sock: &UdpSocket, to: SocketAddr, line: &str) {
    let line = line.trim();
    let error = serde_json::from_str::<serde_json::Value>(line)
        .ok()
        .and_then(|v| v.get("error").and_then(|e| e.as_str()).map(str::to_string));
    match &error {
        Some(e) => osc_send(sock, to, false, e),
        None => osc_send(sock, to, true, line),
    }
}

/// `/tedi/ok text` (or `/tedi/error text`) to `to`.
fn osc_send(sock: &UdpSocket, to: SocketAddr, ok: bool, text: &str) {
    let mut buf = vec![0u8; text.len() + 64];
    if let Some(n) = tedi_core::osc::reply(ok, text, &mut buf) {
        let _ = sock.send_to(&buf[..n], to);
    }
}

/// The largest OSC packet read (a UDP datagram's limit).
const MAX_OSC_PACKET: usize = 65_536;
/// OSC cues waiting for their time tags at once.
const MAX_SCHEDULED: usize = 64;

/// How long until an OSC time tag (NTP: seconds since 1900 in the high word, a fraction in
/// the low); `None` for "immediately" (1) or a time already past.
fn until(tag: u64) -> Option<Duration> {
    if tag <= 1 {
        return None;
    }
    const NTP_TO_UNIX: u64 = 2_208_988_800;
    let secs = (tag >> 32).checked_sub(NTP_TO_UNIX)?;
    let due = Duration::from_secs(secs) + Duration::from_nanos(((tag & 0xFFFF_FFFF) * 1_000_000_000) >> 32);
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).ok()?;
    due.checked_sub(now).filter(|d| !d.is_zero())
}

/// A line read live, and where its answer goes.
pub struct LiveLine {
    pub line: String,
    pub reply: Reply,
}

/// The commands of a stream: the script's timed lines, and the live ones' channel.
pub struct Commands {
    /// `(frame, line)` in issue order.
    pub script: Vec<(u64, String)>,
    pub live: Option<mpsc::Receiver<LiveLine>>,
}

/// Opens `--commands SPEC`.
pub fn open(spec: &str) -> Result<Commands> {
    if spec == "-" {
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in std::io::stdin().lock().lines() {
                let Ok(line) = line else { break };
                if tx.send(LiveLine { line, reply: Reply::Stdout }).is_err() {
                    break;
                }
            }
        });
        return Ok(Commands { script: Vec::new(), live: Some(rx) });
    }
    if let Some(addr) = spec.strip_prefix("tcp:") {
        let (host, _) =
            addr.rsplit_once(':').with_context(|| format!("--commands tcp:{addr}: expected tcp:HOST:PORT"))?;
        let host = host.trim_start_matches('[').trim_end_matches(']');
        if !matches!(host, "127.0.0.1" | "localhost" | "::1") {
            bail!("--commands tcp:{addr}: commands are taken on a loopback address only (127.0.0.1, ::1 or localhost)");
        }
        let listener = TcpListener::bind(addr).with_context(|| format!("--commands: listening on {addr}"))?;
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for conn in listener.incoming() {
                let Ok(conn) = conn else { continue };
                let _ = conn.set_write_timeout(Some(Duration::from_millis(200)));
                let Ok(reader) = conn.try_clone() else { continue };
                for line in BufReader::new(reader).lines() {
                    let Ok(line) = line else { break };
                    let Ok(w) = conn.try_clone() else { break };
                    if tx.send(LiveLine { line, reply: Reply::Socket(w) }).is_err() {
                        return;
                    }
                }
            }
        });
        return Ok(Commands { script: Vec::new(), live: Some(rx) });
    }
    if let Some(addr) = spec.strip_prefix("osc:udp:") {
        let sock = UdpSocket::bind(addr).with_context(|| format!("--osc-in udp:{addr}: listening"))?;
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || serve_osc(&sock, &tx));
        return Ok(Commands { script: Vec::new(), live: Some(rx) });
    }
    let text = tedi_motion::read_text_capped(std::path::Path::new(spec), crate::stream::MAX_SCRIPT_BYTES)
        .map_err(|e| anyhow::anyhow!("reading command script {spec}: {e}"))?;
    Ok(Commands { script: script(&text, spec)?, live: None })
}

/// Reads OSC packets from `sock` for ever, each message as a live line to `tx` answered to its
/// sender; a packet's messages in order, those of a bundle whose time tag lies ahead together
/// at that time (at most [`MAX_SCHEDULED`] bundles waiting). Ends when the stream is gone.
fn serve_osc(sock: &UdpSocket, tx: &mpsc::Sender<LiveLine>) {
    let scheduled = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let mut buf = vec![0u8; MAX_OSC_PACKET];
    loop {
        let Ok((n, from)) = sock.recv_from(&mut buf) else { continue };
        // The lines in order, grouped by time tag; what cannot be read is answered at once.
        let mut groups: Vec<(u64, Vec<LiveLine>)> = Vec::new();
        let parsed = tedi_core::osc::parse_packet(&buf[..n], &mut |m| match tedi_core::osc::to_json(&m) {
            Ok(json) => {
                let Ok(reply_sock) = sock.try_clone() else { return };
                let line = LiveLine { line: json.to_string(), reply: Reply::Osc(reply_sock, from) };
                match groups.last_mut() {
                    Some((tag, lines)) if *tag == m.time_tag => lines.push(line),
                    _ => groups.push((m.time_tag, vec![line])),
                }
            }
            Err(e) => osc_send(sock, from, false, &e.to_string()),
        });
        if let Err(e) = parsed {
            osc_send(sock, from, false, &e.to_string());
        }
        for (tag, lines) in groups {
            match until(tag) {
                None => {
                    for l in lines {
                        if tx.send(l).is_err() {
                            return;
                        }
                    }
                }
                Some(wait) if scheduled.load(Ordering::Relaxed) < MAX_SCHEDULED => {
                    let (tx, scheduled) = (tx.clone(), scheduled.clone());
                    scheduled.fetch_add(1, Ordering::Relaxed);
                    std::thread::spawn(move || {
                        std::thread::sleep(wait);
                        for l in lines {
                            let _ = tx.send(l);
                        }
                        scheduled.fetch_sub(1, Ordering::Relaxed);
                    });
                }
                Some(_) => osc_send(sock, from, false, "too many cues scheduled ahead (at most 64)"),
            }
        }
    }
}

/// A script's lines with their frames, each parsed (blank lines and `#` comments skipped).
pub fn script(text: &str, name: &str) -> Result<Vec<(u64, String)>> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let p = tedi_core::live::parse(l).map_err(|r| anyhow::anyhow!("{name} line {}: {r}", i + 1))?;
        out.push((p.frame.unwrap_or(0), l.to_string()));
    }
    // Issued in frame order; lines of one frame in file order.
    out.sort_by_key(|(f, _)| *f);
    Ok(out)
}

impl Commands {
    /// Issues every command due before output frame `frame`: the script's, then those read
    /// live; `answer` receives each answer line.
    pub fn due(&mut self, frame: u64, mut issue: impl FnMut(&str) -> String, answers: &mut Vec<String>) {
        let n = self.script.iter().take_while(|(f, _)| *f <= frame).count();
        for (_, line) in self.script.drain(..n) {
            let a = issue(&line);
            Reply::Stdout.send(&a);
            keep(answers, a);
        }
        if let Some(rx) = &self.live {
            while let Ok(mut l) = rx.try_recv() {
                let a = issue(l.line.trim());
                l.reply.send(&a);
                keep(answers, a);
            }
        }
    }
}

/// Answers a report keeps (a long live session's are on stdout or the socket only).
pub const MAX_KEPT_ANSWERS: usize = 1000;

fn keep(answers: &mut Vec<String>, a: String) {
    if answers.len() < MAX_KEPT_ANSWERS {
        answers.push(a);
    }
}
