//! Puts `memory.x` where `cortex-m-rt`'s `link.x` finds it when this package's binaries link
//! (only the Cortex-M build uses it).
use std::path::PathBuf;

fn main() {
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    std::fs::copy("memory.x", out.join("memory.x")).expect("copying memory.x");
    // For this package's own binaries only: a board crate that depends on the library links
    // with its own memory.x.
    println!("cargo:rustc-link-arg-bins=-L{}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-env-changed=TEDI_FW_FRAMES");
    println!("cargo:rerun-if-env-changed=TEDI_FW_BLOCK");
    println!("cargo:rerun-if-env-changed=TEDI_FW_MHZ");
}
