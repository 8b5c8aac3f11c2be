//! TEDi firmware logic, board-independent: the default model's blob in flash, a static arena
//! sized by the core's constant, the streamer frame after frame, the core's rig mapping to
//! servo pulses, and one JSON line (`serde-json-core`) per frame and per servo tick.
//!
//! The same code runs on the host (`cargo run -p tedi-firmware-example`), which is how the
//! host/firmware comparison gets its reference: identical lines, bit for bit.
#![no_std]
#![forbid(unsafe_code)]

mod command_reader;
pub mod pca9685;

use command_reader::CommandReader;
pub use command_reader::{CommandPort, BOOT_WAIT_READS, MAX_QUEUED_COMMANDS, MAX_QUEUED_LINE, QUIET_READS};

use serde::Serialize;
use tedi_core::blob::{arena_len_of, crc32, Aligned4, Model};
use tedi_core::decode::{Decoder, Pose};
use tedi_core::rig::{targets_with_gaze, Driver, Rig, MAX_SERVOS};
use tedi_core::stream::{Primer, Streamer};
use tedi_core::Error;

pub use tedi_core::FeatureLayout;

/// The feature layout of the cmu-dance skeleton (21 joints, 4 contact points), checked at
/// compile time so a layout change is noticed here first.
pub const CMU_DANCE_LAYOUT: FeatureLayout = FeatureLayout::new(21, 4);
const _: () = assert!(CMU_DANCE_LAYOUT.channels() == 260);

const BLOB_BYTES: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/model.tedi"));
const BLOB_LEN: usize = BLOB_BYTES.len();

/// The default model's weight blob, or the one the build's `TEDI_FW_BLOB` names (in
/// `.rodata`, i.e. flash).
pub static BLOB: Aligned4<[u8; BLOB_LEN]> = Aligned4(*include_bytes!(concat!(env!("OUT_DIR"), "/model.tedi")));

/// Arena elements the default model needs, known at compile time from the blob header.
pub const ARENA_LEN: usize = arena_len_of(BLOB_BYTES);
const _: () = assert!(ARENA_LEN > 0, "the bundled blob has no valid header");

/// The rig the example drives.
pub const RIG_JSON: &str = include_str!("../../rigs/upper-body.json");

/// What a board provides: servo outputs and a clock for the measurements. Text goes to any
/// `core::fmt::Write` (semihosting on QEMU, a UART on a real board).
pub trait Board {
    type Error;
    /// Sets every rig servo's pulse (quarter-microseconds), in rig order.
    fn set_pulses(&mut self, rig: &Rig, pulses: &[u16]) -> Result<(), Self::Error>;
    /// A monotonic counter (any unit) for timing frames; return 0 where there is none.
    fn now(&mut self) -> u64;
    /// The next byte of the command line input (the UART), if one has arrived. With
    /// `in_line` (a line has begun) it may wait briefly for the rest of the line; otherwise
    /// it never waits. A board without input keeps the default.
    fn read_byte(&mut self, in_line: bool) -> Option<u8> {
        let _ = in_line;
        None
    }
}

/// A board without servos or clock: the host reference runs and the tests use it.
pub struct NoBoard;

impl Board for NoBoard {
    type Error = ();
    fn set_pulses(&mut self, _: &Rig, _: &[u16]) -> Result<(), ()> {
        Ok(())
    }
    fn now(&mut self) -> u64 {
        0
    }
}

/// Servo outputs as embedded-hal 1.0 PWM channels (`SetDutyCycle`), one per rig channel
/// number, with a 20 ms period (50 Hz): duty = pulse / period.
pub struct PwmBank<P, const N: usize> {
    pub channels: [P; N],
    pub period_us: u32,
}

impl<P: embedded_hal::pwm::SetDutyCycle, const N: usize> Board for PwmBank<P, N> {
    type Error = P::Error;
    fn set_pulses(&mut self, rig: &Rig, pulses: &[u16]) -> Result<(), P::Error> {
        for (s, &p) in rig.servos.iter().zip(pulses) {
            if let Some(ch) = self.channels.get_mut(s.channel as usize) {
                let max = ch.max_duty_cycle() as u64;
                let duty = (p as u64 * max / (4 * self.period_us as u64)).min(max) as u16;
                ch.set_duty_cycle(duty)?;
            }
        }
        Ok(())
    }
    fn now(&mut self) -> u64 {
        0
    }
}

