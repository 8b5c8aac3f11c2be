//! Serial bus servos: Dynamixel (Protocol 2.0) and Feetech STS, each servo addressed by its
//! bus ID (the rig's `channel`), all goals of one tick in one broadcast Sync Write.
//!
//! Positions are steps of [`STEPS_PER_TURN`] per turn around [`CENTER_STEP`] (the Dynamixel
//! X/MX series in position mode and the Feetech STS series): `CENTER_STEP + direction *
//! angle * 4096 / 360`, the angle being the servo's (the rig's joint-to-servo mapping and limits
//! already applied), rounded to the nearest step and clamped to 0..=4095.
//!
//! - Dynamixel: header `FF FF FD 00`, ID `FE`, length, instruction `83`, then the start address
//!   and data length (16-bit little-endian), per servo its ID and the data; byte stuffing
//!   (`FF FF FD` in the instruction and parameters gets an extra `FD`); CRC-16 (polynomial
//!   0x8005, the table ROBOTIS publishes) over everything before it. Goal Position: address
//!   116, 4 bytes; Torque Enable: address 64, 1 byte.
//! - Feetech STS: header `FF FF`, ID `FE`, length, instruction `83`, start address and data
//!   length (one byte each), per servo its ID and the data (little-endian); checksum: the
//!   complement of the byte sum from the ID on. Goal Position: address 42, 2 bytes; Torque
//!   Enable: address 40, 1 byte.

use anyhow::{Context, Result};
use std::io::Write;
use tedi_core::rig::Rig;

pub const STEPS_PER_TURN: i64 = 4096;
pub const CENTER_STEP: i64 = 2048;

/// The two bus protocols.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Bus {
    Dynamixel,
    Feetech,
}

impl Bus {
    /// Goal Position: control-table address and bytes.
    pub fn goal(self) -> (u16, u16) {
        match self {
            Bus::Dynamixel => (116, 4),
            Bus::Feetech => (42, 2),
        }
    }
    /// Torque Enable: control-table address (one byte).
    pub fn torque(self) -> u16 {
        match self {
            Bus::Dynamixel => 64,
            Bus::Feetech => 40,
        }
    }
    /// The highest servo ID (the broadcast ID 0xFE and the reserved IDs above excluded).
    pub fn last_id(self) -> u8 {
        match self {
            Bus::Dynamixel => 252,
            Bus::Feetech => 253,
        }
    }
    /// The factory baud rate: 57,600 for Dynamixel X, 1,000,000 for Feetech STS.
    pub fn factory_baud(self) -> u32 {
        match self {
            Bus::Dynamixel => 57_600,
            Bus::Feetech => 1_000_000,
        }
    }
    pub fn max_baud(self) -> u32 {
        match self {
            Bus::Dynamixel => 4_500_000,
            Bus::Feetech => 1_000_000,
        }
    }
    /// One Sync Write of `len`-byte values to `address`: (ID, value) per servo.
    pub fn sync_write(self, address: u16, len: u16, items: &[(u8, u32)]) -> Vec<u8> {
        match self {
            Bus::Dynamixel => dynamixel_sync_write(address, len, items),
            Bus::Feetech => feetech_sync_write(address as u8, len as u8, items),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Bus::Dynamixel => "dynamixel",
            Bus::Feetech => "feetech",
        }
    }
}

/// The goal step of an angle (Q16 degrees) for a servo turning `direction` (+1 or -1).
pub fn position_step(deg_q16: i64, direction: i64) -> u32 {
    let steps = (deg_q16 * STEPS_PER_TURN * 2 + 360 * 65536).div_euclid(2 * 360 * 65536);
    (CENTER_STEP + direction.signum() * steps).clamp(0, STEPS_PER_TURN - 1) as u32
}

/// The ROBOTIS CRC-16 (polynomial 0x8005, no reflection, initial value 0).
pub fn dynamixel_crc(bytes: &[u8]) -> u16 {
    let mut crc: u16 = 0;
    for &b in bytes {
        crc ^= (b as u16) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 { (crc << 1) ^ 0x8005 } else { crc << 1 };
        }
    }
    crc
}

/// A Protocol 2.0 packet to `id`: header, length, instruction and parameters stuffed, CRC.
pub fn dynamixel_packet(id: u8, instruction: u8, params: &[u8]) -> Vec<u8> {
    let mut body = vec![instruction];
    body.extend_from_slice(params);
    // Byte stuffing: FF FF FD inside the instruction and parameters becomes FF FF FD FD.
    let mut stuffed = Vec::with_capacity(body.len() + 4);
    for &b in &body {
        stuffed.push(b);
        let n = stuffed.len();
        if n >= 3 && stuffed[n - 3..] == [0xFF, 0xFF, 0xFD] {
            stuffed.push(0xFD);
        }
    }
    let len = (stuffed.len() + 2) as u16;
    let mut p = vec![0xFF, 0xFF, 0xFD, 0x00, id, len as u8, (len >> 8) as u8];
    p.extend_from_slice(&stuffed);
    let crc = dynamixel_crc(&p);
    p.extend([crc as u8, (crc >> 8) as u8]);
    p
}

