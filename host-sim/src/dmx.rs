//! DMX512 over Ethernet as servo links: `--servo sacn:HOST[:PORT][@UNIVERSE]` (ANSI E1.31
//! data packets, unicast to HOST, port 5568, universe 1 by default) and `--servo
//! artnet:HOST[:PORT][@UNIVERSE]` (ArtDmx, port 6454, port-address 0 by default), one packet a
//! servo tick.
//!
//! On these links a rig servo's `channel` is its DMX address (1..=512), and its `dmx_bits` (8,
//! the default, or 16) how many slots it takes: 8 bits is one slot, 16 bits two (coarse at the
//! address, fine at the next). The value is the pulse's place in the servo's pulse range:
//! `value = round((pulse - min_us) / (max_us - min_us) x 255)` (x 65535 for 16 bits), so a DMX
//! servo driver set to the same `min_us`..`max_us` for 0..255 (or 0..65535) drives the pulse the
//! rig asks for ([`dmx_value`]). Only the slots up to the highest address in use are sent (Art-Net:
//! rounded up to an even count, as ArtDmx requires); a stream end, the watchdog and a signal
//! send the home values as every other link does, and at the end sACN marks its last three
//! packets "stream terminated" (E1.31 6.2.6) so a receiver lets go at once.

use crate::servo::Link;
use anyhow::{bail, Context, Result};
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use tedi_core::rig::Rig;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Protocol {
    Sacn,
    ArtNet,
}

/// A parsed `sacn:` or `artnet:` link spec.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DmxSpec {
    pub protocol: Protocol,
    /// HOST:PORT.
    pub addr: String,
    pub universe: u16,
}

impl DmxSpec {
    /// `HOST[:PORT][@UNIVERSE]` after the `sacn:` or `artnet:` prefix.
    pub fn parse(protocol: Protocol, rest: &str) -> Result<DmxSpec> {
        let name = match protocol {
            Protocol::Sacn => "sacn",
            Protocol::ArtNet => "artnet",
        };
        let (host, universe) = match rest.rsplit_once('@') {
            Some((h, u)) => (h, Some(u)),
            None => (rest, None),
        };
        let (range, default) = match protocol {
            Protocol::Sacn => (1..=63_999u32, 1),
            Protocol::ArtNet => (0..=32_767u32, 0),
        };
        let universe = match universe {
            Some(u) => match u.parse::<u32>() {
                Ok(v) if range.contains(&v) => v as u16,
                _ => bail!(
                    "--servo {name}:{rest}: universe {u} is not in {}..={} ({})",
                    range.start(),
                    range.end(),
                    if protocol == Protocol::Sacn { "E1.31" } else { "an Art-Net port-address" }
                ),
            },
            None => default,
        };
        if host.is_empty() {
            bail!("--servo {name}:{rest}: give the receiver's HOST (sacn:HOST[:PORT][@UNIVERSE])");
        }
        let port = if protocol == Protocol::Sacn { 5568 } else { 6454 };
        // A host without a port gets the protocol's; a bare IPv6 address its brackets.
        let addr = if host.starts_with('[') {
            if host.contains("]:") {
                host.to_string()
            } else {
                format!("{host}:{port}")
            }
        } else {
            match host.split(':').count() {
                1 => format!("{host}:{port}"),
                2 => host.to_string(),
                _ => format!("[{host}]:{port}"),
            }
        };
        Ok(DmxSpec { protocol, addr, universe })
    }
}

/// Servo `i`'s DMX value for pulse `pulse` (quarter-microseconds): its place in the pulse
/// range, 0..=255 or, with 16 bits, 0..=65535, rounded to nearest.
pub fn dmx_value(rig: &Rig, i: usize, pulse: u16) -> u16 {
    let Some(s) = rig.servos.get(i) else { return 0 };
    let full: i64 = if s.dmx_16 { 65_535 } else { 255 };
    let span = (s.max_pulse - s.min_pulse).max(1);
    let p = (pulse as i64).clamp(s.min_pulse, s.max_pulse) - s.min_pulse;
    ((p * full + span / 2) / span) as u16
}