/// What the firmware streams.
#[derive(Clone, Copy, Debug)]
pub struct Config {
    pub frames: u32,
    /// Frames per network pass (selects the blob's schedule).
    pub block: usize,
    pub primer: usize,
    pub seed: u64,
    /// Rig-aware sampling: every pass projects its clean frames into the rig's soft limits
    /// (`tedi_core::limits`).
    pub limits: bool,
    /// The style streamed from the first frame (an index of the blob's style table; 0, "any",
    /// unstyled).
    pub style: usize,
}

#[derive(Clone, Copy, Debug, Default)]
pub struct Report {
    pub frames: u32,
    pub ticks: u64,
    pub saturations: u64,
    /// Board clock per emitted frame (network pass share, decoding and mapping included).
    pub total_frame_time: u64,
    pub max_frame_time: u64,
    pub link_errors: u32,
    /// Joints of predicted clean frames moved into the rig's limits.
    pub projected_joints: u32,
}

#[derive(Serialize)]
struct FrameLine {
    frame: u64,
    /// CRC-32 of the frame's i16 values (little-endian), in the buffer format.
    crc: u32,
    /// Root x, height, z in Q16 metres; heading as a binary angle.
    root: [i32; 3],
    heading: u32,
    /// CRC-32 of every joint's rotation matrix (Q30 bits, little-endian).
    rotations: u32,
    /// Contact flags, bit k for contact point k.
    contacts: u8,
}

#[derive(Serialize)]
struct TickLine<'a> {
    tick: u64,
    pulses: &'a [u16],
}

fn write_json<W: core::fmt::Write, T: Serialize>(out: &mut W, v: &T) {
    let mut buf = [0u8; 384];
    if let Ok(n) = serde_json_core::to_slice(v, &mut buf) {
        if let Some(s) = buf.get(..n).and_then(|b| core::str::from_utf8(b).ok()) {
            let _ = out.write_str(s);
            let _ = out.write_str("\n");
        }
    }
}

