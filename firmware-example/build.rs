//! Puts `memory.x` where `cortex-m-rt`'s `link.x` finds it when this package's binaries link
//! (only the Cortex-M build uses it), and the weight blob the firmware embeds in `OUT_DIR`:
//! `models/default/model.tedi`, or the file `TEDI_FW_BLOB` names (relative to the workspace).
use std::path::PathBuf;

fn main() {
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    std::fs::copy("memory.x", out.join("memory.x")).expect("copying memory.x");
    // For this package's own binaries only: a board crate that depends on the library links
    // with its own memory.x.
    println!("cargo:rustc-link-arg-bins=-L{}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    let blob = match std::env::var("TEDI_FW_BLOB") {
        Ok(p) if !p.is_empty() => PathBuf::from("..").join(p),
        _ => PathBuf::from("../models/default/model.tedi"),
    };
    std::fs::copy(&blob, out.join("model.tedi"))
        .unwrap_or_else(|e| panic!("TEDI_FW_BLOB: copying the blob {}: {e}", blob.display()));
    println!("cargo:rerun-if-changed={}", blob.display());
    println!("cargo:rerun-if-env-changed=TEDI_FW_BLOB");
    println!("cargo:rerun-if-env-changed=TEDI_FW_FRAMES");
    println!("cargo:rerun-if-env-changed=TEDI_FW_BLOCK");
    println!("cargo:rerun-if-env-changed=TEDI_FW_MHZ");
    println!("cargo:rerun-if-env-changed=TEDI_FW_STYLE");
}
