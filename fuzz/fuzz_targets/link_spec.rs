//! Servo-link specs (`--servo`), and a rig spec given on the command line.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let _ = tedi_sim::servo::parse_link(&text);
});
