//! `tedi-sim stream --commands`: live commands (`tedi_core::live`, one JSON object a line)
//! from a timed script, stdin or a loopback TCP port, each answered with one line.
//!
//! - `FILE`: a script; a line's `frame` is the output frame it is issued at (lines without
//!   one go at frame 0, in order). Every line is parsed before the stream starts: a script
//!   with a bad line is refused, naming the line. Answers go to stdout.
//! - `-`: stdin, issued as read; answers to stdout.
//! - `tcp:HOST:PORT`: a loopback address to listen on (printed on stderr when listening;
//!   port 0 takes a free one), up to 16 clients at once, each answered on its own socket.
//!
//! Every live channel reads through `crate::inbox`: a line over 1,024 bytes is cut off as it
//! is read and refused, a line that is not UTF-8 is refused alone, each sender's lines are
//! answered in order, and the senders are served in turn, at most 64 lines before a frame. A
//! live channel paces the stream in real time (as `--realtime`), so a command lands at the
//! frame playing when it arrives.
//! - `osc:udp:HOST:PORT` (`tedi-sim stream --osc-in udp:HOST:PORT`): OSC packets on a UDP port
//!   (any address: show controllers are on the show's network), each message read into its
//!   JSON line by `tedi_core::osc` and answered to its sender with `/tedi/ok` (the answer line)
//!   or `/tedi/error` (what was wrong). A bundle whose time tag lies ahead is issued at that
//!   time (at most 64 waiting at once).

use crate::inbox::{read_lines, Inbox, Refused, MAX_LINES_PER_FRAME, MAX_WAITING};
use anyhow::{bail, Context, Result};
use std::io::Write;
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// A TCP client's connection, shared by its lines' answers. Once a write fails (the client
/// stopped reading and the write timed out) its answers are dropped and the connection is
/// closed, so a client that never reads costs the stream one timeout, not one per line.
pub struct Client {
    stream: TcpStream,
    dead: std::sync::atomic::AtomicBool,
}