/// The motion itself, without I/O: streams `cfg.frames` frames and ticks the servos at the
/// rig's rate, calling `on_frame(index, frame, pose)` for every emitted frame and
/// `on_tick(tick, rig, pulses)` for every servo tick (its result: whether the pulses reached
/// the servos). The reference mode ([`run`]) prints both; the real-time firmware hands the
/// ticks to a timer interrupt. `clock` times each frame's work for the report. With a `port`,
/// live commands (`tedi_core::live`) are read before every frame and answered there; a
/// command with a `frame` waits for that output frame, so a timed script gives the same
/// stream wherever it runs.
#[allow(clippy::too_many_arguments)]
pub fn stream<F, T>(
    blob: &[u8],
    rig_json: &str,
    arena: &mut [i16],
    cfg: &Config,
    clock: &mut dyn FnMut() -> u64,
    mut port: Option<&mut dyn CommandPort>,
    mut on_frame: F,
    mut on_tick: T,
) -> Result<Report, Error>
where
    F: FnMut(u64, &[i16], &Pose),
    T: FnMut(u64, &Rig, &[u16]) -> bool,
{
    let model = Model::parse(blob)?;
    let rig = Rig::parse(rig_json.as_bytes(), &model)?;
    let schedule = model.schedule_for_block(cfg.block)?;
    let mut st = Streamer::new(&model, schedule, arena, Primer::Bundled(cfg.primer), cfg.seed)?;
    if cfg.limits {
        st.set_limits(tedi_core::limits::JointLimits::from_rig(&rig, &model, tedi_core::limits::DEFAULT_MARGIN));
    }
    if cfg.style > 0 {
        st.set_style(cfg.style, 0)?;
    }
    let mut dec = Decoder::new();
    let mut live = tedi_core::live::Live::new();
    live.set_attention(tedi_core::attention::Shares::for_rig(&rig, &model));
    let mut reader = CommandReader::new();
    let mut driver = Driver::new(&rig, model.dims.fps as u32);
    let n = rig.servos.len();
    let (mut pulses, mut pos, mut tgt) = ([0u16; MAX_SERVOS], [0i64; MAX_SERVOS], [0i64; MAX_SERVOS]);
    let mut frame = [0i16; tedi_core::blob::MAX_CHANNELS];
    let c = model.dims.channels;
    let mut report = Report::default();
    // The `home` command's flag of the newest frame.
    let mut home = false;
    if let Some(p) = port.as_deref_mut() {
        reader.preload(p, |text, p| issue(text, &mut live, &mut st, &model, p));
    }
    while report.frames < cfg.frames {
        while driver.needs_frame() && report.frames < cfg.frames {
            if let Some(p) = port.as_deref_mut() {
                reader.poll(report.frames as u64, p, |text, p| issue(text, &mut live, &mut st, &model, p));
            }
            let t0 = clock();
            let f = live.next_frame(&mut st, &model, frame.get_mut(..c).unwrap_or(&mut []))?;
            let index = f.index;
            home = f.home;
            let row = frame.get(..c).unwrap_or(&[]);
            let pose = dec.decode(&model, row);
            targets_with_gaze(&rig, &pose, live.gaze_lead(), &mut tgt);
            driver.push_frame(&rig, tgt.get(..n).unwrap_or(&[]));
            let dt = clock().wrapping_sub(t0);
            report.total_frame_time = report.total_frame_time.wrapping_add(dt);
            report.max_frame_time = report.max_frame_time.max(dt);
            on_frame(index, row, &pose);
            report.frames += 1;
        }
        driver.tick(&rig, home, pulses.get_mut(..n).unwrap_or(&mut []), pos.get_mut(..n).unwrap_or(&mut []));
        if !on_tick(driver.ticks() - 1, &rig, pulses.get(..n).unwrap_or(&[])) {
            report.link_errors += 1;
        }
        report.ticks += 1;
    }
    report.saturations = st.stats.total_saturations() + st.sampler_saturations as u64;
    report.projected_joints = st.projected_joints;
    Ok(report)
}

/// Parses and applies one command line, answering on `port`.
fn issue(text: &str, live: &mut tedi_core::live::Live, st: &mut Streamer, model: &Model, port: &mut dyn CommandPort) {
    let mut a: heapless::String<256> = heapless::String::new();
    match tedi_core::live::parse(text) {
        Ok(parsed) => {
            live.handle(&parsed.command, st, model, &mut a);
        }
        Err(r) => tedi_core::live::Live::refuse(&r, &mut a),
    }
    port.answer(&a);
}

/// [`run`]'s command port: the board's input, answers among the output lines.
struct BoardPort<'b, B, W> {
    board: &'b core::cell::RefCell<&'b mut B>,
    out: &'b core::cell::RefCell<&'b mut W>,
}

impl<B: Board, W: core::fmt::Write> CommandPort for BoardPort<'_, B, W> {
    fn read_byte(&mut self, in_line: bool) -> Option<u8> {
        self.board.try_borrow_mut().ok().and_then(|mut b| b.read_byte(in_line))
    }
    fn answer(&mut self, line: &str) {
        if let Ok(mut o) = self.out.try_borrow_mut() {
            let _ = o.write_str(line);
        }
    }
}

