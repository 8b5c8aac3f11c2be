//! Bottango: `tedi-sim` plays the Bottango app's side of its driver protocol, so a figure
//! already wired for Bottango (its Arduino/ESP32 firmware over USB serial, or its Python
//! "networked driver" over TCP) is driven by TEDi without reflashing anything.
//!
//! The protocol, one ASCII line per command, each answered by `OK` before the next is sent:
//! - `hRQ,<code>`: handshake; the driver answers `btngoHSK,<version>,<code>,<live>`, then `OK`.
//! - `tSYN,<ms>`: time sync (the driver's clock for curves), repeated every [`SYNC_INTERVAL`].
//! - `rSVPin,<pin>,<min>,<max>,<speed>,<start>`: register a servo on a pin (the rig's channel);
//!   signals are microseconds, the range the rig's pulse range, the start its home pulse.
//! - `sCI,<pin>,<movement>`: an instant curve to `movement` in 0..=8192 of the signal range;
//!   sent for a servo only when its microsecond signal changes.
//! - `xC` (clear all curves) and `STOP` at the end, after the servos were driven home.
//!
//! Over serial (the Arduino firmware) every command carries `,h<sum>` last, the sum of the
//! command's bytes before it, which `BottangoCore.cpp` checks; over TCP (the networked driver)
//! the commands are plain.

use anyhow::{bail, Context, Result};
use std::io::{Read, Write};
use std::net::{TcpListener, ToSocketAddrs};
use std::time::{Duration, Instant};
use tedi_core::rig::Rig;

/// The resolution of a Bottango curve: movements are integers 0..=8192 of the signal range.
pub const MOVEMENT_MAX: i64 = 8192;

/// The signal speed registered for every servo (signal units, microseconds, per second) with
/// Bottango's firmware: `int`'s largest value on the 8-bit Arduinos it runs on. TEDi's driver
/// already holds every servo to the rig's speed and acceleration limits per tick; Bottango's own
/// limiter measures wall time between its loop passes, so a tight value would clip moves
/// whenever the host's ticks jitter.
pub const SIGNAL_SPEED: i64 = 32_767;

/// The same for the networked driver (Python integers): a full signal range per millisecond,
/// so a tick sent late and the next one sent at once are both played in full.
pub const SIGNAL_SPEED_TCP: i64 = 1_000_000;

/// How often the driver's clock is re-synchronised.
pub const SYNC_INTERVAL: Duration = Duration::from_secs(10);

/// How long a command may wait for its `OK`.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(2);

/// Handshake attempts, [`ANSWER_TIMEOUT`] each, before the link gives up.
pub const HANDSHAKE_TRIES: usize = 3;

/// How long `bottango-tcp` waits for the driver to connect at the start.
pub const ACCEPT_TIMEOUT: Duration = Duration::from_secs(30);

/// A command line as sent: with the serial form's `,h<sum>` when `hashed`, and the newline.
pub fn command(text: &str, hashed: bool) -> String {
    if hashed {
        let sum: u32 = text.bytes().map(u32::from).sum();
        format!("{text},h{sum}\n")
    } else {
        format!("{text}\n")
    }
}

/// A pulse in quarter-microseconds as Bottango's integer microsecond signal (nearest, halves up,
/// the rounding the SSC-32 link uses).
pub fn signal_us(pulse: i64) -> i64 {
    (pulse + 2).div_euclid(4)
}

/// Servo `i`'s signal range in microseconds: the rig's pulse range, rounded as the pulses are.
pub fn signal_range(rig: &Rig, i: usize) -> (i64, i64) {
    let s = &rig.servos[i];
    (signal_us(s.min_pulse), signal_us(s.max_pulse))
}

/// The movement (0..=8192) whose signal, as the driver computes it
/// (`round(min + (max - min) * movement / 8192)`), is `us`: exact for every range below 8192 µs.
pub fn movement(us: i64, (min, max): (i64, i64)) -> i64 {
    let range = (max - min).max(1);
    (((us - min) * MOVEMENT_MAX * 2 + range) / (2 * range)).clamp(0, MOVEMENT_MAX)
}

/// The commands that register the rig's servos (`rSVPin` per servo, signals in microseconds,
/// at [`SIGNAL_SPEED`] for the firmware, `hashed`, or [`SIGNAL_SPEED_TCP`]).
pub fn registrations(rig: &Rig, hashed: bool) -> Vec<String> {
    let speed = if hashed { SIGNAL_SPEED } else { SIGNAL_SPEED_TCP };
    (0..rig.servos.len())
        .map(|i| {
            let (min, max) = signal_range(rig, i);
            let s = &rig.servos[i];
            let home = signal_us(rig.pulse(i, s.home).0 as i64);
            format!("rSVPin,{},{min},{max},{speed},{home}", s.channel)
        })
        .collect()
}