/// Where an answer goes.
pub enum Reply {
    Stdout,
    Socket(Arc<Client>),
    /// An OSC message's sender, answered on the socket it came in on (one for all messages).
    Osc(Arc<UdpSocket>, SocketAddr),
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
            Reply::Socket(c) => {
                if !c.dead.load(Ordering::Relaxed) && (&c.stream).write_all(line.as_bytes()).is_err() {
                    c.dead.store(true, Ordering::Relaxed);
                    let _ = c.stream.shutdown(std::net::Shutdown::Both);
                }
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
/// OSC senders remembered at once.
const MAX_OSC_SENDERS: usize = 4096;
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

/// A line read live (or why it could not be read), and where its answer goes.
pub struct LiveLine {
    pub line: Result<String, String>,
    pub reply: Reply,
}

/// The commands of a stream: the script's timed lines, and the live ones' inbox.
pub struct Commands {
    /// `(frame, line)` in issue order.
    pub script: Vec<(u64, String)>,
    pub live: Option<Arc<Inbox<LiveLine>>>,
}

impl Drop for Commands {
    fn drop(&mut self) {
        if let Some(i) = &self.live {
            i.close();
        }
    }
}

/// TCP clients served at once; one more is told so and closed.
pub const MAX_CLIENTS: usize = 16;

/// Whether `--commands SPEC` is read live (stdin, TCP, OSC) rather than a timed script.
pub fn is_live(spec: &str) -> bool {
    spec == "-" || spec.starts_with("tcp:") || spec.starts_with("osc:")
}

/// Serves one TCP client: its lines into `inbox` as sender `id`, answered on its socket.
fn serve_client(conn: TcpStream, id: u64, inbox: &Inbox<LiveLine>) {
    let _ = conn.set_write_timeout(Some(Duration::from_millis(200)));
    let Ok(reader) = conn.try_clone() else { return };
    let client = Arc::new(Client { stream: conn, dead: std::sync::atomic::AtomicBool::new(false) });
    read_lines(reader, |line| inbox.push(id, vec![LiveLine { line, reply: Reply::Socket(client.clone()) }]));
    inbox.hang_up(id);
}

/// Opens `--commands SPEC`.
pub fn open(spec: &str) -> Result<Commands> {
    if spec == "-" {
        let inbox = Arc::new(Inbox::default());
        let i = inbox.clone();
        std::thread::spawn(move || {
            read_lines(std::io::stdin().lock(), |line| i.push(0, vec![LiveLine { line, reply: Reply::Stdout }]));
            i.hang_up(0);
        });
        return Ok(Commands { script: Vec::new(), live: Some(inbox) });
    }
    if let Some(addr) = spec.strip_prefix("tcp:") {
        let (host, _) =
            addr.rsplit_once(':').with_context(|| format!("--commands tcp:{addr}: expected tcp:HOST:PORT"))?;
        let host = host.trim_start_matches('[').trim_end_matches(']');
        if !matches!(host, "127.0.0.1" | "localhost" | "::1") {
            bail!("--commands tcp:{addr}: commands are taken on a loopback address only (127.0.0.1, ::1 or localhost)");
        }
        let listener = TcpListener::bind(addr).with_context(|| format!("--commands: listening on {addr}"))?;
        let bound = listener.local_addr().with_context(|| format!("--commands: listening on {addr}"))?;
        eprintln!("listening for commands on tcp:{bound}");
        let inbox = Arc::new(Inbox::default());
        let i = inbox.clone();
        std::thread::spawn(move || {
            let clients = Arc::new(AtomicUsize::new(0));
            for (id, conn) in (1u64..).zip(listener.incoming()) {
                let Ok(mut conn) = conn else {
                    // Out of descriptors, say: do not spin.
                    std::thread::sleep(Duration::from_millis(50));
                    continue;
                };
                if clients.load(Ordering::Relaxed) >= MAX_CLIENTS {
                    let _ = conn.set_write_timeout(Some(Duration::from_millis(200)));
                    let _ = writeln!(conn, "{{\"error\":\"too many clients (at most {MAX_CLIENTS} at once)\"}}");
                    continue;
                }
                clients.fetch_add(1, Ordering::Relaxed);
                let (i, clients) = (i.clone(), clients.clone());
                std::thread::spawn(move || {
                    serve_client(conn, id, &i);
                    clients.fetch_sub(1, Ordering::Relaxed);
                });
            }
        });
        return Ok(Commands { script: Vec::new(), live: Some(inbox) });
    }
    if let Some(addr) = spec.strip_prefix("osc:udp:") {
        let sock = UdpSocket::bind(addr).with_context(|| format!("--osc-in udp:{addr}: listening"))?;
        let inbox = Arc::new(Inbox::default());
        let i = inbox.clone();
        std::thread::spawn(move || serve_osc(&Arc::new(sock), &i));
        return Ok(Commands { script: Vec::new(), live: Some(inbox) });
    }
    let text = tedi_motion::read_text_capped(std::path::Path::new(spec), crate::stream::MAX_SCRIPT_BYTES)
        .map_err(|e| anyhow::anyhow!("reading command script {spec}: {e}"))?;
    Ok(Commands { script: script(&text, spec)?, live: None })
}

/// Reads OSC packets from `sock` for ever, each message as a live line answered to its
/// sender; a packet's messages in order, those of a bundle whose time tag lies ahead together
/// at that time (at most [`MAX_SCHEDULED`] bundles waiting). A sender with [`MAX_WAITING`]
/// lines waiting is answered "busy". Ends when the stream is gone.
fn serve_osc(sock: &Arc<UdpSocket>, inbox: &Arc<Inbox<LiveLine>>) {
    let scheduled = Arc::new(AtomicUsize::new(0));
    let mut senders: std::collections::HashMap<SocketAddr, u64> = std::collections::HashMap::new();
    let mut next_id = 0u64;
    let mut buf = vec![0u8; MAX_OSC_PACKET];
    loop {
        let Ok((n, from)) = sock.recv_from(&mut buf) else { continue };
        // A sender's id, kept for the addresses seen lately (a tool sending each message from
        // a fresh port would otherwise grow the map for ever).
        if senders.len() >= MAX_OSC_SENDERS {
            senders.clear();
        }
        let id = *senders.entry(from).or_insert_with(|| {
            next_id += 1;
            next_id
        });
        // The lines in order, grouped by time tag; what cannot be read is answered at once.
        let mut groups: Vec<(u64, Vec<LiveLine>)> = Vec::new();
        let parsed = tedi_core::osc::parse_packet(&buf[..n], &mut |m| match tedi_core::osc::to_json(&m) {
            Ok(json) => {
                let line = LiveLine { line: Ok(json.to_string()), reply: Reply::Osc(sock.clone(), from) };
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
                    if offer(inbox, id, lines, sock, from) == Err(Refused::Closed) {
                        return;
                    }
                }
                Some(wait) if scheduled.load(Ordering::Relaxed) < MAX_SCHEDULED => {
                    let (inbox, scheduled, sock) = (inbox.clone(), scheduled.clone(), sock.clone());
                    scheduled.fetch_add(1, Ordering::Relaxed);
                    std::thread::spawn(move || {
                        std::thread::sleep(wait);
                        let _ = offer(&inbox, id, lines, &sock, from);
                        scheduled.fetch_sub(1, Ordering::Relaxed);
                    });
                }
                Some(_) => osc_send(sock, from, false, "too many cues scheduled ahead (at most 64)"),
            }
        }
    }
}

/// Queues an OSC sender's lines, answering "busy" (once for the group) when it has too many
/// waiting.
fn offer(
    inbox: &Inbox<LiveLine>,
    id: u64,
    lines: Vec<LiveLine>,
    sock: &UdpSocket,
    from: SocketAddr,
) -> Result<(), Refused> {
    let r = inbox.try_push(id, lines);
    // Its queue goes once drained; the sender's next message makes a new one.
    inbox.hang_up(id);
    match r {
        Ok(()) => Ok(()),
        Err((Refused::Busy, _)) => {
            let text = format!("busy: {MAX_WAITING} of this sender's commands wait to be issued; not taken");
            osc_send(sock, from, false, &text);
            Err(Refused::Busy)
        }
        Err((r, _)) => Err(r),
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
        if let Some(inbox) = &self.live {
            for mut l in inbox.take(MAX_LINES_PER_FRAME) {
                let a = match &l.line {
                    Ok(line) => issue(line.trim()),
                    Err(refusal) => format!("{{\"error\":\"{refusal}\"}}\n"),
                };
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
