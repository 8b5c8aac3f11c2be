//! The QEMU `mps2-an386` board, shared by the firmware binaries: the CMSDK timer as the clock,
//! stack painting for the high-water mark, and the semihosting exit. Only this file and the
//! kernels crate hold `unsafe`.

use cortex_m_semihosting::debug;
use tedi_core::rig::Rig;
use tedi_firmware_example::Board;

const STACK_PAINT: u32 = 0xCDCD_CDCD;

extern "C" {
    /// End of `.bss`/`.uninit` (cortex-m-rt): the stack grows down towards it.
    static __sheap: u32;
}

/// Paints the unused stack below the current stack pointer, so the high-water mark can be
/// read at the end. Returns the painted range.
pub fn paint_stack() -> (usize, usize) {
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
pub fn stack_low_water(bottom: usize, top: usize) -> usize {
    let mut p = bottom;
    // SAFETY: the same painted range, read back word by word.
    while p < top && unsafe { core::ptr::read_volatile(p as *const u32) } == STACK_PAINT {
        p += 4;
    }
    p
}

/// The MPS2 board: CMSDK APB timer 0 (25 MHz, counting down) as the clock; servos are
/// virtual (their pulses are in the output lines).
pub struct Mps2;

const TIMER0: usize = 0x4000_0000;
/// CMSDK APB UART 0 (QEMU's first serial port): DATA +0, STATE +4 (bit 1: a byte received),
/// CTRL +8 (bit 1: receive enable), BAUDDIV +16.
const UART0: usize = 0x4000_4000;
/// Reads of the UART's state before [`Board::read_byte`] gives up: between lines, and inside
/// one (about a million instructions).
const UART_POLLS: u32 = 25_000;
const UART_POLLS_IN_LINE: u32 = 200_000;

impl Mps2 {
    pub fn start_timer() {
        // SAFETY: TIMER0 is the CMSDK APB timer's register block on mps2-an386
        // (CTRL +0, VALUE +4, RELOAD +8); nothing else uses it.
        unsafe {
            core::ptr::write_volatile((TIMER0 + 8) as *mut u32, u32::MAX);
            core::ptr::write_volatile((TIMER0 + 4) as *mut u32, u32::MAX);
            core::ptr::write_volatile(TIMER0 as *mut u32, 1);
        }
    }

    /// Enables UART 0's receiver: the command line input.
    #[allow(dead_code)] // the real-time binary reads no commands
    pub fn start_uart() {
        // SAFETY: UART0 is the CMSDK APB UART's register block on mps2-an386; nothing else
        // uses it. A divisor of 16 is the smallest the UART accepts.
        unsafe {
            core::ptr::write_volatile((UART0 + 16) as *mut u32, 16);
            core::ptr::write_volatile((UART0 + 8) as *mut u32, 0b11);
        }
    }
}

impl Mps2 {
    /// Writes one tick's pulses from an interrupt, where the rig is not at hand: the virtual
    /// servos of this board take them as they are (a real board writes its PWM compare
    /// registers here, in the rig's channel order).
    pub fn write_pulses(&mut self, _pulses: &[u16]) -> Result<(), core::convert::Infallible> {
        Ok(())
    }
}

impl Board for Mps2 {
    type Error = core::convert::Infallible;
    fn set_pulses(&mut self, _rig: &Rig, pulses: &[u16]) -> Result<(), Self::Error> {
        self.write_pulses(pulses)
    }
    fn now(&mut self) -> u64 {
        // SAFETY: reads the VALUE register of the timer started in `start_timer`.
        let v = unsafe { core::ptr::read_volatile((TIMER0 + 4) as *const u32) };
        // Counting down from 2^32 - 1: elapsed ticks (wraps after 171 s of 25 MHz).
        (u32::MAX - v) as u64
    }
    fn read_byte(&mut self, in_line: bool) -> Option<u8> {
        // QEMU hands the UART its next byte only after many device reads (about 18,000
        // polls, 90,000 instructions), so a frame polls that long for a line to begin and
        // longer inside one (a real board takes its bytes in the receive interrupt into a
        // ring buffer instead). Built with TEDI_FW_COMMANDS=0 (the measurements) it does
        // not look at all.
        if !tedi_firmware_example::commands_enabled() {
            return None;
        }
        for _ in 0..if in_line { UART_POLLS_IN_LINE } else { UART_POLLS } {
            // SAFETY: reads the STATE and DATA registers of the UART enabled in `start_uart`;
            // reading DATA takes the byte and clears the received flag.
            unsafe {
                if core::ptr::read_volatile((UART0 + 4) as *const u32) & 2 != 0 {
                    return Some(core::ptr::read_volatile(UART0 as *const u32) as u8);
                }
            }
        }
        None
    }
}

/// Ends the QEMU run with a status (semihosting exit); a real board would just idle.
pub fn halt(status: debug::ExitStatus) -> ! {
    debug::exit(status);
    loop {
        cortex_m::asm::wfi();
    }
}
