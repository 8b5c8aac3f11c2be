//! The committed default blob through the core's public API: validation errors, misuse
//! errors, determinism, guides.

use tedi_core::blob::{
    arena_len_of, crc32, Layer, Model, ARENA_AT, DIMS_AT, LAYER_HEADER_BYTES, LENGTH_AT, VERSION_AT,
};
use tedi_core::stream::{Guide, Primer, Streamer, Trajectory};
use tedi_core::{Error, Section};

const BLOB: &[u8] = include_bytes!("../../models/default/model.tedi");
/// `arena_len_of` is `const`: firmware sizes its static arena with it.
const ARENA_LEN: usize = arena_len_of(BLOB);

/// 4-byte aligned copy of `bytes` starting `offset` bytes into the storage.
struct Aligned(Vec<u32>, usize, usize);

impl Aligned {
    fn new(bytes: &[u8], offset: usize) -> Aligned {
        let mut w = vec![0u32; (bytes.len() + offset).div_ceil(4)];
        bytemuck::cast_slice_mut::<u32, u8>(&mut w)[offset..offset + bytes.len()].copy_from_slice(bytes);
        Aligned(w, offset, bytes.len())
    }
    fn bytes(&self) -> &[u8] {
        &bytemuck::cast_slice::<u32, u8>(&self.0)[self.1..self.1 + self.2]
    }
}

/// A modified blob with its CRC recomputed, so the check after the CRC is what answers.
fn with_crc(mut b: Vec<u8>) -> Vec<u8> {
    let n = b.len();
    let crc = crc32(&b[..n - 4]);
    b[n - 4..].copy_from_slice(&crc.to_le_bytes());
    b
}

#[test]
fn the_committed_blob_parses_and_its_arena_constant_matches() {
    let a = Aligned::new(BLOB, 0);
    let m = Model::parse(a.bytes()).unwrap();
    // The header's arena length (what `arena_len_of` reads at compile time) is the streamer's
    // computed need, and the parser holds every blob to that: one element off is refused.
    assert_eq!(ARENA_LEN, Streamer::arena_len(&m));
    for wrong in [ARENA_LEN - 1, ARENA_LEN + 1] {
        let mut b = BLOB.to_vec();
        b[ARENA_AT..ARENA_AT + 4].copy_from_slice(&(wrong as u32).to_le_bytes());
        let c = Aligned::new(&with_crc(b), 0);
        let e = Model::parse(c.bytes()).unwrap_err();
        assert!(
            matches!(e, Error::Inconsistent { section: Section::Header, what: "arena length", found, expected }
                if found as usize == wrong && expected as usize == ARENA_LEN),
            "{e:?}"
        );
    }
    assert_eq!(m.dims.channels, 260);
    assert_eq!(m.joints.len(), 21);
    assert_eq!(m.joints[0].name(), "hip");
    assert!(m.primer_index("salsa_09").is_some());
    assert_eq!(m.schedule_for_block(4).unwrap(), 1);
}

