//! The Micro Maestro (6 channels) has no "Set Multiple Targets": `maestro:DEV+micro` sends one
//! "Set Target" per servo, byte for byte as Pololu's user's guide gives it, through a real
//! pseudo-terminal; a rig channel the Micro Maestro lacks is refused by servo.

use std::io::Read;
use std::time::{Duration, Instant};
use tedi_core::rig::Rig;
use tedi_sim::model::BlobBytes;
use tedi_sim::servo::{self, check_channels, parse_link, Link, LinkSpec, SerialProtocol};
use tedi_sim::stream::UPPER_BODY_RIG;

/// The upper-body rig cut to its first `n` servos (channels 0..n).
fn rig_of(n: usize) -> Rig<'static> {
    let mut v: serde_json::Value = serde_json::from_str(UPPER_BODY_RIG).unwrap();
    v["servos"].as_array_mut().unwrap().truncate(n);
    let text: &'static str = Box::leak(v.to_string().into_boxed_str());
    Rig::parse(text.as_bytes(), &BlobBytes::Bundled.parse().unwrap()).unwrap()
}

#[test]
fn micro_maestro_gets_one_set_target_per_servo() {
    assert_eq!(
        parse_link("maestro:/dev/ttyACM0+micro").unwrap(),
        LinkSpec::Maestro { path: "/dev/ttyACM0".into(), device: None, micro: true }
    );
    assert_eq!(
        parse_link("maestro:/dev/ttyACM0@12+micro").unwrap(),
        LinkSpec::Maestro { path: "/dev/ttyACM0".into(), device: Some(12), micro: true }
    );
    assert_eq!(
        parse_link("maestro:/dev/ttyACM0@12").unwrap(),
        LinkSpec::Maestro { path: "/dev/ttyACM0".into(), device: Some(12), micro: false }
    );
    let e = parse_link("maestro:/dev/ttyACM0@200+micro").unwrap_err().to_string();
    assert!(e.contains("maestro device number '200' must be 0..=127"), "{e}");
    assert!(parse_link("maestro:+micro").unwrap_err().to_string().contains("needs a device path"));

    let rig = rig_of(6);
    // Pololu's example: channel 2 to 1500 us (6000 quarter-us) is 0x84, 0x02, 0x70, 0x2E.
    let mut pulses = vec![6000u16; 6];
    pulses[4] = 4000;
    let compact = servo::maestro_micro_bytes(&rig, &pulses, None);
    assert_eq!(compact.len(), 6 * 4);
    assert_eq!(&compact[8..12], &[0x84, 0x02, 0x70, 0x2E]);
    assert_eq!(&compact[16..20], &[0x84, 0x04, 0x20, 0x1F]);
    assert!(compact.chunks(4).enumerate().all(|(i, c)| c[0] == 0x84 && c[1] == i as u8));
    let pololu = servo::maestro_micro_bytes(&rig, &pulses, Some(12));
    assert_eq!(&pololu[12..18], &[0xAA, 12, 0x04, 0x02, 0x70, 0x2E]);
    assert!(!compact.contains(&0x9F), "no Set Multiple Targets");

    // What the link writes is what the device reads, through a real pseudo-terminal pair.
    let (mut master, slave) = serialport::TTYPort::pair().expect("pseudo-terminal");
    let protocol = SerialProtocol::MaestroMicro { device: None };
    let mut link = servo::Serial { port: slave, protocol, label: "pty".into(), reopen: None };
    link.send(&rig, &pulses, &[0; 6]).unwrap();
    let mut got = vec![0u8; compact.len()];
    let (t0, mut n) = (Instant::now(), 0);
    while n < got.len() && t0.elapsed() < Duration::from_secs(2) {
        n += master.read(&mut got[n..]).unwrap_or(0);
    }
    assert_eq!(got, compact);

    // Channels 0..=5 only: the 12-servo rig is refused with the first servo it cannot address.
    let micro = LinkSpec::Maestro { path: "/dev/null".into(), device: None, micro: true };
    assert!(check_channels(&micro, &rig).is_ok());
    let e = check_channels(&micro, &rig_of(12)).unwrap_err().to_string();
    assert!(
        e.contains("servo 6 (l_shoulder_raise): channel 6 does not exist on a Pololu Micro Maestro (channels 0..=5)"),
        "{e}"
    );
}

/// The `+release` ending of the bus links, parsed by the same rule as `+micro`.
#[test]
fn bus_links_take_release_after_the_path_or_the_baud_rate() {
    use tedi_sim::bus::Bus;
    let bus = |path: &str, baud: Option<u32>, release: bool| LinkSpec::Bus {
        bus: Bus::Feetech,
        path: path.into(),
        baud,
        release,
    };
    assert_eq!(parse_link("feetech:/dev/ttyUSB0+release").unwrap(), bus("/dev/ttyUSB0", None, true));
    assert_eq!(parse_link("feetech:/dev/ttyUSB0@1000000+release").unwrap(), bus("/dev/ttyUSB0", Some(1_000_000), true));
    assert_eq!(parse_link("feetech:/dev/ttyUSB0@1000000").unwrap(), bus("/dev/ttyUSB0", Some(1_000_000), false));
    assert!(parse_link("feetech:+release").unwrap_err().to_string().contains("needs a device path"));
}
