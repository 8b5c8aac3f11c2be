//! Servo back-ends: what one set of pulses becomes on the wire.
//!
//! - `sim`: virtual servos with first-order dynamics (time constant 60 ms); CSV and plot.
//! - `maestro`: Pololu Maestro over a serial device, "Set Multiple Targets" (compact protocol
//!   `0x9F`, or the Pololu protocol `0xAA, device, 0x1F` when a device number is given), targets
//!   in quarter-microseconds as two 7-bit bytes, one command per run of consecutive channels.
//!   The 6-channel Micro Maestro lacks that command (only the Mini Maestro 12/18/24 have it):
//!   `maestro:DEV+micro` sends "Set Target" (`0x84`, or `0xAA, device, 0x04`) per channel.
//! - `ssc32`: Lynxmotion SSC-32 group move, `#<ch>P<us>...T<ms>\r`.
//! - `pca9685`: NXP PCA9685 over Linux I2C (`linux-embedded-hal`, `pwm-pca9685`), prescale 121
//!   (25 MHz / (4096 x 122) = 50.03 Hz), pulses as 12-bit off counts.
//! - `bottango`, `bottango-tcp`: Bottango's firmware or networked driver (`crate::bottango`).
//! - `dynamixel`, `feetech`: serial bus servos by ID, one Sync Write per tick (`crate::bus`).

use anyhow::{bail, Context, Result};
use std::io::Write;
use std::time::Duration;
use tedi_core::rig::Rig;

/// One servo link. `pulses` are quarter-microseconds, `positions` Q16 degrees, per rig servo.
pub trait Link {
    fn send(&mut self, rig: &Rig, pulses: &[u16], positions: &[i64]) -> Result<()>;
    fn name(&self) -> String;
    /// Called after consecutive failed sends (an unplugged device): reopen if possible.
    fn reconnect(&mut self, _rig: &Rig) -> Result<()> {
        Ok(())
    }
    /// Writes whatever the link recorded (the sim's CSV and plot) into `out`.
    fn finish(&mut self, _rig: &Rig, _out: &std::path::Path, _pictures: bool) -> Result<Vec<std::path::PathBuf>> {
        Ok(Vec::new())
    }
}

/// Fault injection on a link, deterministic from a seed (smoltcp-style): random write errors,
/// an unplugged window (every send fails, reconnects fail until it ends), slow sends, and
/// write timeouts (the send blocks for the port's timeout, then fails, as a serial write to a
/// device that stopped reading).
#[derive(Clone, Debug, Default)]
pub struct FaultPlan {
    pub seed: u64,
    /// Probability that one send fails.
    pub error_rate: f64,
    /// Sends `start..end` (0-based) find the device unplugged.
    pub unplugged: Option<(u64, u64)>,
    /// Every `n`-th send stalls `ms` milliseconds (a slow consumer).
    pub slow: Option<(u64, u64)>,
    /// Sends `start..end` block `ms` milliseconds and then fail with a timeout.
    pub timeouts: Option<(u64, u64, u64)>,
}

pub struct Faulty<L: Link> {
    pub inner: L,
    pub plan: FaultPlan,
    sends: u64,
    state: u64,
    /// Set once the device was unplugged: the old handle stays dead until `reconnect`.
    dead: bool,
    /// Faults injected: write errors, unplugged sends, slow sends, reconnect attempts, timeouts.
    pub injected: [u64; 5],
}

impl<L: Link> Faulty<L> {
    pub fn new(inner: L, plan: FaultPlan) -> Self {
        let state = plan.seed | 1;
        Faulty { inner, plan, sends: 0, state, dead: false, injected: [0; 5] }
    }
    fn unplugged(&self) -> bool {
        self.plan.unplugged.is_some_and(|(a, b)| self.sends >= a && self.sends < b)
    }
}

