//! Rig JSON against the default model, then the servo mapping over fuzzed frames: the input is
//! the rig's JSON, a 0xFF byte, and frame bytes (i16, little-endian, cycled to fill frames of
//! the model's channel count). A rig that parses maps every frame through the decoder,
//! `targets` and the `Driver` (speed, acceleration and soft limits), which must not overflow and
//! must keep every pulse inside the servo's range, then through what the Bottango and bus-servo
//! links make of each tick.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tedi_core::decode::Decoder;
use tedi_core::rig::{targets, Driver, Rig, MAX_SERVOS};
use tedi_sim::bus::{self, Bus};
use tedi_sim::bottango;

fuzz_target!(|data: &[u8]| {
    let model = tedi_fuzz::model();
    let (json, frames) = match data.iter().position(|&b| b == 0xFF) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[][..]),
    };
    let Ok(rig) = Rig::parse(json, model) else { return };
    let mut driver = Driver::new(&rig, 30);
    let n = rig.servos.len();
    let c = model.dims.channels;
    let values: Vec<i16> = frames.chunks_exact(2).map(|p| i16::from_le_bytes([p[0], p[1]])).collect();
    if values.is_empty() {
        return;
    }
    let mut dec = Decoder::new();
    let (mut pulses, mut pos, mut tgt) = ([0u16; MAX_SERVOS], [0i64; MAX_SERVOS], [0i64; MAX_SERVOS]);
    // Up to 64 frames, the values cycled.
    let count = (values.len() / c.max(1)).clamp(1, 64);
    let mut k = 0;
    for _ in 0..count {
        let frame: Vec<i16> = (0..c).map(|_| {
            k += 1;
            values[(k - 1) % values.len()]
        }).collect();
        let pose = dec.decode(model, &frame);
        targets(&rig, &pose, &mut tgt[..n]);
        driver.push_frame(&rig, &tgt[..n]);
        while !driver.needs_frame() {
            driver.tick(&rig, false, &mut pulses[..n], &mut pos[..n]);
            for (i, (s, &p)) in rig.servos.iter().zip(&pulses[..n]).enumerate() {
                assert!((s.min_pulse..=s.max_pulse).contains(&(p as i64)), "pulse {p} outside {s:?}");
                // What the Bottango links send for it.
                let m = bottango::movement(bottango::signal_us(p as i64), bottango::signal_range(&rig, i));
                assert!((0..=bottango::MOVEMENT_MAX).contains(&m), "movement {m}");
            }
            // And the bus servos' Sync Writes of the same tick.
            for b in [Bus::Dynamixel, Bus::Feetech] {
                let bytes = bus::goal_bytes(b, &rig, &pos[..n]);
                assert!(bytes.len() >= 8 + 3 * n, "{b:?}: {} bytes for {n} servos", bytes.len());
            }
        }
    }
});