/// Where a servo's value goes: `(servo, first slot (0-based), 16 bits)`.
pub type Slot = (usize, usize, bool);

/// Which slots each servo fills, and the slot count sent. Refuses an address outside 1..=512 (a 16-bit servo's fine slot included) and two
/// servos on one slot, naming both.
pub fn slots(rig: &Rig) -> Result<(Vec<Slot>, usize)> {
    let mut owner: Vec<Option<usize>> = vec![None; 512];
    let mut out = Vec::new();
    for (i, s) in rig.servos.iter().enumerate() {
        let width = if s.dmx_16 { 2 } else { 1 };
        let last = s.channel as usize + width - 1;
        if s.channel == 0 || last > 512 {
            bail!(
                "rig servo {i} ({}): channel {} is not a DMX address for {} bits (1..={})",
                s.name,
                s.channel,
                8 * width,
                513 - width
            );
        }
        for a in s.channel as usize..=last {
            if let Some(j) = owner[a - 1] {
                bail!(
                    "rig servo {i} ({}): DMX address {a} is also servo {j}'s ({}); a 16-bit servo takes its channel and the next",
                    s.name,
                    rig.servos[j].name
                );
            }
            owner[a - 1] = Some(i);
        }
        out.push((i, s.channel as usize - 1, s.dmx_16));
    }
    let len = out.iter().map(|&(_, a, wide)| a + 1 + wide as usize).max().unwrap_or(1);
    Ok((out, len))
}

pub struct DmxLink {
    spec: DmxSpec,
    sock: UdpSocket,
    to: SocketAddr,
    slots: Vec<Slot>,
    len: usize,
    sequence: u8,
    cid: [u8; 16],
    values: Vec<u8>,
}

/// The source name sACN packets carry.
pub const SOURCE_NAME: &str = "TEDi tedi-sim";
/// E1.31's default priority.
pub const PRIORITY: u8 = 100;

impl DmxLink {
    pub fn open(spec: &DmxSpec, rig: &Rig) -> Result<DmxLink> {
        let (slots, len) = slots(rig)?;
        let to = spec
            .addr
            .to_socket_addrs()
            .with_context(|| format!("DMX receiver {}: not a HOST:PORT", spec.addr))?
            .next()
            .with_context(|| format!("DMX receiver {}: the host has no address", spec.addr))?;
        let sock = UdpSocket::bind(if to.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" })
            .with_context(|| format!("DMX to {}: opening a UDP socket", spec.addr))?;
        // A CID (a UUID, version 4 bits set) for this run of this source.
        let seed = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos())
            ^ ((std::process::id() as u128) << 64);
        let mut cid = [0u8; 16];
        let mut x = seed | 1;
        for b in cid.iter_mut() {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *b = (x >> 56) as u8;
        }
        cid[6] = (cid[6] & 0x0F) | 0x40;
        cid[8] = (cid[8] & 0x3F) | 0x80;
        let len = if spec.protocol == Protocol::ArtNet { len.max(2).div_ceil(2) * 2 } else { len };
        Ok(DmxLink { spec: spec.clone(), sock, to, slots, len, sequence: 0, cid, values: vec![0; len] })
    }

    /// One packet of the current values; `terminated`: sACN's stream-terminated option.
    fn packet(&mut self, terminated: bool) -> Vec<u8> {
        match self.spec.protocol {
            Protocol::Sacn => {
                let p = sacn_packet(&self.cid, self.spec.universe, self.sequence, terminated, &self.values);
                self.sequence = self.sequence.wrapping_add(1);
                p
            }
            Protocol::ArtNet => {
                // Art-Net's sequence runs 1..=255 (0 means "not used").
                self.sequence = if self.sequence == 255 { 1 } else { self.sequence + 1 };
                artdmx_packet(self.spec.universe, self.sequence, &self.values)
            }
        }
    }
}