impl<L: Link> Link for Faulty<L> {
    fn send(&mut self, rig: &Rig, pulses: &[u16], positions: &[i64]) -> Result<()> {
        self.sends += 1;
        self.state ^= self.state << 13;
        self.state ^= self.state >> 7;
        self.state ^= self.state << 17;
        if self.unplugged() || self.dead {
            self.dead = true;
            self.injected[1] += 1;
            bail!("device unplugged (injected)");
        }
        if let Some((a, b, ms)) = self.plan.timeouts {
            if self.sends > a && self.sends <= b {
                self.injected[4] += 1;
                std::thread::sleep(Duration::from_millis(ms));
                return Err(std::io::Error::new(std::io::ErrorKind::TimedOut, "write timed out (injected)"))
                    .context("serial write");
            }
        }
        if let Some((n, ms)) = self.plan.slow {
            if n > 0 && self.sends % n == 0 {
                self.injected[2] += 1;
                std::thread::sleep(Duration::from_millis(ms));
            }
        }
        if (self.state >> 11) as f64 / (1u64 << 53) as f64 <= self.plan.error_rate {
            self.injected[0] += 1;
            bail!("write error (injected)");
        }
        self.inner.send(rig, pulses, positions)
    }
    fn name(&self) -> String {
        format!("{} with injected faults", self.inner.name())
    }
    fn reconnect(&mut self, rig: &Rig) -> Result<()> {
        self.injected[3] += 1;
        if self.unplugged() {
            bail!("still unplugged");
        }
        self.inner.reconnect(rig)?;
        self.dead = false;
        Ok(())
    }
    fn finish(&mut self, rig: &Rig, out: &std::path::Path, pictures: bool) -> Result<Vec<std::path::PathBuf>> {
        self.inner.finish(rig, out, pictures)
    }
}

/// The serial links' default rate (the Maestro's and the SSC-32's usual setting, and the rate
/// Bottango's firmware opens its USB serial port at).
pub const DEFAULT_BAUD: u32 = 115_200;

/// The baud rate a serial link runs at: `baud`, the rate in a bus link's spec, or the link's
/// default ([`DEFAULT_BAUD`]; a bus's factory rate), refused when the link is not serial, the
/// rate is outside 1,200 up to the link's maximum (1,000,000; Dynamixel 4,500,000), or one
/// update of the rig's servos at its rate does not fit (10 bits per byte; the widest update
/// counted: every pulse at 4 digits, every Bottango servo changing).
pub fn link_baud(spec: &LinkSpec, rig: &Rig, baud: Option<u32>) -> Result<u32> {
    let widest: Vec<u16> = rig.servos.iter().map(|_| 9999 * 4).collect();
    let (bytes, default, max) = match spec {
        LinkSpec::Maestro { device, micro, .. } => {
            let bytes =
                if *micro { maestro_micro_bytes(rig, &widest, *device) } else { maestro_bytes(rig, &widest, *device) };
            (bytes.len(), DEFAULT_BAUD, 1_000_000)
        }
        LinkSpec::Ssc32 { .. } => {
            (ssc32_bytes(rig, &widest, 1000 / rig.update_hz.max(1)).len(), DEFAULT_BAUD, 1_000_000)
        }
        // Every servo changing in one tick, each `sCI,<pin>,<movement>,h<sum>`.
        LinkSpec::Bottango { .. } => (rig.servos.len() * "sCI,69,8192,h9999\n".len(), DEFAULT_BAUD, 1_000_000),
        LinkSpec::Bus { bus, baud: in_spec, .. } => {
            if let (Some(a), Some(b)) = (in_spec, baud) {
                if *a != b {
                    bail!("{}: the link gives {a} baud and --baud {b}; give one", spec.kind());
                }
            }
            let (address, len) = bus.goal();
            let items: Vec<(u8, u32)> = rig.servos.iter().map(|s| (channel_u8(s), u32::MAX)).collect();
            let bytes = bus.sync_write(address, len, &items).len();
            return check_rate(spec, rig, bytes, baud.or(*in_spec).unwrap_or(bus.factory_baud()), bus.max_baud());
        }
        LinkSpec::Sim | LinkSpec::Pca9685 { .. } | LinkSpec::BottangoTcp { .. } | LinkSpec::Dmx(_) => {
            if let Some(b) = baud {
                bail!(
                    "--baud {b} applies to the serial links (maestro, ssc32, bottango, dynamixel, feetech), not to {}",
                    spec.kind()
                );
            }
            return Ok(DEFAULT_BAUD);
        }
    };
    check_rate(spec, rig, bytes, baud.unwrap_or(default), max)
}

