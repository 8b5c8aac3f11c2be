//! Selects the assembly kernels for Armv7E-M targets (Cortex-M4/M7: the DSP extension with
//! SMLAD). Stable Rust exposes no `target_feature = "dsp"` cfg for Arm, so the target name
//! decides; `TEDI_KERNELS=portable` forces the portable kernels (for measuring them on the part).
fn main() {
    println!("cargo::rustc-check-cfg=cfg(tedi_dsp)");
    println!("cargo::rerun-if-env-changed=TEDI_KERNELS");
    let target = std::env::var("TARGET").unwrap_or_default();
    let portable = std::env::var("TEDI_KERNELS").is_ok_and(|v| v == "portable");
    if target.starts_with("thumbv7em-") && !portable {
        println!("cargo::rustc-cfg=tedi_dsp");
    }
}