#[test]
fn each_kind_of_bad_blob_has_its_own_error() {
    let parse = |b: &[u8]| Model::parse(Aligned::new(b, 0).bytes()).map(|_| ()).unwrap_err();
    assert!(matches!(parse(&BLOB[..40]), Error::Truncated { section: Section::Header, .. }));
    assert!(matches!(parse(&BLOB[..BLOB.len() - 1]), Error::LengthMismatch { .. }));
    let mut b = BLOB.to_vec();
    b[0] = b'X';
    assert_eq!(parse(&b), Error::BadMagic);
    let mut b = BLOB.to_vec();
    b[VERSION_AT] = 3;
    assert_eq!(parse(&b), Error::UnsupportedVersion { found: 3, supported: 2 });
    let mut b = BLOB.to_vec();
    b[5000] ^= 0x10;
    assert!(matches!(parse(&b), Error::BadCrc { .. }));
    // Misaligned: the same bytes one byte into aligned storage.
    let shifted = Aligned::new(BLOB, 1);
    assert!(matches!(Model::parse(shifted.bytes()), Err(Error::Misaligned { .. })));
    // Inconsistent dimensions (CRC fixed up): channels no longer 4 + 12 J + contacts.
    let mut b = BLOB.to_vec();
    b[DIMS_AT] = b[DIMS_AT].wrapping_add(1);
    assert!(matches!(parse(&with_crc(b)), Error::Inconsistent { section: Section::Header, .. }));
    // A layer record that lies about its shape.
    let mut b = BLOB.to_vec();
    let first_layer = first_layer_offset();
    b[first_layer + 4] ^= 1; // input channels
    assert!(matches!(parse(&with_crc(b)), Error::Inconsistent { section: Section::Layer(0), .. }));
    // Cut inside a section, with length and CRC made consistent: truncation is named.
    let cut = first_layer + 100;
    let mut b = BLOB[..cut].to_vec();
    b.extend_from_slice(&[0; 4]);
    let n = b.len() as u32;
    b[LENGTH_AT..LENGTH_AT + 4].copy_from_slice(&n.to_le_bytes());
    assert!(matches!(parse(&with_crc(b)), Error::Truncated { section: Section::Layer(0), .. }));
    // Bytes after the last section.
    let mut b = BLOB[..BLOB.len() - 4].to_vec();
    b.extend_from_slice(&[0; 8]);
    let n = b.len() as u32;
    b[LENGTH_AT..LENGTH_AT + 4].copy_from_slice(&n.to_le_bytes());
    assert_eq!(parse(&with_crc(b)), Error::TrailingBytes { count: 4 });
    // Every error prints a sentence.
    assert!(Error::BadMagic.to_string().contains("TEDIBLOB"));
}

/// Offset of layer 0's header in the blob, from where the parser found its weights.
fn first_layer_offset() -> usize {
    let a = Aligned::new(BLOB, 0);
    let m = Model::parse(a.bytes()).unwrap();
    let Layer::Conv(c) = &m.layers[0] else { panic!("layer 0 is the input conv") };
    c.weights.as_ptr() as usize - a.bytes().as_ptr() as usize - LAYER_HEADER_BYTES
}

#[test]
fn random_corruptions_never_panic() {
    // Mutations with a valid CRC reach the structural checks; each must return Ok or a
    // specific error, never panic, and a blob that still parses must stream without panicking
    // (its numbers are garbage, its sizes are not). xorshift for reproducibility.
    let mut s = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    let mut arena = vec![0i16; ARENA_LEN];
    let mut frame = vec![0i16; 260];
    let (mut header_caught, mut header_tried) = (0, 0);
    for round in 0..200 {
        let mut b = BLOB.to_vec();
        // Half the rounds flip one bit of the header dimensions (the arena length and the first 18 dimensions), half flip
        // 1-4 bits anywhere.
        let header = round % 2 == 0;
        for _ in 0..if header { 1 } else { 1 + next() % 4 } {
            let i = if header { ARENA_AT + (next() as usize) % 40 } else { (next() as usize) % (b.len() - 4) };
            b[i] ^= 1 << (next() % 8);
        }
        let a = Aligned::new(&with_crc(b), 0);
        match Model::parse(a.bytes()) {
            Ok(m) => {
                if let Ok(mut st) = Streamer::new(&m, 0, &mut arena, Primer::Bundled(0), 1) {
                    for _ in 0..2 {
                        let _ = st.next_frame(&mut frame);
                    }
                }
            }
            Err(e) => {
                assert!(!e.to_string().is_empty());
                header_caught += usize::from(header);
            }
        }
        header_tried += usize::from(header);
    }
    // Flips in fields the core does not use (fps, the diffusion level count) parse fine.
    println!("header dimension flips caught: {header_caught} of {header_tried}");
    assert!(header_caught * 10 >= header_tried * 8, "{header_caught} of {header_tried}");
}