/// Refuses a rate outside 1,200..=`max` or too slow for `bytes` per update at the rig's rate.
fn check_rate(spec: &LinkSpec, rig: &Rig, bytes: usize, baud: u32, max: u32) -> Result<u32> {
    if !(1_200..=max).contains(&baud) {
        bail!("{}: {baud} baud is outside 1200..={max}", spec.kind());
    }
    let needed = bytes as u64 * 10 * rig.update_hz as u64;
    if needed > baud as u64 {
        bail!(
            "{}: one update of {} servos is {bytes} bytes, {needed} baud at the rig's {} Hz; {baud} baud is too slow \
             (raise the link's rate, or lower update_hz or the servo count)",
            spec.kind(),
            rig.servos.len(),
            rig.update_hz
        );
    }
    Ok(baud)
}

/// Refuses a rig whose channel numbers the link cannot address, before anything is opened or
/// written: a Pololu Maestro has at most 24 channels (0..=23; its commands carry the channel
/// as a 7-bit data byte), an SSC-32 32 (0..=31), a PCA9685 16 (0..=15), a bus its IDs (each
/// servo its own); a Bottango rig must fit the curves' resolution.
pub fn check_channels(spec: &LinkSpec, rig: &Rig) -> Result<()> {
    let (device, last) = match spec {
        LinkSpec::Sim => return Ok(()),
        // DMX addresses 1..=512, 16-bit servos two of them, none shared.
        LinkSpec::Dmx(_) => return crate::dmx::slots(rig).map(|_| ()),
        LinkSpec::Maestro { micro: true, .. } => ("a Pololu Micro Maestro", 5),
        LinkSpec::Maestro { .. } => ("a Pololu Maestro", 23),
        LinkSpec::Ssc32 { .. } => ("an SSC-32", 31),
        LinkSpec::Pca9685 { .. } => ("a PCA9685", 15),
        // Bottango pins: the firmware's boards have at most 70 (an Arduino Mega); the networked
        // driver takes any identifier.
        LinkSpec::Bottango { .. } => ("a Bottango board", 69),
        LinkSpec::BottangoTcp { .. } => ("a Bottango driver", u8::MAX),
        LinkSpec::Bus { bus: crate::bus::Bus::Dynamixel, .. } => ("a Dynamixel bus (IDs)", 252),
        LinkSpec::Bus { bus: crate::bus::Bus::Feetech, .. } => ("a Feetech bus (IDs)", 253),
    };
    if let LinkSpec::Bottango { .. } | LinkSpec::BottangoTcp { .. } = spec {
        crate::bottango::check_rig(rig)?;
    }
    for (i, s) in rig.servos.iter().enumerate() {
        if s.channel > last as u16 {
            bail!("rig servo {i} ({}): channel {} does not exist on {device} (channels 0..={last})", s.name, s.channel);
        }
    }
    if let LinkSpec::Bus { .. } = spec {
        let mut seen = [false; 256];
        for (i, s) in rig.servos.iter().enumerate() {
            if std::mem::replace(&mut seen[channel_u8(s) as usize], true) {
                bail!("rig servo {i} ({}): bus ID {} is used by another servo", s.name, s.channel);
            }
        }
    }
    Ok(())
}

/// A servo's channel on a link whose channels fit a byte (every link but DMX; each link's
/// range is checked before it opens, `check_channels`).
pub fn channel_u8(s: &tedi_core::rig::Servo) -> u8 {
    u8::try_from(s.channel).unwrap_or(u8::MAX)
}

/// Servos of a rig sorted by channel, as (channel, pulse).
fn by_channel(rig: &Rig, pulses: &[u16]) -> Vec<(u8, u16)> {
    let mut v: Vec<(u8, u16)> = rig.servos.iter().zip(pulses).map(|(s, &p)| (channel_u8(s), p)).collect();
    v.sort_by_key(|&(c, _)| c);
    v
}