/// Refuses a rig Bottango cannot reproduce exactly: a signal range of 8192 µs or more (one
/// movement step would be a microsecond or more).
pub fn check_rig(rig: &Rig) -> Result<()> {
    for (i, s) in rig.servos.iter().enumerate() {
        let (min, max) = signal_range(rig, i);
        if max - min >= MOVEMENT_MAX {
            bail!(
                "rig servo {i} ({}): a pulse range of {} µs is too wide for Bottango's {MOVEMENT_MAX}-step curves",
                s.name,
                max - min
            );
        }
    }
    Ok(())
}

/// A byte stream to a Bottango driver.
pub trait Conn: Read + Write + Send {}
impl<T: Read + Write + Send> Conn for T {}

/// Opens (or reopens) the connection.
pub type Opener = Box<dyn FnMut() -> Result<Box<dyn Conn>> + Send>;

/// `bottango-tcp:HOST:PORT`: listens there and waits up to [`ACCEPT_TIMEOUT`] for the driver;
/// a reconnect takes the next driver that connects.
pub fn tcp_opener(addr: &str) -> Result<Opener> {
    let sock = addr
        .to_socket_addrs()
        .with_context(|| format!("bottango-tcp: '{addr}' is not HOST:PORT"))?
        .next()
        .with_context(|| format!("bottango-tcp: '{addr}' names no address"))?;
    let listener = TcpListener::bind(sock).with_context(|| format!("bottango-tcp: listening on {sock}"))?;
    listener.set_nonblocking(true)?;
    let mut first = true;
    Ok(Box::new(move || {
        let wait = if first { ACCEPT_TIMEOUT } else { Duration::ZERO };
        first = false;
        let t0 = Instant::now();
        loop {
            match listener.accept() {
                Ok((stream, _)) => {
                    stream.set_nonblocking(false)?;
                    stream.set_nodelay(true)?;
                    stream.set_read_timeout(Some(Duration::from_millis(100)))?;
                    return Ok(Box::new(stream) as Box<dyn Conn>);
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    if t0.elapsed() >= wait {
                        bail!("no Bottango driver connected to {sock} within {} s", wait.as_secs());
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(e) => return Err(e).context("bottango-tcp: accept"),
            }
        }
    }))
}

/// A Bottango driver behind a connection.
pub struct Bottango {
    conn: Box<dyn Conn>,
    open: Opener,
    hashed: bool,
    label: String,
    /// The microsecond signal last sent per servo.
    sent: Vec<i64>,
    ranges: Vec<(i64, i64)>,
    pending: Vec<u8>,
    started: Instant,
    synced: Instant,
    /// When the last tick with a change was sent in full.
    last_tick: Option<Instant>,
    /// Commands sent and answered, and their bytes.
    pub commands: u64,
    pub bytes: u64,
}

impl Bottango {
    /// Connects, handshakes, synchronises the clock and registers the rig's servos at home.
    pub fn start(rig: &Rig, mut open: Opener, hashed: bool, label: String) -> Result<Bottango> {
        check_rig(rig)?;
        let conn = open()?;
        let n = rig.servos.len();
        let mut b = Bottango {
            conn,
            open,
            hashed,
            label,
            sent: vec![i64::MIN; n],
            ranges: (0..n).map(|i| signal_range(rig, i)).collect(),
            pending: Vec::new(),
            started: Instant::now(),
            synced: Instant::now(),
            last_tick: None,
            commands: 0,
            bytes: 0,
        };
        b.handshake(rig)?;
        Ok(b)
    }

    fn handshake(&mut self, rig: &Rig) -> Result<()> {
        self.pending.clear();
        let code = 1000 + (self.started.elapsed().subsec_nanos() % 9000);
        // An Arduino resets when its port opens and boots for a second or two: ask again.
        let mut hsk = Err(anyhow::anyhow!("no handshake"));
        for _ in 0..HANDSHAKE_TRIES {
            hsk = self.ask(&format!("hRQ,{code}"), |l| l.starts_with("btngoHSK,"));
            if hsk.is_ok() {
                break;
            }
        }
        let hsk = hsk.context("Bottango handshake (hRQ)")?;
        let fields: Vec<&str> = hsk.split(',').collect();
        if fields.get(2).map(|c| c.trim()) != Some(code.to_string().as_str()) {
            bail!("Bottango handshake: the driver answered '{hsk}' to code {code}");
        }
        self.sync()?;
        for (i, r) in registrations(rig, self.hashed).iter().enumerate() {
            self.ask(r, |_| false).with_context(|| format!("registering rig servo {i} ({})", rig.servos[i].name))?;
            self.sent[i] = signal_us(rig.pulse(i, rig.servos[i].home).0 as i64);
        }
        Ok(())
    }

    fn sync(&mut self) -> Result<()> {
        self.synced = Instant::now();
        let ms = self.started.elapsed().as_millis();
        self.ask(&format!("tSYN,{ms}"), |_| false).map(|_| ())
    }

    /// Sends one command and waits for its `OK`; returns the line `keep` picked before it.
    fn ask(&mut self, text: &str, keep: impl Fn(&str) -> bool) -> Result<String> {
        let line = command(text, self.hashed);
        self.conn.write_all(line.as_bytes()).with_context(|| format!("sending '{text}'"))?;
        self.conn.flush()?;
        self.commands += 1;
        self.bytes += line.len() as u64;
        let t0 = Instant::now();
        let mut kept = String::new();
        loop {
            while let Some(at) = self.pending.iter().position(|&b| b == b'\n') {
                let l: Vec<u8> = self.pending.drain(..=at).collect();
                let l = String::from_utf8_lossy(&l).trim().to_string();
                if l == "OK" {
                    return Ok(kept);
                }
                // The firmware's answers to a corrupted or cut-off command.
                if l == "HASH_FAIL" {
                    bail!("the Bottango driver refused the hash of '{text}' (HASH_FAIL)");
                }
                if l == "TIMEOUT" {
                    bail!("the Bottango driver timed out reading '{text}' (TIMEOUT)");
                }
                if keep(&l) {
                    kept = l;
                }
            }
            if t0.elapsed() > ANSWER_TIMEOUT {
                bail!("the Bottango driver did not answer OK to '{text}' within {} s", ANSWER_TIMEOUT.as_secs());
            }
            let mut buf = [0u8; 512];
            match self.conn.read(&mut buf) {
                Ok(0) => bail!("the Bottango driver closed the connection (after '{text}')"),
                Ok(k) => self.pending.extend_from_slice(&buf[..k]),
                Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e).with_context(|| format!("reading the answer to '{text}'")),
            }
        }
    }
}

impl crate::servo::Link for Bottango {
    fn send(&mut self, rig: &Rig, pulses: &[u16], _positions: &[i64]) -> Result<()> {
        if self.synced.elapsed() >= SYNC_INTERVAL {
            self.sync()?;
        }
        // The driver plays the newest curve of each servo once per pass of its loop: a tick sent
        // right after the one before (the loop catching up after waiting for a frame) would
        // replace targets it never played. Half a tick apart, each one is played.
        let changed = pulses.iter().zip(&self.sent).any(|(&p, &s)| signal_us(p as i64) != s);
        if !changed {
            return Ok(());
        }
        let gap = Duration::from_secs_f64(0.5 / rig.update_hz.max(1) as f64);
        if let Some(since) = self.last_tick.map(|t| t.elapsed()) {
            if since < gap {
                std::thread::sleep(gap - since);
            }
        }
        for (i, &p) in pulses.iter().enumerate() {
            let us = signal_us(p as i64);
            if us != self.sent[i] {
                let m = movement(us, self.ranges[i]);
                self.ask(&format!("sCI,{},{m}", rig.servos[i].channel), |_| false)?;
                self.sent[i] = us;
            }
        }
        // From the last command of this tick: no servo gets two targets within the gap.
        self.last_tick = Some(Instant::now());
        Ok(())
    }
    fn name(&self) -> String {
        self.label.clone()
    }
    fn reconnect(&mut self, rig: &Rig) -> Result<()> {
        self.conn = (self.open)()?;
        self.sent.iter_mut().for_each(|s| *s = i64::MIN);
        self.handshake(rig)
    }
    fn finish(&mut self, _rig: &Rig, _out: &std::path::Path, _pictures: bool) -> Result<Vec<std::path::PathBuf>> {
        // The driver applies a curve in its loop after answering: let the last (home) curves
        // play before they are cleared.
        std::thread::sleep(Duration::from_millis(60));
        self.ask("xC", |_| false)?;
        self.ask("STOP", |_| false)?;
        Ok(Vec::new())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_serial_hash_is_the_byte_sum_the_firmware_checks() {
        // BottangoCore.cpp's checkHash: the sum of the characters before ",h".
        assert_eq!(command("tSYN,0", true), format!("tSYN,0,h{}\n", "tSYN,0".bytes().map(u32::from).sum::<u32>()));
        assert_eq!(command("xC", true), "xC,h187\n");
        assert_eq!(command("xC", false), "xC\n");
    }

    /// A board running Bottango's firmware, as its `BottangoCore.cpp` reads commands: the hash
    /// checked (the byte sum before `,h`), `HASH_FAIL` when it differs, `OK` after each.
    fn board(mut port: std::os::unix::net::UnixStream, log: std::sync::mpsc::Sender<String>) {
        use std::io::BufRead;
        port.write_all(b"\n\nBOOT\n\n").unwrap();
        let reader = std::io::BufReader::new(port.try_clone().unwrap());
        for line in reader.lines() {
            let Ok(line) = line else { return };
            let Some((body, hash)) = line.rsplit_once(",h") else {
                port.write_all(b"HASH_FAIL\n").unwrap();
                continue;
            };
            let sum: i64 = body.bytes().map(i64::from).sum();
            if hash.parse::<i64>().ok() != Some(sum) {
                port.write_all(b"HASH_FAIL\n").unwrap();
                continue;
            }
            if let Some(code) = body.strip_prefix("hRQ,") {
                port.write_all(format!("btngoHSK,0.7.1p7a,{code},1\n").as_bytes()).unwrap();
            }
            let _ = log.send(body.to_string());
            port.write_all(b"OK\n").unwrap();
        }
    }

    #[test]
    fn the_serial_form_passes_the_firmwares_hash_check_and_drives_every_servo() {
        use crate::servo::Link;
        let blob = crate::model::BlobBytes::Bundled;
        let model = blob.parse().unwrap();
        let rig = Rig::parse(crate::stream::UPPER_BODY_RIG.as_bytes(), &model).unwrap();
        let (ours, theirs) = std::os::unix::net::UnixStream::pair().unwrap();
        ours.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || board(theirs, tx));
        let mut conn = Some(ours);
        let open: Opener = Box::new(move || Ok(Box::new(conn.take().context("opened twice")?) as Box<dyn Conn>));
        let mut b = Bottango::start(&rig, open, true, "test".into()).unwrap();
        let n = rig.servos.len();
        let home: Vec<u16> = (0..n).map(|i| rig.pulse(i, rig.servos[i].home).0).collect();
        let moved: Vec<u16> = home.iter().enumerate().map(|(i, &p)| p + 4 * (i as u16 + 1)).collect();
        b.send(&rig, &moved, &[0; 12]).unwrap();
        b.send(&rig, &moved, &[0; 12]).unwrap(); // unchanged: nothing sent
        b.send(&rig, &home, &[0; 12]).unwrap();
        b.finish(&rig, std::path::Path::new("."), false).unwrap();
        drop(b);
        let got: Vec<String> = rx.iter().collect();
        assert!(got[0].starts_with("hRQ,") && got[1].starts_with("tSYN,"), "{got:?}");
        assert_eq!(got[2..2 + n], registrations(&rig, true)[..]);
        let curves: Vec<&String> = got.iter().filter(|c| c.starts_with("sCI,")).collect();
        assert_eq!(curves.len(), 2 * n, "{curves:?}");
        let expect = movement(signal_us(moved[3] as i64), signal_range(&rig, 3));
        assert_eq!(curves[3], &format!("sCI,{},{expect}", rig.servos[3].channel));
        assert_eq!(got[got.len() - 2..], ["xC".to_string(), "STOP".to_string()]);
    }

    #[test]
    fn a_refused_hash_is_an_error_that_names_the_command() {
        let (ours, mut theirs) = std::os::unix::net::UnixStream::pair().unwrap();
        ours.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
        std::thread::spawn(move || {
            let mut buf = [0u8; 256];
            while let Ok(k) = theirs.read(&mut buf) {
                if k == 0 || theirs.write_all(b"HASH_FAIL\n").is_err() {
                    return;
                }
            }
        });
        let blob = crate::model::BlobBytes::Bundled;
        let model = blob.parse().unwrap();
        let rig = Rig::parse(crate::stream::UPPER_BODY_RIG.as_bytes(), &model).unwrap();
        let mut conn = Some(ours);
        let open: Opener = Box::new(move || Ok(Box::new(conn.take().context("opened twice")?) as Box<dyn Conn>));
        let e = Bottango::start(&rig, open, true, "test".into()).err().expect("a refused handshake");
        let msg = format!("{e:#}");
        assert!(msg.contains("HASH_FAIL") && msg.contains("hRQ"), "{msg}");
    }

    #[test]
    fn every_microsecond_of_a_range_has_a_movement_the_driver_maps_back_to_it() {
        for range in [(600, 2400), (500, 2500), (1000, 2000), (0, 8191), (1499, 1501)] {
            for us in range.0..=range.1 {
                let m = movement(us, range);
                // The networked driver's own arithmetic: lerp in f64, then round.
                let back = (range.1 - range.0) as f64 * (m as f64 / 8192.0) + range.0 as f64;
                assert_eq!(back.round() as i64, us, "range {range:?}, {us} µs, movement {m}");
            }
        }
    }
}
