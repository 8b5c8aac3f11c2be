//! Arbitrary bytes as a weight blob: the parser must refuse them with an error.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The parser wants 4-byte alignment (it says so when it is missing).
    let blob = tedi_core::blob_write::AlignedBlob::new(data);
    let _ = tedi_core::blob::Model::parse(blob.bytes());
});
