//! The servo links of `tedi-sim stream` on the wire: baud rates and channels refused before
//! anything is sent, Maestro and SSC-32 bytes through a pseudo-terminal, serial timeouts, the
//! PCA9685 on a mock I2C bus, and one rig across a Dynamixel bus and a Maestro.

use serialport::SerialPort;
use std::io::Read;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use tedi_core::rig::Rig;
use tedi_sim::model::BlobBytes;
use tedi_sim::servo::{self, Link, SerialProtocol};
use tedi_sim::stream::{run, StreamOptions, FULL_BODY_RIG, UPPER_BODY_RIG};

mod common;
use common::{quiet, rig, tmp};

/// A serial link's rate must carry one update of the rig per tick: an SSC-32 at 9600 baud
/// cannot move 16 servos at 50 Hz, and the run says so before opening the device.
#[test]
fn a_baud_rate_too_slow_for_the_rig_is_refused_with_the_numbers() {
    use tedi_sim::servo::{link_baud, LinkSpec, DEFAULT_BAUD};
    let (full, _) = rig(FULL_BODY_RIG, &BlobBytes::Bundled);
    let ssc32 = LinkSpec::Ssc32 { path: "/dev/null".into() };
    let maestro = LinkSpec::Maestro { path: "/dev/null".into(), device: Some(12), micro: false };
    assert_eq!(link_baud(&ssc32, &full, None).unwrap(), DEFAULT_BAUD);
    assert_eq!(link_baud(&maestro, &full, Some(57_600)).unwrap(), 57_600);
    let e = link_baud(&ssc32, &full, Some(9_600)).unwrap_err().to_string();
    assert!(e.contains("16 servos") && e.contains("9600 baud is too slow") && e.contains("50 Hz"), "{e}");
    // The Maestro's Pololu protocol for 16 servos at 50 Hz fits 19,200 baud, not 9,600.
    assert!(link_baud(&maestro, &full, Some(19_200)).is_ok());
    assert!(link_baud(&maestro, &full, Some(9_600)).is_err());
    assert!(link_baud(&maestro, &full, Some(300)).unwrap_err().to_string().contains("outside"));
    assert!(link_baud(&LinkSpec::Sim, &full, Some(9_600)).unwrap_err().to_string().contains("serial links"));
    // Through the options: refused before any file or device is touched.
    let out = tmp("baud");
    let opts = StreamOptions { servo: Some("sim".into()), baud: Some(57_600), ..quiet(out.clone(), 12) };
    assert!(format!("{:#}", run(&opts, &AtomicBool::new(false)).unwrap_err()).contains("serial links"));
    let opts = StreamOptions { baud: Some(57_600), ..quiet(out.clone(), 12) };
    assert!(format!("{:#}", run(&opts, &AtomicBool::new(false)).unwrap_err()).contains("give --servo"));
    assert!(!out.join("stream.jsonl").exists());
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn channels_a_link_cannot_address_are_refused_before_anything_is_sent() {
    use tedi_sim::servo::{check_channels, LinkSpec};
    let high = UPPER_BODY_RIG.replace("\"channel\": 11,", "\"channel\": 130,");
    assert_ne!(high, UPPER_BODY_RIG);
    let (wide, _) = rig(&high, &BlobBytes::Bundled);
    let maestro = LinkSpec::Maestro { path: "/dev/null".into(), device: None, micro: false };
    let e = check_channels(&maestro, &wide).unwrap_err().to_string();
    assert!(e.contains("servo 11 (r_elbow): channel 130") && e.contains("Maestro"), "{e}");
    for spec in
        [LinkSpec::Ssc32 { path: "/dev/null".into() }, LinkSpec::Pca9685 { path: "/dev/null".into(), address: 0x40 }]
    {
        assert!(check_channels(&spec, &wide).is_err());
    }
    assert!(check_channels(&LinkSpec::Sim, &wide).is_ok());
    let (bundled, _) = rig(UPPER_BODY_RIG, &BlobBytes::Bundled);
    assert!(check_channels(&maestro, &bundled).is_ok(), "channels 0..=11 exist on every link");
    // Through the command line: refused with the servo named, nothing written to the device.
    let dir = std::env::temp_dir().join(format!("tedi-channel-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rig_path = dir.join("rig.json");
    std::fs::write(&rig_path, &high).unwrap();
    let device = dir.join("device");
    std::fs::write(&device, b"").unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tedi-sim"))
        .args(["stream", "--frames", "8"])
        .arg(dir.join("out"))
        .arg("--rig")
        .arg(&rig_path)
        .arg("--servo")
        .arg(format!("maestro:{}", device.display()))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("channel 130"), "{err}");
    assert_eq!(std::fs::read(&device).unwrap(), b"", "nothing sent");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn maestro_and_ssc32_bytes_through_a_pseudo_terminal() {
    let (rig, _) = rig(UPPER_BODY_RIG, &BlobBytes::Bundled);
    // 1500 us on every servo (6000 quarter-us), channel 4 at 1000 us (4000).
    let mut pulses = vec![6000u16; rig.servos.len()];
    pulses[4] = 4000;
    // Pololu's own example: target 6000 is the two 7-bit bytes 0x70, 0x2E.
    let compact = servo::maestro_bytes(&rig, &pulses, None);
    let mut want = vec![0x9F, 12, 0];
    for i in 0..12 {
        want.extend(if i == 4 { [0x20, 0x1F] } else { [0x70, 0x2E] });
    }
    assert_eq!(compact, want);
    let pololu = servo::maestro_bytes(&rig, &pulses[..], Some(12));
    assert_eq!(&pololu[..5], &[0xAA, 12, 0x1F, 12, 0]);
    assert_eq!(&pololu[5..], &want[3..]);
    let ssc = String::from_utf8(servo::ssc32_bytes(&rig, &pulses, 20)).unwrap();
    assert!(ssc.starts_with("#0P1500#1P1500#2P1500#3P1500#4P1000#5P1500"), "{ssc}");
    assert!(ssc.ends_with("#11P1500T20\r"), "{ssc}");
    // Through a real pseudo-terminal pair: what the link writes is what the device reads.
    for (protocol, expected) in [
        (SerialProtocol::Maestro { device: None }, want.clone()),
        (SerialProtocol::Ssc32 { time_ms: 20 }, ssc.into_bytes()),
    ] {
        let (mut master, slave) = serialport::TTYPort::pair().expect("pseudo-terminal");
        let mut link = servo::Serial { port: slave, protocol, label: "pty".into(), reopen: None };
        link.send(&rig, &pulses, &[0; 12]).unwrap();
        let mut got = vec![0u8; expected.len()];
        let t0 = Instant::now();
        let mut n = 0;
        while n < got.len() && t0.elapsed() < Duration::from_secs(2) {
            n += master.read(&mut got[n..]).unwrap_or(0);
        }
        assert_eq!(got, expected, "{protocol:?}");
    }
}

#[test]
fn a_serial_write_to_a_device_that_stopped_reading_times_out_and_recovers() {
    // A real pseudo-terminal whose reader stalls: the kernel buffer fills, the port's write
    // timeout fires and `send` returns an error instead of blocking the servo loop; once the
    // reader drains, sends go through again and the device sees whole commands.
    let rig = Rig::parse(UPPER_BODY_RIG.as_bytes(), &BlobBytes::Bundled.parse().unwrap()).unwrap();
    let pulses = [6000u16; 12];
    let (mut master, mut slave) = serialport::TTYPort::pair().expect("pseudo-terminal");
    slave.set_timeout(Duration::from_millis(30)).unwrap();
    let mut link = servo::Serial {
        port: slave,
        protocol: SerialProtocol::Maestro { device: None },
        label: "pty".into(),
        reopen: None,
    };
    let command = servo::maestro_bytes(&rig, &pulses, None);
    let (mut sent, mut err) = (0usize, None);
    while sent < 100_000 {
        let t0 = Instant::now();
        match link.send(&rig, &pulses, &[0; 12]) {
            Ok(()) => sent += 1,
            Err(e) => {
                err = Some((e, t0.elapsed()));
                break;
            }
        }
    }
    let (e, took) = err.expect("a stalled reader never made a write time out");
    println!("timed out after {sent} commands ({} bytes) in {took:?}: {e:#}", sent * command.len());
    assert!(format!("{e:#}").to_lowercase().contains("timed out"), "{e:#}");
    assert!(took < Duration::from_millis(500), "the failing send blocked {took:?}");
    // Drain what the device has buffered, then a send goes through whole.
    master.set_timeout(Duration::from_millis(50)).unwrap();
    let mut buf = vec![0u8; 1 << 16];
    while master.read(&mut buf).unwrap_or(0) > 0 {}
    link.send(&rig, &pulses, &[0; 12]).expect("the link works again once the reader drains");
    let mut got = vec![0u8; command.len()];
    let mut n = 0;
    let t0 = Instant::now();
    while n < got.len() && t0.elapsed() < Duration::from_secs(2) {
        n += master.read(&mut got[n..]).unwrap_or(0);
    }
    assert_eq!(got, command);
}

/// An I2C bus that records every write (address, bytes).
#[derive(Default)]
struct MockI2c {
    writes: Vec<(u8, Vec<u8>)>,
}

impl embedded_hal::i2c::ErrorType for MockI2c {
    type Error = std::convert::Infallible;
}

impl embedded_hal::i2c::I2c for MockI2c {
    fn transaction(&mut self, address: u8, ops: &mut [embedded_hal::i2c::Operation<'_>]) -> Result<(), Self::Error> {
        for op in ops {
            match op {
                embedded_hal::i2c::Operation::Write(b) => self.writes.push((address, b.to_vec())),
                embedded_hal::i2c::Operation::Read(b) => b.fill(0),
            }
        }
        Ok(())
    }
}

#[test]
fn pca9685_register_writes_on_a_mock_bus() {
    let (rig, _) = rig(FULL_BODY_RIG, &BlobBytes::Bundled);
    let mut link = servo::Pca9685Link::new(MockI2c::default(), 0x40, "mock".into()).unwrap();
    let mut pulses = vec![6000u16; 16];
    pulses[3] = 8000; // 2000 us
    link.send(&rig, &pulses, &[0; 16]).unwrap();
    let bus = link.board.dev.destroy();
    assert!(bus.writes.iter().all(|(a, _)| *a == 0x40));
    // Prescale register 0xFE gets 121 (50 Hz) while the chip still sleeps (its power-on state;
    // the prescaler is writable only then), and MODE1 (0x00) clears SLEEP (bit 4) afterwards.
    let pre = bus.writes.iter().position(|(_, w)| w == &vec![0xFE, 121]).expect("prescale write");
    assert!(!bus.writes[..pre].iter().any(|(_, w)| w[0] == 0x00 && w[1] & 0x10 == 0), "woken before the prescale");
    assert!(bus.writes[pre..].iter().any(|(_, w)| w[0] == 0x00 && w[1] & 0x10 == 0), "never woken");
    // Channel n: LEDn_ON_L = 0x06 + 4n, then ON_L, ON_H, OFF_L, OFF_H. 1500 us = 307 counts of
    // 4.88 us (0x133); 2000 us = 410 (0x19A).
    let ch0 = bus.writes.iter().find(|(_, w)| w[0] == 0x06).expect("channel 0");
    assert_eq!(ch0.1, vec![0x06, 0, 0, 0x33, 0x01]);
    let ch3 = bus.writes.iter().find(|(_, w)| w[0] == 0x06 + 12).expect("channel 3");
    assert_eq!(ch3.1, vec![0x12, 0, 0, 0x9A, 0x01]);
    assert_eq!(bus.writes.iter().filter(|(_, w)| w.len() == 5).count(), 16);
}

/// An I2C bus whose device stops acknowledging while `nak` is set.
struct NakI2c {
    nak: std::rc::Rc<std::cell::Cell<bool>>,
    writes: usize,
}

impl embedded_hal::i2c::ErrorType for NakI2c {
    type Error = embedded_hal::i2c::ErrorKind;
}

impl embedded_hal::i2c::I2c for NakI2c {
    fn transaction(&mut self, _: u8, ops: &mut [embedded_hal::i2c::Operation<'_>]) -> Result<(), Self::Error> {
        if self.nak.get() {
            return Err(embedded_hal::i2c::ErrorKind::NoAcknowledge(embedded_hal::i2c::NoAcknowledgeSource::Address));
        }
        for op in ops {
            match op {
                embedded_hal::i2c::Operation::Write(_) => self.writes += 1,
                embedded_hal::i2c::Operation::Read(b) => b.fill(0),
            }
        }
        Ok(())
    }
}

#[test]
fn pca9685_naks_are_errors_and_the_link_recovers() {
    let (rig, _) = rig(FULL_BODY_RIG, &BlobBytes::Bundled);
    let nak = std::rc::Rc::new(std::cell::Cell::new(false));
    let mut link = servo::Pca9685Link::new(NakI2c { nak: nak.clone(), writes: 0 }, 0x40, "nak".into()).unwrap();
    let pulses = vec![6000u16; 16];
    link.send(&rig, &pulses, &[0; 16]).unwrap();
    nak.set(true);
    let e = link.send(&rig, &pulses, &[0; 16]).unwrap_err();
    assert!(format!("{e:#}").contains("PCA9685 write"), "{e:#}");
    assert!(format!("{e:#}").contains("NoAcknowledge"), "{e:#}");
    nak.set(false);
    link.send(&rig, &pulses, &[0; 16]).unwrap();
    assert_eq!(link.board.dev.destroy().writes, 3 + 2 * 16, "init writes plus two full updates");
}

/// Reads a pseudo-terminal's master side until `stop`, into a buffer.
fn drain_pty(mut master: serialport::TTYPort, stop: std::sync::Arc<AtomicBool>) -> std::thread::JoinHandle<Vec<u8>> {
    std::thread::spawn(move || {
        let _ = master.set_timeout(Duration::from_millis(50));
        let mut got = Vec::new();
        let mut buf = [0u8; 4096];
        while !stop.load(Ordering::Relaxed) {
            if let Ok(k) = master.read(&mut buf) {
                got.extend_from_slice(&buf[..k]);
            }
        }
        got
    })
}

#[test]
fn one_rig_drives_a_dynamixel_bus_and_a_maestro_at_once() {
    let out = tmp("mixed");
    let (m1, s1) = serialport::TTYPort::pair().expect("pseudo-terminal");
    let (m2, s2) = serialport::TTYPort::pair().expect("pseudo-terminal");
    let (p1, p2) = (s1.name().unwrap(), s2.name().unwrap());
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let (r1, r2) = (drain_pty(m1, stop.clone()), drain_pty(m2, stop.clone()));
    let opts = StreamOptions {
        servo: Some(format!("dynamixel:{p1}@1000000=0-5;maestro:{p2}=head_pan,6-11,1-5")),
        ..quiet(out.clone(), 60)
    };
    // head_pan (servo 0) and 1-5 are in both groups: refused, nothing opened.
    let Err(e) = run(&opts, &AtomicBool::new(false)) else { panic!("a servo in two links was accepted") };
    assert!(format!("{e:#}").contains("in two links"), "{e:#}");
    let opts = StreamOptions {
        servo: Some(format!("dynamixel:{p1}@1000000=0-5;maestro:{p2}=r_elbow,6-10")),
        rig: Some("upper-body".into()),
        pulse_log: true,
        ..quiet(out.clone(), 60)
    };
    let r = run(&opts, &AtomicBool::new(false)).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    stop.store(true, Ordering::Relaxed);
    let (dxl, maestro) = (r1.join().unwrap(), r2.join().unwrap());
    drop((s1, s2));
    let s = r.servo.unwrap();
    assert_eq!(s.link_errors, 0);
    let log = std::fs::read_to_string(out.join("pulses.csv")).unwrap();
    let ticks: Vec<Vec<u16>> = log
        .lines()
        .skip(1)
        .map(|l| l.split(',').skip(3).map(|v| (v.parse::<f64>().unwrap() * 4.0).round() as u16).collect())
        .collect();
    assert_eq!(ticks.len() as u64, s.ticks);
    // The Maestro got servos 6..=11 every tick, as one compact Set Multiple Targets each.
    let per = 3 + 2 * 6;
    assert_eq!(maestro.len(), per * ticks.len(), "maestro bytes");
    for (t, chunk) in maestro.chunks(per).enumerate() {
        assert_eq!(&chunk[..3], &[0x9F, 6, 6], "tick {t}");
        for k in 0..6 {
            let q = chunk[3 + 2 * k] as u16 | (chunk[4 + 2 * k] as u16) << 7;
            assert_eq!(q, ticks[t][6 + k], "tick {t}, servo {}", 6 + k);
        }
    }
    // The Dynamixel bus got torque on for IDs 0..=5, then one Sync Write of Goal Position per
    // tick, each with a valid CRC; the soft start holds the centre step.
    let mut packets = Vec::new();
    let mut i = 0;
    while i + 7 <= dxl.len() {
        assert_eq!(&dxl[i..i + 5], &[0xFF, 0xFF, 0xFD, 0x00, 0xFE], "packet at byte {i}");
        let len = u16::from_le_bytes([dxl[i + 5], dxl[i + 6]]) as usize;
        let p = &dxl[i..i + 7 + len];
        let crc = u16::from_le_bytes([p[p.len() - 2], p[p.len() - 1]]);
        assert_eq!(crc, tedi_sim::bus::dynamixel_crc(&p[..p.len() - 2]), "CRC of packet at byte {i}");
        packets.push(p.to_vec());
        i += 7 + len;
    }
    assert_eq!(i, dxl.len());
    assert_eq!(packets.len(), 1 + ticks.len());
    assert_eq!(&packets[0][7..12], &[0x83, 64, 0, 1, 0], "torque enable first");
    for p in &packets[1..] {
        assert_eq!(&p[7..12], &[0x83, 116, 0, 4, 0]);
        let ids: Vec<u8> = p[12..p.len() - 2].chunks(5).map(|c| c[0]).collect();
        assert_eq!(ids, [0, 1, 2, 3, 4, 5]);
    }
    let first = &packets[1][12..packets[1].len() - 2];
    assert!(first.chunks(5).all(|c| u32::from_le_bytes([c[1], c[2], c[3], c[4]]) == 2048), "home is the centre step");
    let moved = packets[1..].iter().any(|p| p[12..p.len() - 2].chunks(5).any(|c| c[1..3] != [0x00, 0x08]));
    assert!(moved, "the bus servos never moved");
    let _ = std::fs::remove_dir_all(&out);
}