/// Maestro "Set Multiple Targets" commands for these pulses.
pub fn maestro_bytes(rig: &Rig, pulses: &[u16], device: Option<u8>) -> Vec<u8> {
    let servos = by_channel(rig, pulses);
    let mut out = Vec::new();
    let mut i = 0;
    while i < servos.len() {
        let mut j = i + 1;
        while j < servos.len() && servos[j].0 == servos[j - 1].0 + 1 {
            j += 1;
        }
        match device {
            None => out.push(0x9F),
            Some(d) => out.extend([0xAA, d & 0x7F, 0x1F]),
        }
        out.push((j - i) as u8);
        out.push(servos[i].0);
        for &(_, p) in &servos[i..j] {
            out.push((p & 0x7F) as u8);
            out.push(((p >> 7) & 0x7F) as u8);
        }
        i = j;
    }
    out
}

/// Maestro "Set Target" commands, one per servo in channel order: what the Micro Maestro,
/// which has no "Set Multiple Targets", understands (compact `0x84, channel, low, high`, or the
/// Pololu protocol `0xAA, device, 0x04, channel, low, high`).
pub fn maestro_micro_bytes(rig: &Rig, pulses: &[u16], device: Option<u8>) -> Vec<u8> {
    let mut out = Vec::new();
    for (c, p) in by_channel(rig, pulses) {
        match device {
            None => out.push(0x84),
            Some(d) => out.extend([0xAA, d & 0x7F, 0x04]),
        }
        out.extend([c, (p & 0x7F) as u8, ((p >> 7) & 0x7F) as u8]);
    }
    out
}

/// An SSC-32 group move reaching the pulses in `time_ms`.
pub fn ssc32_bytes(rig: &Rig, pulses: &[u16], time_ms: u32) -> Vec<u8> {
    let mut s = String::new();
    for (c, p) in by_channel(rig, pulses) {
        // Quarter-microseconds to microseconds, rounded.
        s.push_str(&format!("#{c}P{}", (p as u32 + 2) / 4));
    }
    s.push_str(&format!("T{time_ms}\r"));
    s.into_bytes()
}

/// A serial device speaking one of the two serial protocols.
pub struct Serial<W: Write> {
    pub port: W,
    pub protocol: SerialProtocol,
    pub label: String,
    /// Reopens the device after it was unplugged (`None`: the port cannot be reopened).
    pub reopen: Reopen<W>,
}

#[derive(Clone, Copy, Debug)]
pub enum SerialProtocol {
    Maestro {
        device: Option<u8>,
    },
    /// A Micro Maestro: "Set Target" per channel ([`maestro_micro_bytes`]).
    MaestroMicro {
        device: Option<u8>,
    },
    Ssc32 {
        time_ms: u32,
    },
}

impl<W: Write> Link for Serial<W> {
    fn send(&mut self, rig: &Rig, pulses: &[u16], _positions: &[i64]) -> Result<()> {
        let bytes = match self.protocol {
            SerialProtocol::Maestro { device } => maestro_bytes(rig, pulses, device),
            SerialProtocol::MaestroMicro { device } => maestro_micro_bytes(rig, pulses, device),
            SerialProtocol::Ssc32 { time_ms } => ssc32_bytes(rig, pulses, time_ms),
        };
        self.port.write_all(&bytes).context("serial write")?;
        self.port.flush().context("serial flush")?;
        Ok(())
    }
    fn name(&self) -> String {
        self.label.clone()
    }
    fn reconnect(&mut self, _rig: &Rig) -> Result<()> {
        reopen_port(&mut self.port, &mut self.reopen, &self.label)
    }
}

/// How a serial link reopens its device after it was unplugged (`None`: it cannot).
pub type Reopen<W> = Option<Box<dyn FnMut() -> Result<W> + Send>>;

/// Replaces `port` by a freshly opened one, or says that `label` cannot be reopened.
pub fn reopen_port<W>(port: &mut W, reopen: &mut Reopen<W>, label: &str) -> Result<()> {
    match reopen {
        Some(f) => {
            *port = f()?;
            Ok(())
        }
        None => bail!("{label} cannot be reopened"),
    }
}

/// Opens a serial device (no libudev: `serialport` without default features).
pub fn open_serial(path: &str, baud: u32) -> Result<Box<dyn serialport::SerialPort>> {
    serialport::new(path, baud).timeout(Duration::from_millis(100)).open().with_context(|| format!("opening {path}"))
}

pub use tedi_firmware_example::pca9685::{counts as pca9685_counts, Pca9685Board, PRESCALE as PCA9685_PRESCALE};
use tedi_firmware_example::Board;

