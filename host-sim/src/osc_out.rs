//! `tedi-sim stream --osc-out udp:HOST:PORT`: the stream as OSC, for a visualiser or a second
//! controller to follow live. Each emitted frame is one bundle (time tag 1, "at once"):
//!
//! | address | arguments |
//! |---|---|
//! | `/tedi/frame` | `i` frame, `f` time (s) |
//! | `/tedi/root` | `f f f` x, y, z (m, as `stream.jsonl`'s `root`) |
//! | `/tedi/heading` | `f` degrees |
//! | `/tedi/contacts` | `i` per contact point (1: planted), heels and toes as `stream.jsonl` |
//! | `/tedi/joint/NAME` | `f f f f` the joint's local rotation, quaternion w, x, y, z (every joint, in `stream.jsonl`'s order) |
//!
//! and with `--servo`, each servo tick one more:
//!
//! | address | arguments |
//! |---|---|
//! | `/tedi/tick` | `i` tick, `f` time (s from the first tick, the one-second soft start included), `i` 1 when the tick drives home (as `pulses.csv`) |
//! | `/tedi/servo/NAME` | `f` angle (degrees, the position the tick commands), `f` pulse (microseconds, as sent) |
//!
//! Sending never stops the stream: a datagram that cannot be sent (nobody listening) is
//! counted and the next one goes.

use anyhow::{Context, Result};
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use tedi_core::osc::{Out, Writer};
use tedi_core::rig::Rig;

/// The largest datagram written (a frame of 32 joints takes about 1.7 KB).
const MAX_DATAGRAM: usize = 8192;

pub struct OscOut {
    sock: UdpSocket,
    to: SocketAddr,
    buf: Vec<u8>,
    /// Datagrams the socket refused.
    pub errors: u64,
}

/// What one frame's bundle carries.
pub struct FrameOsc<'a> {
    pub index: u64,
    pub time: f64,
    pub root: [f64; 3],
    pub heading_deg: f64,
    pub contacts: &'a [bool],
    /// `(name, [w, x, y, z])` per joint.
    pub joints: &'a [(&'a str, [f64; 4])],
}

impl OscOut {
    /// Opens `udp:HOST:PORT` (`--osc-out`).
    pub fn open(spec: &str) -> Result<OscOut> {
        let addr = spec.strip_prefix("udp:").with_context(|| format!("--osc-out {spec}: expected udp:HOST:PORT"))?;
        let to = addr
            .to_socket_addrs()
            .with_context(|| format!("--osc-out {spec}: not a HOST:PORT"))?
            .next()
            .with_context(|| format!("--osc-out {spec}: the host has no address"))?;
        let any = if to.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" };
        let sock = UdpSocket::bind(any).with_context(|| format!("--osc-out {spec}: opening a UDP socket"))?;
        Ok(OscOut { sock, to, buf: vec![0; MAX_DATAGRAM], errors: 0 })
    }

    fn send(&mut self, n: Option<usize>) {
        match n {
            Some(n) if self.sock.send_to(&self.buf[..n], self.to).is_ok() => {}
            _ => self.errors += 1,
        }
    }

    /// One emitted frame's bundle.
    pub fn frame(&mut self, f: &FrameOsc) {
        let mut w = Writer::new(&mut self.buf);
        w.bundle(1);
        w.message("/tedi/frame", &[Out::Int(f.index as i32), Out::Float(f.time as f32)]);
        w.message("/tedi/root", &f.root.map(|v| Out::Float(v as f32)));
        w.message("/tedi/heading", &[Out::Float(f.heading_deg as f32)]);
        let contacts: Vec<Out> = f.contacts.iter().map(|&c| Out::Int(c as i32)).collect();
        w.message("/tedi/contacts", &contacts);
        let mut address = String::new();
        for (name, q) in f.joints {
            address.clear();
            address.push_str("/tedi/joint/");
            address.push_str(name);
            w.message(&address, &q.map(|v| Out::Float(v as f32)));
        }
        let n = w.finish();
        self.send(n);
    }

    /// One servo tick's bundle: positions (Q16 degrees) and pulses (quarter-microseconds).
    pub fn tick(&mut self, tick: u64, rig: &Rig, home: bool, pulses: &[u16], positions: &[i64]) {
        let mut w = Writer::new(&mut self.buf);
        w.bundle(1);
        let time = tick as f64 / rig.update_hz.max(1) as f64;
        w.message("/tedi/tick", &[Out::Int(tick as i32), Out::Float(time as f32), Out::Int(home as i32)]);
        let mut address = String::new();
        for ((s, &p), &pos) in rig.servos.iter().zip(pulses).zip(positions) {
            address.clear();
            address.push_str("/tedi/servo/");
            address.push_str(s.name);
            w.message(&address, &[Out::Float((pos as f64 / 65536.0) as f32), Out::Float(p as f32 / 4.0)]);
        }
        let n = w.finish();
        self.send(n);
    }
}
