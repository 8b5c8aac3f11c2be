//! The firmware binary. On `thumbv7em-none-eabihf` it is the Cortex-M4F firmware for QEMU's
//! `mps2-an386` board (output through semihosting); on the host the same logic runs with a
//! host board and prints the same lines, the reference the QEMU run is compared with.
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(target_os = "none")]
mod board_mps2;

#[cfg(target_os = "none")]
mod target {
    use core::fmt::Write;
    use cortex_m_semihosting::{debug, hio};
    use static_cell::ConstStaticCell;
    use tedi_firmware_example::{default_config, run, ARENA_LEN, BLOB, RIG_JSON};

    use crate::board_mps2::{halt, paint_stack, stack_low_water, Mps2};
    use panic_semihosting as _;

    /// The arena: a zero-initialised static (in `.bss`, no stack copy), taken once.
    static ARENA: ConstStaticCell<[i16; ARENA_LEN]> = ConstStaticCell::new([0; ARENA_LEN]);

    pub fn main() -> ! {
        let (bottom, top) = paint_stack();
        Mps2::start_timer();
        Mps2::start_uart();
        let arena: &'static mut [i16; ARENA_LEN] = ARENA.take();
        let mut out = match hio::hstdout() {
            Ok(o) => o,
            Err(_) => halt(debug::EXIT_FAILURE),
        };
        let cfg = default_config();
        let mut board = Mps2;
        match run(&BLOB.0, RIG_JSON, arena, &cfg, &mut board, &mut out) {
            Ok(r) => {
                let low = stack_low_water(bottom, top);
                let stack_top = cortex_m::register::msp::read() as usize;
                let _ = writeln!(
                    out,
                    "{{\"summary\":{{\"frames\":{},\"ticks\":{},\"saturations\":{},\"projected_joints\":{},\"timer_ticks\":{},\"max_frame_timer_ticks\":{},\"stack_bytes\":{},\"arena_bytes\":{}}}}}",
                    r.frames,
                    r.ticks,
                    r.saturations,
                    r.projected_joints,
                    r.total_frame_time,
                    r.max_frame_time,
                    // Used stack: from the top of the painted range (plus the 256 bytes above
                    // it and the frames of main) down to the lowest word overwritten.
                    stack_top.saturating_sub(low) + 256,
                    2 * ARENA_LEN
                );
                halt(debug::EXIT_SUCCESS)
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
mod host;

#[cfg(not(target_os = "none"))]
fn main() {
    use tedi_firmware_example::{default_config, run, NoBoard, ARENA_LEN, BLOB, RIG_JSON};

    let mut arena = vec![0i16; ARENA_LEN];
    match run(&BLOB.0, RIG_JSON, &mut arena, &default_config(), &mut NoBoard, &mut host::Stdout) {
        Ok(r) => eprintln!(
            "host reference: {} frames, {} ticks, {} saturations, {} projected joints",
            r.frames, r.ticks, r.saturations, r.projected_joints
        ),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
