//! Selects the assembly kernels for Armv7E-M targets (Cortex-M4/M7: the DSP extension with
//! SMLAD). Stable Rust exposes no `target_feature = "dsp"` cfg for Arm, so the target name
//! decides; `TEDI_KERNELS=portable` forces the portable kernels (for measuring them on the part).
//! On x86_64 with an operating system (`std` present) the portable sums get an AVX2 path chosen
//! at run time (`tedi_x86`); `TEDI_KERNELS=portable` leaves it out there too.
fn main() {
    println!("cargo::rustc-check-cfg=cfg(tedi_dsp)");
    println!("cargo::rustc-check-cfg=cfg(tedi_x86)");
    println!("cargo::rerun-if-env-changed=TEDI_KERNELS");
    let target = std::env::var("TARGET").unwrap_or_default();
    let portable = std::env::var("TEDI_KERNELS").is_ok_and(|v| v == "portable");
    if target.starts_with("thumbv7em-") && !portable {
        println!("cargo::rustc-cfg=tedi_dsp");
    }
    let os = std::env::var("CARGO_CFG_TARGET_OS").unwrap_or_default();
    if target.starts_with("x86_64-") && !os.is_empty() && os != "none" && !portable {
        println!("cargo::rustc-cfg=tedi_x86");
    }
}
