//! BVH text: the strict parser, then profile detection, skeleton building and resampling.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if tedi_motion::bvh::Bvh::parse(&text).is_ok() {
        let _ = tedi_motion::clip_from_text(&text);
    }
});
