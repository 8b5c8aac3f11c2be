//! Arbitrary bytes as a weight blob: the parser must refuse them with an error.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The parser wants 4-byte alignment (it says so when it is missing); copy into words.
    let mut words = vec![0u32; data.len().div_ceil(4)];
    for (i, b) in data.iter().enumerate() {
        words[i / 4] |= (*b as u32) << (8 * (i % 4));
    }
    let bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).take(data.len()).collect();
    let _ = tedi_core::blob::Model::parse(&bytes);
});