/// The firmware's PCA9685 board on a host I2C bus.
pub struct Pca9685Link<I2C: embedded_hal::i2c::I2c> {
    pub board: Pca9685Board<I2C>,
    pub label: String,
}

impl<I2C: embedded_hal::i2c::I2c> Pca9685Link<I2C>
where
    I2C::Error: std::fmt::Debug,
{
    pub fn new(i2c: I2C, address: u8, label: String) -> Result<Self> {
        let board = Pca9685Board::new(i2c, address)
            .map_err(|e| anyhow::anyhow!("PCA9685 set-up (address {address:#x}, prescale, wake): {e:?}"))?;
        Ok(Pca9685Link { board, label })
    }
}

impl<I2C: embedded_hal::i2c::I2c> Link for Pca9685Link<I2C>
where
    I2C::Error: std::fmt::Debug,
{
    fn send(&mut self, rig: &Rig, pulses: &[u16], _positions: &[i64]) -> Result<()> {
        self.board.set_pulses(rig, pulses).map_err(|e| anyhow::anyhow!("PCA9685 write: {e:?}"))
    }
    fn name(&self) -> String {
        self.label.clone()
    }
}

/// Ticks the virtual servos keep for `servos.csv` and `servos.png`: the first 20 minutes at
/// 50 Hz, so an endless stream with `--servo sim` stays within constant memory.
pub const SIM_LOG_TICKS: usize = 60_000;

/// Virtual servos: first-order lag behind the command.
pub struct Sim {
    pub tau_s: f64,
    pub dt_s: f64,
    pub reached: Vec<f64>,
    /// Per tick of the first [`SIM_LOG_TICKS`]: commanded and reached degrees per servo.
    pub log: Vec<(Vec<f64>, Vec<f64>)>,
}

impl Sim {
    pub fn new(rig: &Rig) -> Sim {
        Sim {
            tau_s: 0.06,
            dt_s: 1.0 / rig.update_hz as f64,
            reached: rig.servos.iter().map(|s| s.home as f64 / 65536.0).collect(),
            log: Vec::new(),
        }
    }

    pub fn csv(&self, rig: &Rig) -> String {
        let mut s = String::from("time_s");
        for sv in &rig.servos {
            s.push_str(&format!(",{0}_commanded_deg,{0}_reached_deg", sv.name));
        }
        s.push('\n');
        for (t, (c, r)) in self.log.iter().enumerate() {
            s.push_str(&format!("{:.3}", t as f64 * self.dt_s));
            for (a, b) in c.iter().zip(r) {
                s.push_str(&format!(",{a:.3},{b:.3}"));
            }
            s.push('\n');
        }
        s
    }
}

impl Link for Sim {
    fn finish(&mut self, rig: &Rig, out: &std::path::Path, pictures: bool) -> Result<Vec<std::path::PathBuf>> {
        let mut files = Vec::new();
        let csv = out.join("servos.csv");
        std::fs::write(&csv, self.csv(rig))?;
        files.push(csv);
        if pictures {
            let limits: Vec<(f64, f64)> =
                rig.servos.iter().map(|s| (s.min as f64 / 65536.0, s.max as f64 / 65536.0)).collect();
            let png = out.join("servos.png");
            let names: Vec<&str> = rig.servos.iter().map(|s| s.name).collect();
            std::fs::write(&png, crate::picture::servo_plot(&names, &limits, &self.log, self.dt_s)?)?;
            files.push(png);
        }
        Ok(files)
    }
    fn send(&mut self, _rig: &Rig, _pulses: &[u16], positions: &[i64]) -> Result<()> {
        let k = 1.0 - (-self.dt_s / self.tau_s).exp();
        let cmd: Vec<f64> = positions.iter().map(|&p| p as f64 / 65536.0).collect();
        for (r, c) in self.reached.iter_mut().zip(&cmd) {
            *r += (c - *r) * k;
        }
        if self.log.len() < SIM_LOG_TICKS {
            self.log.push((cmd, self.reached.clone()));
        }
        Ok(())
    }
    fn name(&self) -> String {
        "sim".into()
    }
}