/// The reference mode: [`stream`] with one JSON line per frame (its CRC, root, heading,
/// rotations, contacts) and per servo tick (the pulses), the servos set at each tick.
pub fn run<B: Board, W: core::fmt::Write>(
    blob: &[u8],
    rig_json: &str,
    arena: &mut [i16],
    cfg: &Config,
    board: &mut B,
    out: &mut W,
) -> Result<Report, Error> {
    // The board serves both the clock and the servos, shared by the callbacks (which `stream`
    // calls one at a time, so no borrow is refused).
    let board = core::cell::RefCell::new(board);
    let out = core::cell::RefCell::new(out);
    let on_frame = |index: u64, row: &[i16], pose: &Pose| {
        let mut bytes = [0u8; 2 * tedi_core::blob::MAX_CHANNELS];
        for (b, v) in bytes.chunks_exact_mut(2).zip(row) {
            b.copy_from_slice(&v.to_le_bytes());
        }
        let mut rot = [0u8; 36 * tedi_core::blob::MAX_JOINTS];
        for (chunk, m) in rot.chunks_exact_mut(36).zip(pose.rotations.iter()) {
            for (b, v) in chunk.chunks_exact_mut(4).zip(m.iter()) {
                b.copy_from_slice(&v.to_bits().to_le_bytes());
            }
        }
        let line = FrameLine {
            frame: index,
            crc: crc32(bytes.get(..2 * row.len()).unwrap_or(&[])),
            root: pose.root.map(|v| v.to_bits()),
            heading: pose.heading,
            rotations: crc32(rot.get(..36 * pose.rotations.len()).unwrap_or(&[])),
            contacts: pose.contacts.iter().enumerate().fold(0u8, |m, (k, &b)| m | (u8::from(b) << k)),
        };
        if let Ok(mut o) = out.try_borrow_mut() {
            write_json(&mut **o, &line);
        }
    };
    let on_tick = |tick: u64, rig: &Rig, p: &[u16]| {
        let ok = board.try_borrow_mut().is_ok_and(|mut b| b.set_pulses(rig, p).is_ok());
        if let Ok(mut o) = out.try_borrow_mut() {
            write_json(&mut **o, &TickLine { tick, pulses: p });
        }
        ok
    };
    let mut clock = || board.try_borrow_mut().map_or(0, |mut b| b.now());
    let mut port = BoardPort { board: &board, out: &out };
    stream(blob, rig_json, arena, cfg, &mut clock, Some(&mut port), on_frame, on_tick)
}

/// The queue between a real-time firmware's two halves: the main loop pushes each servo tick's
/// pulses as [`stream`] produces them, the timer interrupt takes one per period and writes it
/// ([`TickQueue::tick`]); an interrupt that finds nothing is a late tick (the servos hold their
/// pulses; the motion resumes, delayed, never skipped). `N` ticks of room: at least one block's
/// ticks plus those that play during the next block's pass. Keep it in a critical-section
/// mutex (both sides touch it briefly); `src/bin/realtime.rs` shows the wiring.
pub struct TickQueue<const N: usize> {
    queue: heapless::Deque<[u16; MAX_SERVOS], N>,
    servos: usize,
    /// Whether the main loop still produces (the slack is measured only then, not while the
    /// queue drains at the end).
    pub producing: bool,
    stats: TickStats,
    late_since: Option<u64>,
}

/// [`TickQueue::push`] found no room.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct QueueFull;

/// What a [`TickQueue`] saw, in the caller's clock units.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TickStats {
    pub interrupts: u64,
    pub played: u64,
    /// Interrupts that found no tick ready.
    pub late: u64,
    /// The longest run of such interrupts, from the first to the one that played again.
    pub worst_late: u64,
    /// The fewest ticks waiting at an interrupt while producing (`usize::MAX`: none seen).
    pub min_queued: usize,
    /// [`pulses_hash`] of every tick played, in order.
    pub hash: u64,
    /// Ticks whose write failed.
    pub write_errors: u32,
    /// The clock at the first and the last interrupt.
    pub first: Option<u64>,
    pub last: u64,
}

impl<const N: usize> TickQueue<N> {
    pub const fn new() -> TickQueue<N> {
        TickQueue {
            queue: heapless::Deque::new(),
            servos: 0,
            producing: true,
            stats: TickStats {
                interrupts: 0,
                played: 0,
                late: 0,
                worst_late: 0,
                min_queued: usize::MAX,
                hash: PULSES_HASH_START,
                write_errors: 0,
                first: None,
                last: 0,
            },
            late_since: None,
        }
    }

