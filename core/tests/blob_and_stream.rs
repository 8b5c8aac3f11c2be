//! The committed default blob through the core's public API: validation errors, misuse
//! errors, determinism, guides.

use tedi_core::blob::{arena_len_of, crc32, Model};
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
    assert_eq!(ARENA_LEN, m.dims.arena_len);
    assert_eq!(ARENA_LEN, Streamer::arena_len(&m));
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
    b[8] = 2;
    assert_eq!(parse(&b), Error::UnsupportedVersion { found: 2, supported: 1 });
    let mut b = BLOB.to_vec();
    b[5000] ^= 0x10;
    assert!(matches!(parse(&b), Error::BadCrc { .. }));
    // Misaligned: the same bytes one byte into aligned storage.
    let shifted = Aligned::new(BLOB, 1);
    assert!(matches!(Model::parse(shifted.bytes()), Err(Error::Misaligned { .. })));
    // Inconsistent dimensions (CRC fixed up): channels no longer 4 + 12 J + contacts.
    let mut b = BLOB.to_vec();
    b[20] = b[20].wrapping_add(1);
    assert!(matches!(parse(&with_crc(b)), Error::Inconsistent { section: Section::Header, .. }));
    // A layer record that lies about its shape.
    let mut b = BLOB.to_vec();
    let first_layer = find_first_layer(&b);
    b[first_layer + 4] ^= 1; // input channels
    assert!(matches!(parse(&with_crc(b)), Error::Inconsistent { section: Section::Layer(0), .. }));
    // Cut inside a section, with length and CRC made consistent: truncation is named.
    let cut = first_layer + 100;
    let mut b = BLOB[..cut].to_vec();
    b.extend_from_slice(&[0; 4]);
    let n = b.len() as u32;
    b[12..16].copy_from_slice(&n.to_le_bytes());
    assert!(matches!(parse(&with_crc(b)), Error::Truncated { section: Section::Layer(0), .. }));
    // Bytes after the last section.
    let mut b = BLOB[..BLOB.len() - 4].to_vec();
    b.extend_from_slice(&[0; 8]);
    let n = b.len() as u32;
    b[12..16].copy_from_slice(&n.to_le_bytes());
    assert_eq!(parse(&with_crc(b)), Error::TrailingBytes { count: 4 });
    // Every error prints a sentence.
    assert!(Error::BadMagic.to_string().contains("TEDIBLOB"));
}

/// Offset of layer 0: after the header, skeleton, contacts, normalisation and coupling.
fn find_first_layer(b: &[u8]) -> usize {
    let u16_at = |o: usize| u16::from_le_bytes([b[o], b[o + 1]]) as usize;
    let (channels, joints, contacts) = (u16_at(20), u16_at(22), u16_at(24));
    64 + joints * 32 + (2 * contacts).div_ceil(4) * 4 + 8 * channels + 16 * joints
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
        // Half the rounds flip one bit of the header dimensions (bytes 16..56), half flip
        // 1-4 bits anywhere.
        let header = round % 2 == 0;
        for _ in 0..if header { 1 } else { 1 + next() % 4 } {
            let i = if header { 16 + (next() as usize) % 40 } else { (next() as usize) % (b.len() - 4) };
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
