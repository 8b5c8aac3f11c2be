//! A blob with byte edits (offset, value pairs from the input; the first byte may truncate),
//! its CRC and length fields recomputed so validation goes past the checksum; a blob that
//! still parses must stream without panicking (for inputs whose first byte has bits 6, 5 and
//! 4 set, one in eight: the passes are the slow part, parsing is where the edits bite).
//! The blob is `fuzz/small.tedi` (16 KiB, `random_spec(82)` of `tests/tests/blob_format.rs`):
//! every section of the format, three levels, two schedules, two primers, and small enough to
//! edit, checksum and parse thousands of times a second (the bundled 780 KiB blob managed 22
//! inputs a second, its two bitwise CRCs the cost).
#![no_main]
use libfuzzer_sys::fuzz_target;
use tedi_core::stream::{Primer, Streamer};

const SMALL: &[u8] = include_bytes!("../small.tedi");

/// The core's CRC-32 by a table (the core's is bitwise, for flash): half of each input's cost
/// here, the parser's own check being the other half. Checked against the core's once.
fn crc32_table(data: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let t = TABLE.get_or_init(|| {
        let mut t = [0u32; 256];
        for (i, e) in t.iter_mut().enumerate() {
            let mut c = i as u32;
            for _ in 0..8 {
                c = (c >> 1) ^ (0xEDB8_8320 & (c & 1).wrapping_neg());
            }
            *e = c;
        }
        assert_eq!(!SMALL.iter().fold(!0u32, |c, &b| (c >> 8) ^ t[((c ^ b as u32) & 0xFF) as usize]), tedi_core::blob::crc32(SMALL));
        t
    });
    !data.iter().fold(!0u32, |c, &b| (c >> 8) ^ t[((c ^ b as u32) & 0xFF) as usize])
}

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
        let crc = crc32_table(&blob[..n - 4]);
        blob[n - 4..].copy_from_slice(&crc.to_le_bytes());
    }
    // Vec<u8> of this size comes from the system allocator 16-byte aligned.
    let Ok(model) = tedi_core::blob::Model::parse(&blob) else { return };
    if mode & 0x70 != 0x70 {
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