    /// Queues one tick's pulses (at most [`MAX_SERVOS`]; more are cut).
    ///
    /// # Errors
    /// [`QueueFull`] when the queue is full: nothing was queued (wait for an interrupt and
    /// push again).
    pub fn push(&mut self, pulses: &[u16]) -> Result<(), QueueFull> {
        let mut item = [0u16; MAX_SERVOS];
        let n = pulses.len().min(MAX_SERVOS);
        if let (Some(d), Some(s)) = (item.get_mut(..n), pulses.get(..n)) {
            d.copy_from_slice(s);
        }
        self.queue.push_back(item).map_err(|_| QueueFull)?;
        self.servos = n;
        Ok(())
    }

    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    /// One timer interrupt at clock `now`: writes the next tick with `write` (which returns
    /// whether the servos took it), or counts a late tick when none is queued.
    pub fn tick(&mut self, now: u64, write: impl FnOnce(&[u16]) -> bool) {
        let s = &mut self.stats;
        s.first.get_or_insert(now);
        s.last = now;
        s.interrupts += 1;
        if self.producing {
            s.min_queued = s.min_queued.min(self.queue.len());
        }
        match self.queue.pop_front() {
            Some(p) => {
                let p = p.get(..self.servos).unwrap_or(&[]);
                if !write(p) {
                    s.write_errors += 1;
                }
                s.hash = pulses_hash(s.hash, p);
                s.played += 1;
                if let Some(t) = self.late_since.take() {
                    s.worst_late = s.worst_late.max(now.wrapping_sub(t));
                }
            }
            None => {
                s.late += 1;
                self.late_since.get_or_insert(now);
            }
        }
    }

    pub fn stats(&self) -> TickStats {
        self.stats
    }
}

impl<const N: usize> Default for TickQueue<N> {
    fn default() -> Self {
        Self::new()
    }
}

/// What a real board's thread mode runs (`boards/`): the default model and rig streamed by
/// [`stream`] into the tick queue that its timer interrupt plays. `push` queues one tick's
/// pulses (false when the queue is full), `start` starts the interrupt the first time the
/// queue fills, `wait` sleeps until an interrupt has taken a tick (`cortex_m::asm::wfi`), and
/// every 30 frames `out` gets a status line from the queue's `stats`.
///
/// # Errors
/// What [`stream`] returns.
pub fn stream_to_queue<W: core::fmt::Write>(
    cfg: &Config,
    arena: &mut [i16],
    mut push: impl FnMut(&[u16]) -> bool,
    mut stats: impl FnMut() -> TickStats,
    mut start: impl FnMut(),
    mut wait: impl FnMut(),
    out: &mut W,
) -> Result<Report, Error> {
    let mut started = false;
    let on_tick = |_: u64, _: &Rig, p: &[u16]| loop {
        if push(p) {
            return true;
        }
        if !started {
            start();
            started = true;
        }
        wait();
    };
    let on_frame = |index: u64, _: &[i16], _: &Pose| {
        if index % 30 == 29 {
            let t = stats();
            let _ = writeln!(
                out,
                "{{\"frame\":{index},\"ticks\":{},\"late_ticks\":{},\"write_errors\":{}}}\r",
                t.played, t.late, t.write_errors
            );
        }
    };
    stream(&BLOB.0, RIG_JSON, arena, cfg, &mut || 0, None, on_frame, on_tick)
}

/// FNV-1a over the little-endian bytes of one tick's pulses, chained from `state` (start with
/// [`PULSES_HASH_START`]): the real-time firmware hashes the ticks its timer interrupt plays,
/// the host the ticks [`stream`] produces, and the two must agree.
pub fn pulses_hash(state: u64, pulses: &[u16]) -> u64 {
    pulses.iter().flat_map(|p| p.to_le_bytes()).fold(state, |h, b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01B3))
}

/// FNV-1a's offset basis.
pub const PULSES_HASH_START: u64 = 0xCBF2_9CE4_8422_2325;

/// The clock the real-time firmware models (MHz), unless the build sets `TEDI_FW_MHZ`: under
/// QEMU's instruction counting one instruction is one cycle of this clock.
pub const fn model_mhz() -> u32 {
    parse_env(option_env!("TEDI_FW_MHZ"), 180)
}