/// An E1.31 data packet: root, framing and DMP layers, start code 0, then `values`.
pub fn sacn_packet(cid: &[u8; 16], universe: u16, sequence: u8, terminated: bool, values: &[u8]) -> Vec<u8> {
    let n = values.len().min(512);
    let total = 126 + n;
    let mut p = Vec::with_capacity(total);
    let flags_len = |len: usize| (0x7000u16 | len as u16).to_be_bytes();
    // Root layer.
    p.extend_from_slice(&0x0010u16.to_be_bytes());
    p.extend_from_slice(&0u16.to_be_bytes());
    p.extend_from_slice(b"ASC-E1.17\0\0\0");
    p.extend_from_slice(&flags_len(total - 16));
    p.extend_from_slice(&0x0000_0004u32.to_be_bytes());
    p.extend_from_slice(cid);
    // Framing layer.
    p.extend_from_slice(&flags_len(total - 38));
    p.extend_from_slice(&0x0000_0002u32.to_be_bytes());
    let mut name = [0u8; 64];
    name[..SOURCE_NAME.len()].copy_from_slice(SOURCE_NAME.as_bytes());
    p.extend_from_slice(&name);
    p.push(PRIORITY);
    p.extend_from_slice(&0u16.to_be_bytes()); // no synchronisation universe
    p.push(sequence);
    p.push(if terminated { 0x40 } else { 0 });
    p.extend_from_slice(&universe.to_be_bytes());
    // DMP layer.
    p.extend_from_slice(&flags_len(total - 115));
    p.push(0x02);
    p.push(0xa1);
    p.extend_from_slice(&0u16.to_be_bytes());
    p.extend_from_slice(&1u16.to_be_bytes());
    p.extend_from_slice(&(n as u16 + 1).to_be_bytes());
    p.push(0);
    p.extend_from_slice(&values[..n]);
    p
}

/// An ArtDmx packet (Art-Net 4, protocol version 14) to port-address `universe`.
pub fn artdmx_packet(universe: u16, sequence: u8, values: &[u8]) -> Vec<u8> {
    let n = values.len().min(512);
    let mut p = Vec::with_capacity(18 + n);
    p.extend_from_slice(b"Art-Net\0");
    p.extend_from_slice(&0x5000u16.to_le_bytes());
    p.extend_from_slice(&14u16.to_be_bytes());
    p.push(sequence);
    p.push(0); // physical port
    p.push((universe & 0xFF) as u8); // SubUni
    p.push(((universe >> 8) & 0x7F) as u8); // Net
    p.extend_from_slice(&(n as u16).to_be_bytes());
    p.extend_from_slice(&values[..n]);
    p
}

impl Link for DmxLink {
    fn send(&mut self, rig: &Rig, pulses: &[u16], _positions: &[i64]) -> Result<()> {
        for &(i, at, wide) in &self.slots {
            let v = dmx_value(rig, i, pulses.get(i).copied().unwrap_or(0));
            if wide {
                self.values[at] = (v >> 8) as u8;
                self.values[at + 1] = (v & 0xFF) as u8;
            } else {
                self.values[at] = v as u8;
            }
        }
        let p = self.packet(false);
        self.sock.send_to(&p, self.to).with_context(|| format!("sending DMX to {}", self.spec.addr))?;
        Ok(())
    }

    fn name(&self) -> String {
        let p = if self.spec.protocol == Protocol::Sacn { "sacn" } else { "artnet" };
        format!("{p} {} universe {} ({} slots)", self.spec.addr, self.spec.universe, self.len)
    }

    fn finish(&mut self, _rig: &Rig, _out: &std::path::Path, _pictures: bool) -> Result<Vec<std::path::PathBuf>> {
        if self.spec.protocol == Protocol::Sacn {
            for _ in 0..3 {
                let p = self.packet(true);
                let _ = self.sock.send_to(&p, self.to);
            }
        }
        Ok(Vec::new())
    }
}
