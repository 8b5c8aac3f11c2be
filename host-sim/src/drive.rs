//! The servo side of `tedi-sim stream`: each link group checked and opened on its part of the
//! rig, and the servo loop that ticks the core's `Driver` at the rig's rate (soft start,
//! watchdog, homing on a stop), pulling frames from the producer as the resampler needs them.

use crate::bottango;
use crate::produce::Produced;
use crate::servo::{self, Link, LinkSpec};
use crate::stream::{ServoCounters, ServoReport, StreamOptions, StreamReport};
use anyhow::{bail, Context, Result};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use tedi_core::rig::{targets_with_gaze, Driver, Rig, MAX_SERVOS};

/// Every group's channels and rate checked on its part of the rig, before anything is opened;
/// `--baud` applies to the serial groups.
pub(crate) fn check_groups(groups: &[servo::LinkGroup], rig: &Rig, baud: Option<u32>) -> Result<()> {
    let several = groups.len() > 1;
    if several && baud.is_some() && !groups.iter().any(|g| g.spec.is_serial()) {
        bail!("--baud applies to the serial links (maestro, ssc32, bottango, dynamixel, feetech): none is given");
    }
    for g in groups {
        let sub = servo::sub_rig(rig, &g.servos);
        servo::check_channels(&g.spec, &sub)?;
        servo::link_baud(&g.spec, &sub, if several && !g.spec.is_serial() { None } else { baud })?;
    }
    Ok(())
}

/// Opens one group's link on its part of the rig.
fn open_link<'a>(
    spec: &LinkSpec,
    rig: &Rig<'a>,
    opts: &StreamOptions,
    baud: Option<u32>,
) -> Result<Box<dyn Link + 'a>> {
    let baud = servo::link_baud(spec, rig, baud)?;
    Ok(match spec {
        LinkSpec::Sim => Box::new(servo::Sim::new(rig)),
        LinkSpec::Maestro { path, device, micro } => Box::new(servo::Serial {
            port: servo::open_serial(path, baud)?,
            protocol: if *micro {
                servo::SerialProtocol::MaestroMicro { device: *device }
            } else {
                servo::SerialProtocol::Maestro { device: *device }
            },
            label: format!("maestro {path} at {baud} baud"),
            reopen: Some(reopen(path, baud)),
        }),
        LinkSpec::Ssc32 { path } => Box::new(servo::Serial {
            port: servo::open_serial(path, baud)?,
            protocol: servo::SerialProtocol::Ssc32 { time_ms: 1000 / rig.update_hz },
            label: format!("ssc32 {path} at {baud} baud"),
            reopen: Some(reopen(path, baud)),
        }),
        LinkSpec::Pca9685 { path, address } => {
            let i2c = linux_embedded_hal::I2cdev::new(path).with_context(|| format!("opening {path}"))?;
            Box::new(servo::Pca9685Link::new(i2c, *address, format!("pca9685 {path}@{address:#x}"))?)
        }
        LinkSpec::Bottango { path } => {
            let (path, label) = (path.clone(), format!("bottango {path} at {baud} baud"));
            let open: bottango::Opener =
                Box::new(move || Ok(Box::new(servo::open_serial(&path, baud)?) as Box<dyn bottango::Conn>));
            Box::new(bottango::Bottango::start(rig, open, true, label)?)
        }
        LinkSpec::Dmx(spec) => Box::new(crate::dmx::DmxLink::open(spec, rig)?),
        LinkSpec::BottangoTcp { addr } => {
            if opts.progress {
                eprintln!("waiting for a Bottango networked driver to connect to {addr}");
            }
            let open = bottango::tcp_opener(addr)?;
            Box::new(bottango::Bottango::start(rig, open, false, format!("bottango-tcp {addr}"))?)
        }
        LinkSpec::Bus { bus, path, release, .. } => Box::new(crate::bus::BusLink::new(
            servo::open_serial(path, baud)?,
            *bus,
            format!("{} {path} at {baud} baud", bus.name()),
            *release,
            Some(reopen(path, baud)),
        )),
    })
}