/// Whether the firmware reads live commands from its UART (`TEDI_FW_COMMANDS`, default 1;
/// the measurement script builds with 0, so the polling QEMU's UART needs is not counted).
pub const fn commands_enabled() -> bool {
    parse_env(option_env!("TEDI_FW_COMMANDS"), 1) != 0
}

/// The configuration both the host reference and the QEMU firmware run, unless the build
/// sets `TEDI_FW_FRAMES` / `TEDI_FW_BLOCK` (used by the measurement script).
pub const fn default_config() -> Config {
    Config {
        frames: parse_env(option_env!("TEDI_FW_FRAMES"), 48),
        block: parse_env(option_env!("TEDI_FW_BLOCK"), 4) as usize,
        // salsa_09: its arms reach past the upper-body rig's limits within the 48 frames, so
        // the host-versus-firmware comparison covers rig-aware sampling.
        primer: 3,
        seed: 7,
        limits: parse_env(option_env!("TEDI_FW_LIMITS"), 1) != 0,
        style: parse_env(option_env!("TEDI_FW_STYLE"), 0) as usize,
    }
}

const fn parse_env(v: Option<&str>, default: u32) -> u32 {
    let Some(s) = v else { return default };
    let b = s.as_bytes();
    if b.is_empty() {
        return default;
    }
    let mut i = 0;
    let mut n = 0u32;
    while i < b.len() {
        let d = b[i];
        if d < b'0' || d > b'9' {
            return default;
        }
        n = n * 10 + (d - b'0') as u32;
        i += 1;
    }
    n
}

#[derive(Serialize)]
struct CheckLine<'a> {
    layer: usize,
    kind: &'a str,
    /// Multiply-accumulates (convs) or values (norms).
    work: u64,
    values: usize,
    mismatches: usize,
    saturations: [u32; 2],
    /// CRC-32 of the fast path's outputs: equal on every machine.
    crc: u32,
    /// Board clock around the reference and the fast path (0 where the board has none).
    ticks: [u64; 2],
}

/// What [`check_kernels`] found over the whole blob.
#[derive(Clone, Copy, Debug, Default)]
pub struct CheckReport {
    /// Conv and norm layers checked (the posterior's line comes after them).
    pub layers: usize,
    pub mismatches: usize,
    pub saturation_differences: usize,
}