/// `kind[:path][@option]`, e.g. `sim`, `maestro:/dev/ttyACM0`, `maestro:/dev/ttyACM0@12`
/// (device number), `maestro:/dev/ttyACM0+micro` (a Micro Maestro; also `...@12+micro`), `ssc32:/dev/ttyUSB0`, `pca9685:/dev/i2c-1@0x40`, `bottango:/dev/ttyUSB0`,
/// `bottango-tcp:127.0.0.1:59225` (where TEDi listens for the networked driver),
/// `dynamixel:/dev/ttyUSB0@1000000`, `feetech:/dev/ttyACM0+release` (baud rate optional;
/// `+release`: torque off once home at the end).
#[derive(Clone, Debug, PartialEq)]
pub enum LinkSpec {
    Sim,
    Maestro {
        path: String,
        device: Option<u8>,
        /// A Micro Maestro (6 channels, no "Set Multiple Targets"): one "Set Target" per servo.
        micro: bool,
    },
    Ssc32 {
        path: String,
    },
    Pca9685 {
        path: String,
        address: u8,
    },
    /// Bottango's Arduino/ESP32 firmware over serial (hashed commands).
    Bottango {
        path: String,
    },
    /// Bottango's networked driver, which connects to `addr` (TEDi listens there).
    BottangoTcp {
        addr: String,
    },
    /// DMX512 over sACN (E1.31) or Art-Net to a receiver (`crate::dmx`).
    Dmx(crate::dmx::DmxSpec),
    /// Dynamixel Protocol 2.0 or Feetech STS bus servos; `release`: torque off at the end.
    Bus {
        bus: crate::bus::Bus,
        path: String,
        baud: Option<u32>,
        release: bool,
    },
}

impl LinkSpec {
    /// The link's name as `--servo` spells it.
    pub fn kind(&self) -> &'static str {
        match self {
            LinkSpec::Sim => "sim",
            LinkSpec::Maestro { .. } => "maestro",
            LinkSpec::Ssc32 { .. } => "ssc32",
            LinkSpec::Pca9685 { .. } => "pca9685",
            LinkSpec::Bottango { .. } => "bottango",
            LinkSpec::BottangoTcp { .. } => "bottango-tcp",
            LinkSpec::Dmx(d) if d.protocol == crate::dmx::Protocol::Sacn => "sacn",
            LinkSpec::Dmx(_) => "artnet",
            LinkSpec::Bus { bus, .. } => bus.name(),
        }
    }
}

impl LinkSpec {
    /// Whether `--baud` applies to it.
    pub fn is_serial(&self) -> bool {
        matches!(
            self,
            LinkSpec::Maestro { .. } | LinkSpec::Ssc32 { .. } | LinkSpec::Bottango { .. } | LinkSpec::Bus { .. }
        )
    }
}

/// One link and the rig servos (indices, in rig order) it drives.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkGroup {
    pub spec: LinkSpec,
    pub servos: Vec<usize>,
}

/// `--servo`: one link for the whole rig, or groups `LINK=SERVOS;LINK=SERVOS...` (the command
/// line's repeated `--servo` joined by `;`), SERVOS a comma list of servo names, indices and
/// index ranges (`0-5`), every rig servo in exactly one group.
pub fn parse_links(text: &str, rig: &Rig) -> Result<Vec<LinkGroup>> {
    let parts: Vec<&str> = text.split(';').collect();
    let n = rig.servos.len();
    if parts.len() == 1 && !parts[0].contains('=') {
        return Ok(vec![LinkGroup { spec: parse_link(parts[0])?, servos: (0..n).collect() }]);
    }
    let mut owner: Vec<Option<usize>> = vec![None; n];
    let mut groups = Vec::new();
    for (g, part) in parts.iter().enumerate() {
        let (link, list) = part.rsplit_once('=').with_context(|| {
            format!("servo link '{part}': with several links each names its servos, LINK=SERVOS (e.g. dynamixel:/dev/ttyUSB0=0-5)")
        })?;
        let mut servos = Vec::new();
        for item in list.split(',').map(str::trim) {
            let range = match item.split_once('-').map(|(a, b)| (a.parse::<usize>(), b.parse::<usize>())) {
                Some((Ok(a), Ok(b))) if a <= b => a..=b,
                _ => {
                    match item.parse::<usize>() {
                        Ok(i) => i..=i,
                        Err(_) => match rig.servos.iter().position(|s| s.name == item) {
                            Some(i) => i..=i,
                            None => {
                                let names: Vec<&str> = rig.servos.iter().map(|s| s.name).collect();
                                bail!("servo link '{part}': '{item}' is not a servo of the rig (0..={}, or one of {names:?})", n - 1)
                            }
                        },
                    }
                }
            };
            for i in range {
                if i >= n {
                    bail!("servo link '{part}': the rig has servos 0..={}, not {i}", n - 1);
                }
                if let Some(other) = owner[i].replace(g) {
                    bail!("rig servo {i} ({}) is in two links: '{}' and '{part}'", rig.servos[i].name, parts[other]);
                }
                servos.push(i);
            }
        }
        servos.sort_unstable();
        groups.push(LinkGroup { spec: parse_link(link)?, servos });
    }
    if let Some(i) = owner.iter().position(Option::is_none) {
        bail!("rig servo {i} ({}) is in no link: name it in one of the --servo groups", rig.servos[i].name);
    }
    Ok(groups)
}