pub fn dynamixel_sync_write(address: u16, len: u16, items: &[(u8, u32)]) -> Vec<u8> {
    let mut params = vec![address as u8, (address >> 8) as u8, len as u8, (len >> 8) as u8];
    for &(id, v) in items {
        params.push(id);
        params.extend(&v.to_le_bytes()[..len as usize]);
    }
    dynamixel_packet(0xFE, 0x83, &params)
}

pub fn feetech_sync_write(address: u8, len: u8, items: &[(u8, u32)]) -> Vec<u8> {
    let mut p = vec![0xFF, 0xFF, 0xFE, 0, 0x83, address, len];
    for &(id, v) in items {
        p.push(id);
        p.extend(&v.to_le_bytes()[..len as usize]);
    }
    // Instruction, address, data length, parameters and the checksum.
    p[3] = (p.len() - 4 + 1) as u8;
    let sum: u32 = p[2..].iter().map(|&b| b as u32).sum();
    p.push(!(sum as u8));
    p
}

/// The Sync Write of one tick's goals (positions in Q16 degrees, per rig servo).
pub fn goal_bytes(bus: Bus, rig: &Rig, positions: &[i64]) -> Vec<u8> {
    let items: Vec<(u8, u32)> = rig
        .servos
        .iter()
        .zip(positions)
        .map(|(s, &p)| (crate::servo::channel_u8(s), position_step(p, s.direction)))
        .collect();
    let (address, len) = bus.goal();
    bus.sync_write(address, len, &items)
}

/// The Sync Write that turns every rig servo's torque on or off.
pub fn torque_bytes(bus: Bus, rig: &Rig, on: bool) -> Vec<u8> {
    let items: Vec<(u8, u32)> = rig.servos.iter().map(|s| (crate::servo::channel_u8(s), on as u32)).collect();
    bus.sync_write(bus.torque(), 1, &items)
}

/// Bus servos behind a serial port (a half-duplex adapter: U2D2, the Feetech URT-1, ...).
pub struct BusLink<W: Write> {
    pub port: W,
    pub bus: Bus,
    pub label: String,
    /// Turn the torque off at the end (the figure goes limp at home instead of holding it).
    pub release: bool,
    pub reopen: crate::servo::Reopen<W>,
    torque_on: bool,
}

impl<W: Write> BusLink<W> {
    pub fn new(port: W, bus: Bus, label: String, release: bool, reopen: crate::servo::Reopen<W>) -> Self {
        BusLink { port, bus, label, release, reopen, torque_on: false }
    }
    fn write(&mut self, bytes: &[u8]) -> Result<()> {
        self.port.write_all(bytes).context("serial write")?;
        self.port.flush().context("serial flush")
    }
}

impl<W: Write> crate::servo::Link for BusLink<W> {
    fn send(&mut self, rig: &Rig, _pulses: &[u16], positions: &[i64]) -> Result<()> {
        if !self.torque_on {
            // A bus servo ignores goals until its torque is on (again, after a power cut).
            self.write(&torque_bytes(self.bus, rig, true))?;
            self.torque_on = true;
        }
        self.write(&goal_bytes(self.bus, rig, positions))
    }
    fn name(&self) -> String {
        self.label.clone()
    }
    fn reconnect(&mut self, _rig: &Rig) -> Result<()> {
        crate::servo::reopen_port(&mut self.port, &mut self.reopen, &self.label)?;
        // A servo that lost power comes back with its torque off.
        self.torque_on = false;
        Ok(())
    }
    fn finish(&mut self, rig: &Rig, _out: &std::path::Path, _pictures: bool) -> Result<Vec<std::path::PathBuf>> {
        if self.release {
            self.write(&torque_bytes(self.bus, rig, false))?;
        }
        Ok(Vec::new())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_crc_matches_the_protocol_manuals_example() {
        // ROBOTIS e-Manual, Protocol 2.0, "Ping" instruction packet to ID 1: FF FF FD 00 01 03 00 01 19 4E.
        assert_eq!(dynamixel_packet(1, 0x01, &[]), [0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E]);
    }

    #[test]
    fn stuffing_breaks_every_header_pattern_in_the_parameters() {
        let p = dynamixel_packet(1, 0x03, &[0xFF, 0xFF, 0xFD, 0xFF, 0xFF, 0xFD]);
        let body = &p[7..p.len() - 2];
        assert_eq!(body, [0x03, 0xFF, 0xFF, 0xFD, 0xFD, 0xFF, 0xFF, 0xFD, 0xFD]);
        assert_eq!(u16::from_le_bytes([p[5], p[6]]) as usize, body.len() + 2);
    }

    #[test]
    fn angles_map_to_steps_around_the_centre() {
        assert_eq!(position_step(0, 1), 2048);
        assert_eq!(position_step(90 << 16, 1), 3072);
        assert_eq!(position_step(90 << 16, -1), 1024);
        assert_eq!(position_step(-180 << 16, 1), 0);
        assert_eq!(position_step(180 << 16, 1), 4095);
        assert_eq!(position_step(1 << 16, 1), 2059); // 11.38 steps per degree
    }
}
