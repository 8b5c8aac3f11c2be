//! Rig JSON against the default model; a rig that parses drives the servo mapping.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tedi_core::rig::{Driver, Rig};
use tedi_sim::model::BlobBytes;

static BLOB: BlobBytes = BlobBytes::Bundled;

/// Parsed once: the bundled blob's CRC over 780 KB would dominate every run.
fn model() -> &'static tedi_core::blob::Model<'static> {
    static MODEL: std::sync::OnceLock<tedi_core::blob::Model<'static>> = std::sync::OnceLock::new();
    MODEL.get_or_init(|| BLOB.parse().expect("the bundled blob parses"))
}

fuzz_target!(|data: &[u8]| {
    let model = model();
    if let Ok(rig) = Rig::parse(data, model) {
        let _ = Driver::new(&rig, 30);
    }
});