#[test]
fn misuse_is_refused_with_a_clear_error() {
    let a = Aligned::new(BLOB, 0);
    let m = Model::parse(a.bytes()).unwrap();
    let mut small = vec![0i16; ARENA_LEN - 1];
    let e = Streamer::new(&m, 0, &mut small, Primer::Bundled(0), 1).err().unwrap();
    assert_eq!(e, Error::ArenaTooSmall { needed: ARENA_LEN, provided: ARENA_LEN - 1 });
    assert!(e.to_string().contains("arena too small"));
    let mut arena = vec![0i16; ARENA_LEN];
    assert_eq!(
        Streamer::new(&m, 7, &mut arena, Primer::Bundled(0), 1).err().unwrap(),
        Error::NoSuchSchedule { index: 7, available: 2 }
    );
    assert_eq!(m.schedule_for_block(3).unwrap_err(), Error::UnsupportedBlock { block: 3 });
    assert!(matches!(Streamer::new(&m, 0, &mut arena, Primer::Bundled(9), 1), Err(Error::NoSuchPrimer { .. })));
    let short = vec![0i16; 100];
    assert!(matches!(Streamer::new(&m, 0, &mut arena, Primer::Frames(&short), 1), Err(Error::PrimerLength { .. })));
    // Declared before the streamer, which borrows them.
    let other = vec![0i16; 3 * 250];
    let g = vec![0i16; 2 * 260];
    let t = vec![0i16; 5];
    let mut st = Streamer::new(&m, 0, &mut arena, Primer::Bundled(0), 1).unwrap();
    // A guide from a skeleton with another channel count.
    assert_eq!(
        st.add_guide(Guide { at: 10, frames: &other }).unwrap_err(),
        Error::GuideLength { values: 750, channels: 260 }
    );
    assert!(matches!(st.add_guide(Guide { at: u64::MAX, frames: &g }), Err(Error::GuideOutOfRange { .. })));
    assert_eq!(
        st.set_trajectory(Some(Trajectory { at: 0, root: &t })).unwrap_err(),
        Error::TrajectoryLength { values: 5 }
    );
    let mut out = vec![0i16; 10];
    assert!(matches!(st.step(&mut out), Err(Error::OutputTooShort { .. })));
    assert_eq!(st.buffer(&mut out).unwrap_err(), Error::OutputTooShort { needed: 64 * 260, provided: 10 });
    // The buffer before any pass is the bundled primer noised by the ramp: its clean history
    // frames are the primer's own.
    let mut buf = vec![0i16; 64 * 260];
    st.buffer(&mut buf).unwrap();
    assert!((0..8 * 260).all(|i| buf[i] == m.primers[0].frames.get(i)));
    assert!((8 * 260..64 * 260).any(|i| buf[i] != m.primers[0].frames.get(i)));
    // Guides in the past are refused once frames were emitted.
    let mut frame = vec![0i16; 260];
    for _ in 0..20 {
        st.next_frame(&mut frame).unwrap();
    }
    assert!(matches!(st.add_guide(Guide { at: 0, frames: &g }), Err(Error::GuideOutOfRange { .. })));
}

fn stream(m: &Model, schedule: usize, seed: u64, frames: usize, guide: Option<Guide>) -> Vec<i16> {
    let mut arena = vec![0i16; ARENA_LEN];
    let mut st = Streamer::new(m, schedule, &mut arena, Primer::Bundled(0), seed).unwrap();
    if let Some(g) = guide {
        st.add_guide(g).unwrap();
    }
    let mut out = vec![0i16; frames * 260];
    for f in out.chunks_mut(260) {
        st.next_frame(f).unwrap();
    }
    out
}

#[test]
fn streaming_is_deterministic_per_seed_and_blocks_emit_their_frames() {
    let a = Aligned::new(BLOB, 0);
    let m = Model::parse(a.bytes()).unwrap();
    assert_eq!(stream(&m, 0, 3, 40, None), stream(&m, 0, 3, 40, None));
    assert_ne!(stream(&m, 0, 3, 40, None), stream(&m, 0, 4, 40, None));
    // B = 4: step() emits four frames, and next_frame hands out the same frames one by one.
    let mut arena = vec![0i16; ARENA_LEN];
    let mut st = Streamer::new(&m, 1, &mut arena, Primer::Bundled(0), 3).unwrap();
    let mut four = vec![0i16; 4 * 260];
    assert_eq!(st.step(&mut four).unwrap(), 4);
    assert_eq!(&stream(&m, 1, 3, 4, None)[..], &four[..]);
}

