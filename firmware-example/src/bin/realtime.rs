//! The real-time firmware: the servo ticks come from a timer interrupt (SysTick at the rig's
//! rate) that never waits on a network pass, and the passes run in thread mode, ahead of the
//! ticks, into a queue of tick pulses (double buffering: while one block plays out, the next
//! block's pass runs). A tick that finds the queue empty is late: the servos hold their last
//! pulses and the tick is played at the next interrupt that finds it (the motion is delayed,
//! never skipped).
//!
//! Under QEMU's instruction counting (`-icount shift=0,sleep=off`: one instruction = 1 ns of
//! virtual time) the interrupt period is set so that one instruction is one cycle of a part at
//! [`tedi_firmware_example::model_mhz`] MHz (180 unless `TEDI_FW_MHZ` is set at build time).
//! It prints one summary line: ticks played, `late_ticks` (interrupts that found no tick
//! ready) and `worst_late_us` (the longest such stall, to the tick that ended it), the fewest
//! ticks queued at an interrupt (the slack), the thread's busy share while playing, and a hash
//! of every tick's pulses, which must equal the host's (`cargo run -p tedi-firmware-example
//! --bin realtime` prints the host's line).
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(target_os = "none")]
#[path = "../board_mps2.rs"]
mod board_mps2;

#[cfg(target_os = "none")]
mod target {
    use crate::board_mps2::{halt, paint_stack, stack_low_water, Mps2};
    use core::cell::RefCell;
    use core::fmt::Write;
    use cortex_m::interrupt::{free, Mutex};
    use cortex_m::peripheral::syst::SystClkSource;
    use cortex_m_rt::exception;
    use cortex_m_semihosting::{debug, hio};
    use static_cell::ConstStaticCell;
    use tedi_core::blob::Model;
    use tedi_core::rig::Rig;
    use tedi_firmware_example::{default_config, model_mhz, stream, Board, TickQueue, ARENA_LEN, BLOB, RIG_JSON};

    use panic_semihosting as _;

    static ARENA: ConstStaticCell<[i16; ARENA_LEN]> = ConstStaticCell::new([0; ARENA_LEN]);

    /// Ticks queued ahead: one block's ticks (6.3 at B = 4, 30 fps, 50 Hz) plus those that
    /// play during the next block's pass (5.5 at 180 MHz), with room to spare.
    const QUEUE: usize = 16;

    /// The CMSDK timer of `mps2-an386` counts at its 25 MHz system clock: under
    /// `-icount shift=0` one count is 40 instructions.
    const INSNS_PER_COUNT: u64 = 40;

    /// The SysTick calibration's span: 1 ms of the CMSDK timer.
    const CALIBRATION_COUNTS: u64 = 25_000;

    /// What the interrupt and the thread share (in critical sections, a few dozen
    /// instructions each).
    static PLAY: Mutex<RefCell<TickQueue<QUEUE>>> = Mutex::new(RefCell::new(TickQueue::new()));

    #[exception]
    fn SysTick() {
        let now = Mps2.now();
        free(|cs| PLAY.borrow(cs).borrow_mut().tick(now, |p| Mps2.write_pulses(p).is_ok()));
    }

