//! The firmware binary. On `thumbv7em-none-eabihf` it is the Cortex-M4F firmware for QEMU's
//! `mps2-an386` board (output through semihosting); on the host the same logic runs with a
//! host board and prints the same lines, the reference the QEMU run is compared with.
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(target_os = "none")]
mod target {
    use core::fmt::Write;
    use cortex_m_semihosting::{debug, hio};
    use static_cell::ConstStaticCell;
    use tedi_core::rig::Rig;
    use tedi_firmware_example::{default_config, run, Board, ARENA_LEN, BLOB, RIG_JSON};

    use panic_semihosting as _;

    /// The arena: a zero-initialised static (in `.bss`, no stack copy), taken once.
    static ARENA: ConstStaticCell<[i16; ARENA_LEN]> = ConstStaticCell::new([0; ARENA_LEN]);

    const STACK_PAINT: u32 = 0xCDCD_CDCD;

    extern "C" {
        /// End of `.bss`/`.uninit` (cortex-m-rt): the stack grows down towards it.
        static __sheap: u32;
    }

    /// Paints the unused stack below the current stack pointer, so the high-water mark can be
    /// read at the end. Returns the painted range.
    fn paint_stack() -> (usize, usize) {
        // Only the linker symbol's address is taken (no read), which needs no `unsafe`.
        let bottom = core::ptr::addr_of!(__sheap) as usize;
        let top = cortex_m::register::msp::read() as usize - 256;
        let mut p = bottom;
        while p < top {
            // SAFETY: [bottom, top) lies between the end of the statics and 256 bytes below the
            // live stack pointer: memory no Rust object occupies yet, 4-byte aligned.
            unsafe { core::ptr::write_volatile(p as *mut u32, STACK_PAINT) };
            p += 4;
        }
        (bottom, top)
    }

    /// Lowest stack address written since painting.
    fn stack_low_water(bottom: usize, top: usize) -> usize {
        let mut p = bottom;
        // SAFETY: the same painted range, read back word by word.
        while p < top && unsafe { core::ptr::read_volatile(p as *const u32) } == STACK_PAINT {
            p += 4;
        }
        p
    }

    /// The MPS2 board: CMSDK APB timer 0 (25 MHz, counting down) as the clock; servos are
    /// virtual (their pulses are in the output lines).
    struct Mps2;

    const TIMER0: usize = 0x4000_0000;

    impl Mps2 {
        fn start_timer() {
            // SAFETY: TIMER0 is the CMSDK APB timer's register block on mps2-an386
            // (CTRL +0, VALUE +4, RELOAD +8); nothing else uses it.
            unsafe {
                core::ptr::write_volatile((TIMER0 + 8) as *mut u32, u32::MAX);
                core::ptr::write_volatile((TIMER0 + 4) as *mut u32, u32::MAX);
                core::ptr::write_volatile(TIMER0 as *mut u32, 1);
            }
        }
    }

    impl Board for Mps2 {
        type Error = core::convert::Infallible;
        fn set_pulses(&mut self, _rig: &Rig, _pulses: &[u16]) -> Result<(), Self::Error> {
            Ok(())
        }
        fn now(&mut self) -> u64 {
            // SAFETY: reads the VALUE register of the timer started in `start_timer`.
            let v = unsafe { core::ptr::read_volatile((TIMER0 + 4) as *const u32) };
            // Counting down from 2^32 - 1: elapsed ticks (wraps after 171 s of 25 MHz).
            (u32::MAX - v) as u64
        }
    }

    /// Ends the QEMU run with a status (semihosting exit); a real board would just idle.
    fn halt(status: debug::ExitStatus) -> ! {
        debug::exit(status);
        loop {
            cortex_m::asm::wfi();
        }
    }

    pub fn main() -> ! {
        let (bottom, top) = paint_stack();
        Mps2::start_timer();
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
                    "{{\"summary\":{{\"frames\":{},\"ticks\":{},\"saturations\":{},\"timer_ticks\":{},\"max_frame_timer_ticks\":{},\"stack_bytes\":{},\"arena_bytes\":{}}}}}",
                    r.frames,
                    r.ticks,
                    r.saturations,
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
fn main() {
    use tedi_core::rig::Rig;
    use tedi_firmware_example::{default_config, run, Board, ARENA_LEN, BLOB, RIG_JSON};

    struct Host;
    impl Board for Host {
        type Error = ();
        fn set_pulses(&mut self, _: &Rig, _: &[u16]) -> Result<(), ()> {
            Ok(())
        }
        fn now(&mut self) -> u64 {
            0
        }
    }
    struct Stdout;
    impl core::fmt::Write for Stdout {
        fn write_str(&mut self, s: &str) -> core::fmt::Result {
            print!("{s}");
            Ok(())
        }
    }
    let mut arena = vec![0i16; ARENA_LEN];
    match run(&BLOB.0, RIG_JSON, &mut arena, &default_config(), &mut Host, &mut Stdout) {
        Ok(r) => eprintln!("host reference: {} frames, {} ticks, {} saturations", r.frames, r.ticks, r.saturations),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