/// The servo loop: ticks at the rig's rate, pulling frames as the resampler needs them.
#[allow(clippy::too_many_arguments)]
pub(crate) fn drive_servos(
    groups: &[servo::LinkGroup],
    rig: &Rig,
    opts: &StreamOptions,
    stage: &Path,
    fps: f64,
    rx: &mpsc::Receiver<Produced>,
    stop: &AtomicBool,
    counters: &ServoCounters,
    report: &mut StreamReport,
    consume: &mut dyn FnMut(Produced, &mut StreamReport) -> Result<()>,
) -> Result<ServoReport> {
    let link: Box<dyn Link + '_> = match groups {
        [one] => open_link(&one.spec, rig, opts, opts.baud)?,
        _ => {
            let mut parts = Vec::new();
            for g in groups {
                let sub = servo::sub_rig(rig, &g.servos);
                let baud = if g.spec.is_serial() { opts.baud } else { None };
                parts.push((open_link(&g.spec, &sub, opts, baud)?, g.servos.clone(), sub));
            }
            Box::new(servo::Multi { parts })
        }
    };
    let mut link: Box<dyn Link + '_> = match &opts.link_faults {
        Some(plan) => Box::new(servo::Faulty::new(BoxedLink(link), plan.clone())),
        None => link,
    };
    let realtime = opts.realtime || groups.iter().any(|g| g.spec != LinkSpec::Sim);
    let n = rig.servos.len();
    let mut out = ServoReport { link: link.name(), positions_in_limits: true, ..Default::default() };
    out.max_step_deg = vec![0.0; n];
    out.max_accel_step_deg = vec![0.0; n];
    let mut driver = Driver::new(rig, fps.round() as u32);
    let (mut pulses, mut pos) = ([0u16; MAX_SERVOS], [0i64; MAX_SERVOS]);
    let (mut prev, mut prev_step) = (vec![0i64; n], vec![0i64; n]);
    for (p, s) in prev.iter_mut().zip(rig.servos.iter()) {
        *p = s.home;
    }
    let tick_dt = Duration::from_secs_f64(1.0 / rig.update_hz as f64);
    let watchdog = Duration::from_millis(rig.watchdog_ms as u64);
    let t0 = Instant::now();
    let mut last_frame = Instant::now();
    let mut stream_done = false;
    let mut targets_buf = [0i64; MAX_SERVOS];
    // Soft start: hold home for one second so servos of unknown position get there first.
    let soft_start = rig.update_hz as u64;
    let mut tick: u64 = 0;
    let mut homing_ticks = 0u64;
    let mut consecutive_errors = 0u32;
    let pulse_path = stage.join("pulses.csv");
    let mut pulse_log = match opts.pulse_log {
        true => {
            let f = std::fs::File::create(&pulse_path).with_context(|| format!("creating {}", pulse_path.display()))?;
            let mut w = BufWriter::new(f);
            let names: Vec<String> = rig.servos.iter().map(|s| format!("{}_us", s.name)).collect();
            writeln!(w, "tick,time_us,home,{}", names.join(","))?;
            Some(w)
        }
        false => None,
    };
    // The `home` command's flag of the newest frame.
    let mut commanded_home = false;
    let mut osc_ticks = opts.osc_out.as_deref().map(crate::osc_out::OscOut::open).transpose()?;
    loop {
        let stopping = stop.load(Ordering::Relaxed) || stream_done;
        let mut home = tick < soft_start || stopping;
        if !home {
            while driver.needs_frame() {
                let next = if realtime {
                    rx.recv_timeout(tick_dt.saturating_sub(Duration::from_millis(2)))
                } else {
                    rx.recv().map_err(|_| mpsc::RecvTimeoutError::Disconnected)
                };
                match next {
                    Ok(p) => {
                        commanded_home = p.home;
                        targets_with_gaze(rig, &p.pose, p.gaze, &mut targets_buf);
                        driver.push_frame(rig, &targets_buf[..n]);
                        consume(p, report)?;
                        last_frame = Instant::now();
                    }
                    Err(mpsc::RecvTimeoutError::Disconnected) => {
                        stream_done = true;
                        break;
                    }
                    Err(mpsc::RecvTimeoutError::Timeout) => break,
                }
            }
            if driver.needs_frame() && (stream_done || last_frame.elapsed() > watchdog) {
                home = true;
                if !stream_done {
                    out.watchdog_ticks += 1;
                }
            }
            // Frames keep coming while home (held ones), so the stream takes the next command.
            home |= commanded_home;
        }
        // The soft start holds home without running the stream's clock: the first frame plays
        // at the first tick after it.
        if tick < soft_start {
            driver.hold(rig, &mut pulses[..n], &mut pos[..n]);
        } else {
            driver.tick(rig, home, &mut pulses[..n], &mut pos[..n]);
        }
        let sent = link.send(rig, &pulses[..n], &pos[..n]);
        if let Some(o) = &mut osc_ticks {
            o.tick(tick, rig, home, &pulses[..n], &pos[..n]);
        }
        if let Some(w) = &mut pulse_log {
            // Quarter-microseconds as exact decimals; the time the tick was sent, from the
            // run's start (monotonic clock).
            let us: Vec<String> = pulses[..n].iter().map(|&p| format!("{}.{:02}", p / 4, (p % 4) * 25)).collect();
            writeln!(w, "{tick},{},{},{}", t0.elapsed().as_micros(), home as u8, us.join(","))?;
        }
        match sent {
            Ok(()) => consecutive_errors = 0,
            Err(_) => {
                out.link_errors += 1;
                consecutive_errors += 1;
                // Absolute targets: the next tick re-sends everything, so a lost write costs
                // one tick. After 5 in a row (100 ms at 50 Hz) try to reopen the device.
                if consecutive_errors >= 5 && link.reconnect(rig).is_ok() {
                    out.reconnects += 1;
                    consecutive_errors = 0;
                }
            }
        }
        for i in 0..n {
            let step = pos[i] - prev[i];
            let s = &rig.servos[i];
            if pos[i] < s.min || pos[i] > s.max {
                out.positions_in_limits = false;
            }
            out.max_step_deg[i] = out.max_step_deg[i].max(step.abs() as f64 / 65536.0);
            out.max_accel_step_deg[i] = out.max_accel_step_deg[i].max((step - prev_step[i]).abs() as f64 / 65536.0);
            prev_step[i] = step;
            prev[i] = pos[i];
        }
        tick += 1;
        counters.ticks.store(tick, Ordering::Relaxed);
        counters.link_errors.store(out.link_errors, Ordering::Relaxed);
        counters.watchdog_ticks.store(out.watchdog_ticks, Ordering::Relaxed);
        counters.limit_hits.store(driver.stats.iter().take(n).map(|s| s.limit_hits as u64).sum(), Ordering::Relaxed);
        if stopping {
            if homing_ticks == 0 && !driver.at_home(rig) {
                let why = if stream_done { "the stream ended" } else { "stopping" };
                let secs = homing_seconds(rig, &pos[..n]);
                eprintln!(
                    "{why}: the servos go home within their limits, about {secs:.1} s (at most {HOMING_LIMIT_S} s){}",
                    if stream_done { "" } else { "; a second Ctrl-C cuts homing short, a third exits at once" }
                );
            }
            homing_ticks += 1;
            if opts.cut_homing.as_ref().is_some_and(|c| c.load(Ordering::Relaxed)) {
                out.homing_cut = true;
                break;
            }
            // Home reached (or give up after 10 s of homing).
            if driver.at_home(rig) || homing_ticks > HOMING_LIMIT_S * rig.update_hz as u64 {
                break;
            }
        }
        if realtime {
            let deadline = t0 + tick_dt * tick as u32;
            let now = Instant::now();
            if now < deadline {
                std::thread::sleep(deadline - now);
            }
        }
    }
    out.ticks = tick;
    out.homed_at_end = driver.at_home(rig);
    if let Some(mut w) = pulse_log {
        w.flush()?;
        report.files.push(pulse_path);
    }
    out.limit_hits = driver.stats.iter().take(n).map(|s| s.limit_hits).collect();
    out.pulse_clamps = driver.stats.iter().take(n).map(|s| s.pulse_clamps).collect();
    report.files.extend(link.finish(rig, stage, opts.pictures)?);
    Ok(out)
}