/// The rig restricted to these servos (in this order).
pub fn sub_rig<'a>(rig: &Rig<'a>, servos: &[usize]) -> Rig<'a> {
    let mut r = rig.clone();
    r.servos.clear();
    for &i in servos {
        if let Some(s) = rig.servos.get(i) {
            let _ = r.servos.push(*s);
        }
    }
    r
}

/// Several links, each driving its group of the rig's servos.
pub struct Multi<'a> {
    pub parts: Vec<(Box<dyn Link + 'a>, Vec<usize>, Rig<'a>)>,
}

impl Link for Multi<'_> {
    fn send(&mut self, _rig: &Rig, pulses: &[u16], positions: &[i64]) -> Result<()> {
        let mut first_error = None;
        for (link, servos, sub) in &mut self.parts {
            let p: Vec<u16> = servos.iter().map(|&i| pulses[i]).collect();
            let q: Vec<i64> = servos.iter().map(|&i| positions[i]).collect();
            // Every group gets its tick even when another's link fails.
            if let Err(e) = link.send(sub, &p, &q) {
                first_error.get_or_insert(e.context(link.name()));
            }
        }
        first_error.map_or(Ok(()), Err)
    }
    fn name(&self) -> String {
        let names: Vec<String> = self.parts.iter().map(|(l, s, _)| format!("{} (servos {s:?})", l.name())).collect();
        names.join(" + ")
    }
    fn reconnect(&mut self, _rig: &Rig) -> Result<()> {
        for (link, _, sub) in &mut self.parts {
            link.reconnect(sub)?;
        }
        Ok(())
    }
    /// Each group's files are written into a folder of its own, then moved into `out`: a
    /// name that two groups write (two `sim` groups' `servos.csv`) gets the group's number,
    /// `servos-2.csv`; a name only one group writes keeps it.
    fn finish(&mut self, _rig: &Rig, out: &std::path::Path, pictures: bool) -> Result<Vec<std::path::PathBuf>> {
        let mut written = Vec::new();
        for (k, (link, _, sub)) in self.parts.iter_mut().enumerate() {
            let dir = out.join(format!("group-{}", k + 1));
            std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
            written.extend(link.finish(sub, &dir, pictures)?.into_iter().map(|f| (k + 1, f)));
        }
        let name = |f: &std::path::Path| f.file_name().unwrap_or_default().to_os_string();
        let mut files = Vec::new();
        for (k, f) in &written {
            let shared = written.iter().filter(|(_, g)| name(g) == name(f)).count() > 1;
            let dest = if shared {
                let stem = f.file_stem().unwrap_or_default().to_string_lossy();
                let ext = f.extension().map(|e| format!(".{}", e.to_string_lossy())).unwrap_or_default();
                out.join(format!("{stem}-{k}{ext}"))
            } else {
                out.join(name(f))
            };
            std::fs::rename(f, &dest).with_context(|| format!("moving {} to {}", f.display(), dest.display()))?;
            files.push(dest);
        }
        for k in 1..=self.parts.len() {
            let _ = std::fs::remove_dir(out.join(format!("group-{k}")));
        }
        Ok(files)
    }
}

