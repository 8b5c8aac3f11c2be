//! A blob with byte edits (offset, value pairs from the input; the first byte may truncate),
//! its CRC and length fields recomputed so validation goes past the checksum; a blob that
//! still parses must stream without panicking (for inputs whose first byte has bit 6 set).
//! The blob is `fuzz/small.tedi` (16 KiB, `random_spec(82)` of `tests/tests/blob_format.rs`):
//! every section of the format, three levels, two schedules, two primers, and small enough to
//! edit, checksum and parse thousands of times a second (the bundled 780 KiB blob managed 22
//! inputs a second, its two bitwise CRCs the cost).
#![no_main]
use libfuzzer_sys::fuzz_target;
use tedi_core::stream::{Primer, Streamer};

const SMALL: &[u8] = include_bytes!("../small.tedi");

fuzz_target!(|data: &[u8]| {
    let mut blob = SMALL.to_vec();
    let (mode, edits) = match data.split_first() {
        Some((m, rest)) => (*m, rest),
        None => return,
    };
    for e in edits.chunks_exact(4) {
        // Offsets weighted towards the header and layer tables at the front.
        let raw = u32::from_le_bytes([e[0], e[1], e[2], 0]) as usize;
        let offset = if e[3] & 1 == 0 { raw % 4096 } else { raw % blob.len() };
        blob[offset] = e[3];
    }
    if mode & 0x80 != 0 {
        let keep = 20 + (u32::from_le_bytes([mode, 0, 0, 0]) as usize * 7919) % (blob.len() - 20);
        blob.truncate(keep & !3);
    }
    let n = blob.len();
    if n >= 20 {
        blob[12..16].copy_from_slice(&(n as u32).to_le_bytes());
        let crc = tedi_core::blob::crc32(&blob[..n - 4]);
        blob[n - 4..].copy_from_slice(&crc.to_le_bytes());
    }
    // Vec<u8> of this size comes from the system allocator 16-byte aligned.
    let Ok(model) = tedi_core::blob::Model::parse(&blob) else { return };
    if mode & 0x40 == 0 {
        return;
    }
    let len = Streamer::arena_len(&model);
    // The arena is the caller's; refuse what this harness would not allocate either.
    if len > 1 << 22 {
        return;
    }
    let mut arena = vec![0i16; len];
    let Ok(mut st) = Streamer::new(&model, 0, &mut arena, Primer::Bundled(0), 1) else { return };
    let mut frame = vec![0i16; model.dims.channels];
    for _ in 0..2 {
        if st.next_frame(&mut frame).is_err() {
            break;
        }
    }
});