#[test]
fn a_guide_pulls_the_integer_stream_to_its_frames() {
    let a = Aligned::new(BLOB, 0);
    let m = Model::parse(a.bytes()).unwrap();
    // Guide: 40 frames of another primer, to appear at frames 150..190.
    let p = m.primers[2].frames;
    let guide: Vec<i16> = (0..40 * 260).map(|i| p.get(10 * 260 + i)).collect();
    let at = 150;
    let free = stream(&m, 0, 8, 200, None);
    let guided = stream(&m, 0, 8, 200, Some(Guide { at, frames: &guide }));
    // Distance over the joint-position channels (4..4+63), in normalised units.
    let dist = |s: &[i16]| {
        let mut d = 0f64;
        for f in 0..40 {
            for ch in 4..67 {
                let x = s[(at as usize + f) * 260 + ch] as f64 - guide[f * 260 + ch] as f64;
                d += x * x;
            }
        }
        (d / (40.0 * 63.0)).sqrt() / 1024.0
    };
    let (df, dg) = (dist(&free), dist(&guided));
    println!("joint-position RMS to the guide: free {df:.3}, guided {dg:.3}");
    assert!(dg < 0.5 * df, "guide did not pull: free {df}, guided {dg}");
}

/// Where the normalisation's mean and std lie in the committed blob (byte offsets).
fn normalisation_offsets() -> (usize, usize, usize) {
    let a = Aligned::new(BLOB, 0);
    let m = Model::parse(a.bytes()).unwrap();
    let base = a.bytes().as_ptr() as usize;
    (m.mean.bytes().as_ptr() as usize - base, m.std.bytes().as_ptr() as usize - base, m.dims.channels)
}

#[test]
fn normalisation_outside_the_decoders_range_is_refused_with_its_channel() {
    let (mean, std, _) = normalisation_offsets();
    let limit = tedi_core::blob::NORMALISATION_LIMIT;
    let parse = |b: Vec<u8>| {
        let a = Aligned::new(&with_crc(b), 0);
        Model::parse(a.bytes()).map(|_| ()).unwrap_err()
    };
    for (offset, channel, value, what) in [
        (std, 17, limit + 1, "std"),
        (std, 3, -1, "std"),
        (mean, 259, -(limit + 1), "mean"),
        (mean, 0, i32::MIN, "mean"),
    ] {
        let mut b = BLOB.to_vec();
        b[offset + 4 * channel..offset + 4 * channel + 4].copy_from_slice(&value.to_le_bytes());
        let e = parse(b);
        assert_eq!(e, Error::Normalisation { channel, what, found: value });
        assert!(e.to_string().contains(&format!("channel {channel}'s {what}")), "{e}");
    }
}

/// A blob at the normalisation bounds (every mean and std at 2^24) decodes frames of extreme
/// values for a long run without an arithmetic overflow (this test runs with overflow checks):
/// the 6D columns are scaled down before Gram-Schmidt, the root steps clamped, the position
/// saturates.
#[test]
fn decoding_at_the_normalisation_bounds_cannot_overflow() {
    let (mean, std, channels) = normalisation_offsets();
    let limit = tedi_core::blob::NORMALISATION_LIMIT;
    for sign in [1i32, -1] {
        let mut b = BLOB.to_vec();
        for c in 0..channels {
            b[mean + 4 * c..mean + 4 * c + 4].copy_from_slice(&(sign * limit).to_le_bytes());
            b[std + 4 * c..std + 4 * c + 4].copy_from_slice(&limit.to_le_bytes());
        }
        let a = Aligned::new(&with_crc(b), 0);
        let m = Model::parse(a.bytes()).unwrap();
        let mut dec = tedi_core::decode::Decoder::new();
        let mut s = 0x9E37_79B9u32;
        for f in 0..2000 {
            let frame: Vec<i16> = (0..channels)
                .map(|_| {
                    s ^= s << 13;
                    s ^= s >> 17;
                    s ^= s << 5;
                    match f % 3 {
                        0 => i16::MAX,
                        1 => i16::MIN,
                        _ => s as i16,
                    }
                })
                .collect();
            let pose = dec.decode(&m, &frame);
            // Unit columns even from extreme inputs: the first column of every joint's matrix.
            for r in pose.rotations.iter() {
                let n: f64 = [r[0], r[3], r[6]].iter().map(|v| v.to_num::<f64>().powi(2)).sum();
                assert!((n - 1.0).abs() < 1e-3, "frame {f}: |c0|^2 = {n}");
            }
        }
    }
}