/// Seconds of homing before the servos are left where they are.
const HOMING_LIMIT_S: u64 = 10;

/// About how long the servos at `pos` take to reach home at their speed and acceleration
/// limits (each from rest: accelerate, cruise, brake), the slowest one's, in seconds.
fn homing_seconds(rig: &Rig, pos: &[i64]) -> f64 {
    let ticks = rig.servos.iter().zip(pos).map(|(s, &p)| {
        let (d, v, a) = ((p - s.home).abs() as f64, s.max_speed.max(1) as f64, s.max_accel.max(1) as f64);
        if d > v * v / a {
            d / v + v / a
        } else {
            2.0 * (d / a).sqrt()
        }
    });
    ticks.fold(0.0, f64::max) / rig.update_hz.max(1) as f64
}

type SerialBox = Box<dyn serialport::SerialPort>;

fn reopen(path: &str, baud: u32) -> Box<dyn FnMut() -> Result<SerialBox> + Send> {
    let path = path.to_string();
    Box::new(move || servo::open_serial(&path, baud))
}

/// A boxed link as a `Link` value (for wrapping in `Faulty`).
struct BoxedLink<'a>(Box<dyn Link + 'a>);
impl Link for BoxedLink<'_> {
    fn send(&mut self, rig: &Rig, pulses: &[u16], positions: &[i64]) -> Result<()> {
        self.0.send(rig, pulses, positions)
    }
    fn name(&self) -> String {
        self.0.name()
    }
    fn reconnect(&mut self, rig: &Rig) -> Result<()> {
        self.0.reconnect(rig)
    }
    fn finish(&mut self, rig: &Rig, out: &Path, pictures: bool) -> Result<Vec<PathBuf>> {
        self.0.finish(rig, out, pictures)
    }
}
