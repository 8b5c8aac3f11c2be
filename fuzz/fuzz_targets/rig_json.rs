//! Rig JSON against the default model; a rig that parses drives the servo mapping.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tedi_core::rig::{Driver, Rig};

fuzz_target!(|data: &[u8]| {
    let model = tedi_fuzz::model();
    if let Ok(rig) = Rig::parse(data, model) {
        let _ = Driver::new(&rig, 30);
    }
});