/// A one-servo rig on the head's twist about y with the given gain and offset.
fn one_servo_rig(gain: f64, offset: f64) -> String {
    format!(
        r#"{{"name":"t","update_hz":50,"watchdog_ms":200,"servos":[{{"name":"s","channel":0,"joint":"head","axis":"y","gain":{gain},"offset_deg":{offset},"min_deg":-60,"max_deg":60,"home_deg":0,"max_speed_dps":300,"max_accel_dps2":3000,"min_us":600,"max_us":2400,"center_us":1500,"us_per_deg":10.0,"direction":1}}]}}"#
    )
}

#[test]
fn rig_gains_and_offsets_beyond_the_mappings_range_are_refused() {
    let a = Aligned::new(BLOB, 0);
    let m = Model::parse(a.bytes()).unwrap();
    for (gain, offset, what) in [
        (1e8, 0.0, "gain (|gain| <= 100)"),
        (-100.5, 0.0, "gain (|gain| <= 100)"),
        (1.0, 361.0, "offset_deg (within +-360)"),
    ] {
        let json = one_servo_rig(gain, offset);
        let e = tedi_core::rig::Rig::parse(json.as_bytes(), &m).unwrap_err();
        assert_eq!(e, Error::RigValue { servo: 0, what }, "gain {gain} offset {offset}");
    }
}

/// At the extremes the rig accepts (gain +-100, offset +-360), any rotation, however far from
/// orthonormal, maps to a target and a pulse without an arithmetic overflow (overflow checks are
/// on in tests) and the pulses stay inside the servo's range.
#[test]
fn the_servo_mapping_at_the_rigs_extremes_cannot_overflow() {
    use fixed::types::I2F30;
    let a = Aligned::new(BLOB, 0);
    let m = Model::parse(a.bytes()).unwrap();
    let mut s = 0x2545_F491u32;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        s
    };
    for (gain, offset) in [(100.0, 360.0), (-100.0, -360.0), (100.0, -360.0)] {
        let json = one_servo_rig(gain, offset);
        let rig = tedi_core::rig::Rig::parse(json.as_bytes(), &m).unwrap();
        let mut driver = tedi_core::rig::Driver::new(&rig, 30);
        let (mut pulses, mut pos, mut tgt) = ([0u16; 1], [0i64; 1], [0i64; 1]);
        let mut dec = tedi_core::decode::Decoder::new();
        let mut pose = dec.decode(&m, &vec![0i16; m.dims.channels]);
        for _ in 0..3000 {
            for r in pose.rotations.iter_mut() {
                *r = [0; 9].map(|_: i32| I2F30::from_bits(next() as i32));
            }
            tedi_core::rig::targets(&rig, &pose, &mut tgt);
            assert!(tgt[0].abs() <= ((100 * 180 + 360) << 16) + (1 << 16), "target {}", tgt[0]);
            if driver.needs_frame() {
                driver.push_frame(&rig, &tgt);
            }
            driver.tick(&rig, false, &mut pulses, &mut pos);
            assert!((4 * 600..=4 * 2400).contains(&(pulses[0] as i64)), "pulse {}", pulses[0]);
        }
    }
}

/// A soft start held with `Driver::hold` leaves the stream's clock at 0, so the first frame
/// plays at the first tick after it (three frames read ahead); ticking home instead runs the
/// clock on, and the first second of frames would be skipped.
#[test]
fn a_held_soft_start_keeps_the_streams_first_frames() {
    let a = Aligned::new(BLOB, 0);
    let m = Model::parse(a.bytes()).unwrap();
    let json = one_servo_rig(1.0, 0.0);
    let rig = tedi_core::rig::Rig::parse(json.as_bytes(), &m).unwrap();
    let (mut pulses, mut pos) = ([0u16; 1], [0i64; 1]);
    let mut frames_wanted = |held: bool| {
        let mut driver = tedi_core::rig::Driver::new(&rig, 30);
        for _ in 0..rig.update_hz {
            if held {
                driver.hold(&rig, &mut pulses, &mut pos);
            } else {
                driver.tick(&rig, true, &mut pulses, &mut pos);
            }
        }
        let mut n = 0;
        while driver.needs_frame() {
            driver.push_frame(&rig, &[n << 16]);
            n += 1;
        }
        (n, driver.ticks())
    };
    assert_eq!(frames_wanted(true), (3, 0));
    // Ticking home for the second: the clock at one second, 30 frames behind.
    assert_eq!(frames_wanted(false), (33, rig.update_hz as u64));
}