/// A `+FLAG` ending a link spec's path or its `@` option (`feetech:/dev/ttyUSB0+release`,
/// `maestro:/dev/ttyACM0@12+micro`): both without it, and whether it was there.
fn strip_flag<'a>(path: &'a str, opt: Option<&'a str>, flag: &str) -> (&'a str, Option<&'a str>, bool) {
    let (opt, in_opt) = match opt.map(|o| o.strip_suffix(flag).map_or((o, false), |b| (b, true))) {
        Some((o, f)) => (Some(o).filter(|o| !o.is_empty()), f),
        None => (None, false),
    };
    match path.strip_suffix(flag) {
        Some(p) => (p, opt, true),
        None => (path, opt, in_opt),
    }
}

pub fn parse_link(spec: &str) -> Result<LinkSpec> {
    let (kind, rest) = spec.split_once(':').unwrap_or((spec, ""));
    let (path, opt) = rest.split_once('@').map_or((rest, None), |(p, o)| (p, Some(o)));
    let need_path = |what: &str| -> Result<String> {
        if path.is_empty() {
            bail!("servo link '{spec}': {what} needs a device path, e.g. {what}:/dev/ttyACM0");
        }
        Ok(path.to_string())
    };
    Ok(match kind {
        "sim" => LinkSpec::Sim,
        "maestro" => {
            let (path, opt, micro) = strip_flag(path, opt, "+micro");
            if path.is_empty() {
                bail!("servo link '{spec}': maestro needs a device path, e.g. maestro:/dev/ttyACM0");
            }
            let device = opt
                .map(|o| {
                    o.parse::<u8>()
                        .ok()
                        .filter(|d| *d < 128)
                        .with_context(|| format!("servo link '{spec}': maestro device number '{o}' must be 0..=127"))
                })
                .transpose()?;
            LinkSpec::Maestro { path: path.to_string(), device, micro }
        }
        "ssc32" => LinkSpec::Ssc32 { path: need_path("ssc32")? },
        "pca9685" => {
            let address = match opt {
                None => 0x40,
                Some(o) => {
                    let v = o.strip_prefix("0x").map_or_else(|| o.parse::<u8>(), |h| u8::from_str_radix(h, 16));
                    v.ok().filter(|a| (0x03..=0x77).contains(a)).with_context(|| format!("bad I2C address '{o}'"))?
                }
            };
            LinkSpec::Pca9685 { path: need_path("pca9685")?, address }
        }
        "bottango" => LinkSpec::Bottango { path: need_path("bottango")? },
        "sacn" => LinkSpec::Dmx(crate::dmx::DmxSpec::parse(crate::dmx::Protocol::Sacn, rest)?),
        "artnet" => LinkSpec::Dmx(crate::dmx::DmxSpec::parse(crate::dmx::Protocol::ArtNet, rest)?),
        "bottango-tcp" => {
            if rest.rsplit_once(':').is_none_or(|(h, p)| h.is_empty() || p.parse::<u16>().is_err()) {
                bail!(
                    "servo link '{spec}': bottango-tcp needs HOST:PORT to listen on, e.g. bottango-tcp:127.0.0.1:59225"
                );
            }
            LinkSpec::BottangoTcp { addr: rest.to_string() }
        }
        "dynamixel" | "feetech" => {
            let bus = if kind == "dynamixel" { crate::bus::Bus::Dynamixel } else { crate::bus::Bus::Feetech };
            let (path, opt, release) = strip_flag(path, opt, "+release");
            if path.is_empty() {
                bail!("servo link '{spec}': {kind} needs a device path, e.g. {kind}:/dev/ttyUSB0@1000000");
            }
            let baud = opt
                .map(|o| {
                    o.parse::<u32>()
                        .ok()
                        .with_context(|| format!("servo link '{spec}': baud rate '{o}' is not a number"))
                })
                .transpose()?;
            LinkSpec::Bus { bus, path: path.to_string(), baud, release }
        }
        _ => bail!(
            "unknown servo link '{kind}' (sim, maestro, ssc32, pca9685, bottango, bottango-tcp, dynamixel, feetech, sacn or artnet)"
        ),
    })
}