    pub fn main() -> ! {
        let (bottom, top) = paint_stack();
        Mps2::start_timer();
        let mut out = match hio::hstdout() {
            Ok(o) => o,
            Err(_) => halt(debug::EXIT_FAILURE),
        };
        let Some(mut cp) = cortex_m::Peripherals::take() else { halt(debug::EXIT_FAILURE) };
        let rate = match Model::parse(&BLOB.0).and_then(|m| Rig::parse(RIG_JSON.as_bytes(), &m).map(|r| r.update_hz)) {
            Ok(hz) => hz.max(1),
            Err(e) => {
                let _ = writeln!(out, "{{\"error\":\"{e}\"}}");
                halt(debug::EXIT_FAILURE)
            }
        };
        // One tick period of the modelled part, in instructions, then in SysTick counts: the
        // SysTick's rate under QEMU is measured against the CMSDK timer over 1 ms first (its
        // clock is not the 25 MHz one in every QEMU version).
        let period = model_mhz() as u64 * 1_000_000 / rate as u64;
        cp.SYST.set_clock_source(SystClkSource::Core);
        cp.SYST.set_reload(0x00FF_FFFF);
        cp.SYST.clear_current();
        cp.SYST.enable_counter();
        let (c0, t0) = (cortex_m::peripheral::SYST::get_current(), Mps2.now());
        while Mps2.now().wrapping_sub(t0) < CALIBRATION_COUNTS {}
        let counted = c0.wrapping_sub(cortex_m::peripheral::SYST::get_current()) & 0x00FF_FFFF;
        cp.SYST.disable_counter();
        let reload = period / INSNS_PER_COUNT * counted as u64 / CALIBRATION_COUNTS;
        cp.SYST.set_reload((reload as u32).clamp(2, 0x00FF_FFFF) - 1);
        cp.SYST.clear_current();
        cp.SYST.enable_interrupt();
        let arena: &'static mut [i16; ARENA_LEN] = ARENA.take();
        let (mut started, mut idle, mut t_start) = (false, 0u64, 0u64);
        let start = |syst: &mut cortex_m::peripheral::SYST| {
            syst.enable_counter();
            Mps2.now()
        };
        let on_tick = |_: u64, _: &Rig, p: &[u16]| {
            loop {
                if free(|cs| PLAY.borrow(cs).borrow_mut().push(p).is_ok()) {
                    return true;
                }
                // The queue is full: playback starts (the first time), and the thread sleeps
                // until an interrupt has taken a tick.
                if !started {
                    t_start = start(&mut cp.SYST);
                    started = true;
                }
                let t0 = Mps2.now();
                cortex_m::asm::wfi();
                idle += Mps2.now().wrapping_sub(t0);
            }
        };
        let cfg = default_config();
        let report = stream(&BLOB.0, RIG_JSON, arena, &cfg, &mut || 0, None, |_, _, _| {}, on_tick);
        let report = match report {
            Ok(r) => r,
            Err(e) => {
                let _ = writeln!(out, "{{\"error\":\"{e}\"}}");
                halt(debug::EXIT_FAILURE)
            }
        };
        if !started {
            t_start = start(&mut cp.SYST);
        }
        // Play out what is queued, then stop the interrupt.
        let busy_until = Mps2.now();
        free(|cs| PLAY.borrow(cs).borrow_mut().producing = false);
        while free(|cs| !PLAY.borrow(cs).borrow().is_empty()) {
            cortex_m::asm::wfi();
        }
        cp.SYST.disable_counter();
        cp.SYST.disable_interrupt();
        let span = busy_until.wrapping_sub(t_start).max(1);
        let busy_permille = 1000 - (1000 * idle.min(span) / span);
        let us = |counts: u64| counts * INSNS_PER_COUNT / model_mhz() as u64;
        let stack = (cortex_m::register::msp::read() as usize).saturating_sub(stack_low_water(bottom, top)) + 256;
        let t = free(|cs| PLAY.borrow(cs).borrow().stats());
        let period_run = t.last.wrapping_sub(t.first.unwrap_or(t.last)) / t.interrupts.saturating_sub(1).max(1);
        let _ = writeln!(
            out,
            "{{\"realtime\":{{\"mhz\":{},\"rate_hz\":{},\"tick_period_us\":{},\"frames\":{},\"ticks\":{},\"played\":{},\"late_ticks\":{},\"worst_late_us\":{},\"min_queued\":{},\"busy_permille\":{},\"link_errors\":{},\"stack_bytes\":{},\"pulses_hash\":\"{:016x}\"}}}}",
            model_mhz(),
            rate,
            us(period_run),
            report.frames,
            report.ticks,
            t.played,
            t.late,
            us(t.worst_late),
            if t.min_queued == usize::MAX { 0 } else { t.min_queued },
            busy_permille,
            t.write_errors,
            stack,
            t.hash
        );
        halt(if t.played == report.ticks { debug::EXIT_SUCCESS } else { debug::EXIT_FAILURE })
    }
}

#[cfg(target_os = "none")]
#[cortex_m_rt::entry]
fn main() -> ! {
    target::main()
}

#[cfg(not(target_os = "none"))]
fn main() {
    use tedi_firmware_example::{default_config, pulses_hash, stream, ARENA_LEN, BLOB, PULSES_HASH_START, RIG_JSON};
    let mut arena = vec![0i16; ARENA_LEN];
    let mut hash = PULSES_HASH_START;
    let on_tick = |_: u64, _: &tedi_core::rig::Rig, p: &[u16]| {
        hash = pulses_hash(hash, p);
        true
    };
    match stream(&BLOB.0, RIG_JSON, &mut arena, &default_config(), &mut || 0, None, |_, _, _| {}, on_tick) {
        Ok(r) => println!(
            "{{\"realtime\":{{\"frames\":{},\"ticks\":{},\"pulses_hash\":\"{:016x}\"}}}}",
            r.frames, r.ticks, hash
        ),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