/// The kernel self-test on this machine: every conv and group-norm layer of the blob, then the
/// sampler's posterior step at the B = 4 schedule, through the reference and the fast path
/// (`tedi_core::check`), one JSON line each.
pub fn check_kernels<B: Board, W: core::fmt::Write>(
    blob: &[u8],
    arena: &mut [i16],
    board: &mut B,
    out: &mut W,
) -> Result<CheckReport, Error> {
    use tedi_core::check::{check_layer, check_posterior, LayerKind};
    let model = Model::parse(blob)?;
    let sched = model.schedule(model.schedule_for_block(4).unwrap_or(0))?;
    let mut report = CheckReport::default();
    let mut record = |c: tedi_core::check::LayerCheck, out: &mut W| {
        report.mismatches += c.mismatches;
        report.saturation_differences += usize::from(c.saturations[0] != c.saturations[1]);
        let kind = match c.kind {
            LayerKind::Conv => "conv",
            LayerKind::ConvWithSkip => "conv+skip",
            LayerKind::Norm => "norm",
            LayerKind::Posterior => "posterior",
        };
        let line = CheckLine {
            layer: c.layer,
            kind,
            work: c.work,
            values: c.values,
            mismatches: c.mismatches,
            saturations: c.saturations,
            crc: c.crc,
            ticks: c.ticks,
        };
        write_json(out, &line);
    };
    let mut layers = 0;
    for layer in 0..model.layers.len() {
        let seed = 0x9E37_79B9 ^ (layer as u32).wrapping_mul(7919);
        let Some(c) = check_layer(&model, sched, layer, arena, seed, &mut || board.now())? else { continue };
        layers += 1;
        record(c, out);
    }
    // The sampler's posterior step after the layers (its line's `layer` is the layer count).
    record(check_posterior(&model, sched, arena, 0x5EED_0001, &mut || board.now())?, out);
    report.layers = layers;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A discrete-time model of the real-time firmware: interrupts every `period` clock units,
    /// a producer that needs `cost(k)` units for tick `k` (a pass every `block` ticks) and
    /// sleeps while the queue is full. Returns the queue's statistics after `ticks` ticks.
    fn simulate<const N: usize>(ticks: u64, period: u64, cost: impl Fn(u64) -> u64) -> TickStats {
        let mut q = TickQueue::<N>::new();
        let (mut now, mut next_irq, mut produced, mut started) = (0u64, 0u64, 0u64, false);
        let mut ready_at = cost(0);
        while q.stats().played < ticks {
            // The next event: the producer's next tick is ready (before playback starts there
            // are no interrupts), or an interrupt.
            if produced < ticks && (!started || ready_at < next_irq) {
                now = now.max(ready_at);
                if q.push(&[produced as u16, 1500]).is_ok() {
                    produced += 1;
                    ready_at = now + cost(produced);
                    continue;
                }
                // Full: playback starts (the first time), the producer waits for an interrupt.
                if !started {
                    started = true;
                    next_irq = now + period;
                }
                ready_at = next_irq;
                continue;
            }
            if !started {
                // Everything fit in the queue: playback starts once production is done.
                started = true;
                next_irq = now + period;
            }
            now = next_irq;
            q.producing = produced < ticks;
            q.tick(now, |_| true);
            next_irq += period;
            ready_at = ready_at.max(now);
        }
        q.stats()
    }

    #[test]
    fn a_queue_that_covers_a_pass_plays_every_tick_on_time() {
        // 50 Hz ticks (period 20), a pass of 110 units every 6 ticks plus 1 unit per tick: the
        // figures of B = 4 at 180 MHz, one unit = 1 ms.
        let cost = |k: u64| if k % 6 == 0 { 110 } else { 1 };
        let s = simulate::<16>(600, 20, cost);
        assert_eq!((s.played, s.late), (600, 0));
        assert!(s.min_queued >= 8 && s.min_queued < 16, "the pass drains the queue part way: {s:?}");
        // The same production with a queue shorter than a pass's worth of ticks stalls.
        let short = simulate::<4>(600, 20, cost);
        assert!(short.late > 0 && short.worst_late >= 20, "{short:?}");
        assert_eq!(short.played, 600, "late ticks are delayed, not lost");
        assert_eq!(short.hash, s.hash, "the same ticks in the same order");
    }

    #[test]
    fn a_producer_slower_than_real_time_stalls_and_counts_it() {
        // 130 units of work per 6 ticks of 20: 8% slower than real time.
        let s = simulate::<16>(600, 20, |k| if k % 6 == 0 { 125 } else { 1 });
        assert!(s.late > 0, "{s:?}");
        assert_eq!(s.played, 600);
        assert_eq!(s.min_queued, 0);
        let fast = simulate::<16>(600, 20, |k| if k % 6 == 0 { 100 } else { 1 });
        assert_eq!(fast.late, 0, "{fast:?}");
    }

    #[test]
    fn a_full_queue_gives_the_pulses_back_and_an_empty_one_counts_a_late_tick() {
        let mut q = TickQueue::<2>::new();
        assert!(q.push(&[1, 2, 3]).is_ok() && q.push(&[4, 5, 6]).is_ok());
        assert_eq!(q.push(&[7, 8, 9]), Err(QueueFull));
        let mut seen = [0u16; 3];
        q.tick(10, |p| {
            seen.copy_from_slice(p);
            true
        });
        assert_eq!(seen, [1, 2, 3]);
        q.tick(30, |_| false);
        q.tick(50, |_| true);
        q.tick(70, |_| true);
        assert!(q.push(&[7, 8, 9]).is_ok());
        q.tick(90, |_| true);
        let s = q.stats();
        assert_eq!((s.interrupts, s.played, s.late, s.worst_late, s.write_errors), (5, 3, 2, 40, 1));
        let mut h = pulses_hash(PULSES_HASH_START, &[1, 2, 3]);
        h = pulses_hash(h, &[4, 5, 6]);
        assert_eq!(s.hash, pulses_hash(h, &[7, 8, 9]));
    }
}
