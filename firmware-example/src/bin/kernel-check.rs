//! The kernel self-test binary: on `thumbv7em-none-eabihf` (QEMU `mps2-an386`) it runs every
//! conv and group-norm layer of the bundled blob through the scalar reference and the
//! assembly kernels, printing one JSON line per layer (outputs compared, clamp counts, the
//! fast output's CRC, timer ticks of each path) and exits with failure on any difference. On
//! the host the same lines come from the portable kernels; `tests/tests/firmware.rs` compares
//! the two runs field by field (ticks aside) and `measure.py` reads the ticks.
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(target_os = "none")]
#[path = "../board_mps2.rs"]
mod board_mps2;

#[cfg(target_os = "none")]
mod target {
    use crate::board_mps2::{halt, paint_stack, stack_low_water, Mps2};
    use core::fmt::Write;
    use cortex_m_semihosting::{debug, hio};
    use static_cell::ConstStaticCell;
    use tedi_firmware_example::{check_kernels, ARENA_LEN, BLOB};

    use panic_semihosting as _;

    static ARENA: ConstStaticCell<[i16; ARENA_LEN]> = ConstStaticCell::new([0; ARENA_LEN]);

    pub fn main() -> ! {
        let (bottom, top) = paint_stack();
        Mps2::start_timer();
        let arena: &'static mut [i16; ARENA_LEN] = ARENA.take();
        let mut out = match hio::hstdout() {
            Ok(o) => o,
            Err(_) => halt(debug::EXIT_FAILURE),
        };
        match check_kernels(&BLOB.0, arena, &mut Mps2, &mut out) {
            Ok(r) => {
                let used =
                    (cortex_m::register::msp::read() as usize).saturating_sub(stack_low_water(bottom, top)) + 256;
                let _ = writeln!(
                    out,
                    "{{\"summary\":{{\"layers\":{},\"mismatches\":{},\"saturation_differences\":{},\"kernels\":\"{}\",\"stack_bytes\":{}}}}}",
                    r.layers,
                    r.mismatches,
                    r.saturation_differences,
                    tedi_kernels::PATH,
                    used
                );
                halt(if r.mismatches == 0 && r.saturation_differences == 0 {
                    debug::EXIT_SUCCESS
                } else {
                    debug::EXIT_FAILURE
                })
            }
            Err(e) => {
                let _ = writeln!(out, "{{\"error\":\"{e}\"}}");
                halt(debug::EXIT_FAILURE)
            }
        }
    }
}

#[cfg(target_os = "none")]
#[cortex_m_rt::entry]
fn main() -> ! {
    target::main()
}

#[cfg(not(target_os = "none"))]
#[path = "../host.rs"]
mod host;

#[cfg(not(target_os = "none"))]
fn main() {
    use tedi_firmware_example::{check_kernels, NoBoard, ARENA_LEN, BLOB};
    let mut arena = vec![0i16; ARENA_LEN];
    match check_kernels(&BLOB.0, &mut arena, &mut NoBoard, &mut host::Stdout) {
        Ok(r) if r.mismatches == 0 && r.saturation_differences == 0 => {
            eprintln!("{} layers bit-exact ({} kernels)", r.layers, tedi_kernels::PATH)
        }
        Ok(r) => {
            eprintln!("{} mismatching outputs, {} clamp-count differences", r.mismatches, r.saturation_differences);
            std::process::exit(1);
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
