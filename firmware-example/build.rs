//! Puts `memory.x` where `cortex-m-rt`'s `link.x` finds it (only the Cortex-M build links it).
use std::path::PathBuf;

fn main() {
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    std::fs::copy("memory.x", out.join("memory.x")).expect("copying memory.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-env-changed=TEDI_FW_FRAMES");
    println!("cargo:rerun-if-env-changed=TEDI_FW_BLOCK");
    println!("cargo:rerun-if-env-changed=TEDI_FW_MHZ");
}
