//! TEDi on a Raspberry Pi Pico 2 (RP2350: Cortex-M33 at 150 MHz, 4 MiB of flash, 520 KiB of
//! SRAM): the default model streams forever at B = 4 and the upper-body rig's 12 servos are
//! driven by the RP2350's own PWM slices at 50 Hz, servo channel k on GPIO k + 2 (GP2..GP13),
//! from the SysTick interrupt at the rig's rate. A status line goes out on UART0 (GP0 TX,
//! 115,200 baud) once a second.
//!
//! The structure is `firmware-example/src/bin/realtime.rs` on real peripherals: the network
//! passes run in thread mode into a queue of ticks; the interrupt plays one tick per period and
//! never waits on a pass (a tick that finds the queue empty is late: the servos hold their
//! pulses, and the motion resumes delayed, never skipped). Only core 0 runs (the firmware
//! library's single-core critical sections).
#![no_std]
#![no_main]

use core::cell::RefCell;
use core::fmt::Write;
use cortex_m::interrupt::{free, Mutex};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::exception;
use embedded_hal::pwm::SetDutyCycle;
use hal::clocks::Clock;
use hal::fugit::RateExtU32;
use hal::uart::{DataBits, StopBits, UartConfig};
use panic_halt as _;
use rp235x_hal as hal;
use static_cell::ConstStaticCell;
use tedi_core::blob::Model;
use tedi_core::rig::Rig;
use tedi_firmware_example::{stream_to_queue, Board, Config, TickQueue, ARENA_LEN, BLOB, RIG_JSON};

/// The boot ROM looks for this block in the first 4 KiB of flash to start the image.
#[link_section = ".start_block"]
#[used]
pub static IMAGE_DEF: hal::block::ImageDef = hal::block::ImageDef::secure_exe();

/// The Pico 2's crystal.
const XTAL_FREQ_HZ: u32 = 12_000_000;

/// PWM: the 150 MHz system clock divided by 64 counts at 2.34375 MHz, 46,875 counts per 20 ms.
const PWM_DIV: u8 = 64;
const PWM_TOP: u16 = 46_874;

/// Ticks queued ahead of the interrupt (as in `realtime.rs`).
const QUEUE: usize = 16;

static ARENA: ConstStaticCell<[i16; ARENA_LEN]> = ConstStaticCell::new([0; ARENA_LEN]);

/// Counts for a pulse of `quarter_us` quarter-microseconds: 2.34375 counts per microsecond.
fn counts(quarter_us: u16) -> u16 {
    ((quarter_us as u32 * 75 + 64) / 128).min(PWM_TOP as u32) as u16
}

/// The six PWM slices behind GP2..GP13, servo channel k on slice (k + 2) / 2, output A for
/// even k.
struct Servos {
    pwm: hal::pwm::Slices,
}

macro_rules! set {
    ($slice:expr, $k:expr, $d:expr) => {
        if $k % 2 == 0 {
            $slice.channel_a.set_duty_cycle($d)
        } else {
            $slice.channel_b.set_duty_cycle($d)
        }
    };
}

impl Board for Servos {
    type Error = ();
    fn set_pulses(&mut self, rig: &Rig, pulses: &[u16]) -> Result<(), ()> {
        for (s, &p) in rig.servos.iter().zip(pulses) {
            let (k, d) = (s.channel, counts(p));
            let r = match (k + 2) / 2 {
                1 => set!(self.pwm.pwm1, k, d),
                2 => set!(self.pwm.pwm2, k, d),
                3 => set!(self.pwm.pwm3, k, d),
                4 => set!(self.pwm.pwm4, k, d),
                5 => set!(self.pwm.pwm5, k, d),
                6 => set!(self.pwm.pwm6, k, d),
                _ => return Err(()),
            };
            r.map_err(|_| ())?;
        }
        Ok(())
    }
    fn now(&mut self) -> u64 {
        0
    }
}

type Output = (Servos, Rig<'static>);
static SERVOS: Mutex<RefCell<Option<Output>>> = Mutex::new(RefCell::new(None));
static PLAY: Mutex<RefCell<TickQueue<QUEUE>>> = Mutex::new(RefCell::new(TickQueue::new()));

#[exception]
fn SysTick() {
    free(|cs| {
        let mut servos = SERVOS.borrow(cs).borrow_mut();
        let mut play = PLAY.borrow(cs).borrow_mut();
        let now = play.stats().interrupts;
        play.tick(now, |p| servos.as_mut().is_some_and(|(board, rig)| board.set_pulses(rig, p).is_ok()));
    });
}

fn sleep_forever() -> ! {
    loop {
        cortex_m::asm::wfi();
    }
}

/// Stops here for good, the reason on the console.
fn halt(out: &mut impl Write, why: &dyn core::fmt::Display) -> ! {
    let _ = writeln!(out, "{{\"error\":\"{why}\"}}\r");
    sleep_forever()
}

#[hal::entry]
fn main() -> ! {
    let (Some(mut pac), Some(mut cp)) = (hal::pac::Peripherals::take(), cortex_m::Peripherals::take()) else {
        sleep_forever()
    };
    let mut watchdog = hal::Watchdog::new(pac.WATCHDOG);
    let Ok(clocks) = hal::clocks::init_clocks_and_plls(
        XTAL_FREQ_HZ,
        pac.XOSC,
        pac.CLOCKS,
        pac.PLL_SYS,
        pac.PLL_USB,
        &mut pac.RESETS,
        &mut watchdog,
    ) else {
        sleep_forever()
    };
    let sio = hal::Sio::new(pac.SIO);
    let pins = hal::gpio::Pins::new(pac.IO_BANK0, pac.PADS_BANK0, sio.gpio_bank0, &mut pac.RESETS);
    let uart_pins = (pins.gpio0.into_function(), pins.gpio1.into_function());
    let Ok(mut out) = hal::uart::UartPeripheral::new(pac.UART0, uart_pins, &mut pac.RESETS)
        .enable(UartConfig::new(115_200.Hz(), DataBits::Eight, None, StopBits::One), clocks.peripheral_clock.freq())
    else {
        sleep_forever()
    };

    let mut pwm = hal::pwm::Slices::new(pac.PWM, &mut pac.RESETS);
    macro_rules! slice {
        ($s:expr, $a:expr, $b:expr) => {
            $s.set_div_int(PWM_DIV);
            $s.set_top(PWM_TOP);
            $s.enable();
            $s.channel_a.output_to($a);
            $s.channel_b.output_to($b);
        };
    }
    slice!(pwm.pwm1, pins.gpio2, pins.gpio3);
    slice!(pwm.pwm2, pins.gpio4, pins.gpio5);
    slice!(pwm.pwm3, pins.gpio6, pins.gpio7);
    slice!(pwm.pwm4, pins.gpio8, pins.gpio9);
    slice!(pwm.pwm5, pins.gpio10, pins.gpio11);
    slice!(pwm.pwm6, pins.gpio12, pins.gpio13);

    let rig = match Model::parse(&BLOB.0).and_then(|m| Rig::parse(RIG_JSON.as_bytes(), &m)) {
        Ok(r) => r,
        Err(e) => halt(&mut out, &e),
    };
    if let Some((i, s)) = rig.servos.iter().enumerate().find(|(_, s)| s.channel > 11) {
        halt(
            &mut out,
            &format_args!("rig servo {i} ({}): channel {} has no PWM output here (0..=11)", s.name, s.channel),
        );
    }
    let rate = rig.update_hz.max(1);
    let sys_hz = clocks.system_clock.freq().to_Hz();
    free(|cs| *SERVOS.borrow(cs).borrow_mut() = Some((Servos { pwm }, rig)));

    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(sys_hz / rate - 1);
    cp.SYST.clear_current();
    cp.SYST.enable_interrupt();
    let _ = writeln!(out, "{{\"board\":\"pico2\",\"mhz\":{},\"rate_hz\":{rate}}}\r", sys_hz / 1_000_000);

    let arena: &'static mut [i16; ARENA_LEN] = ARENA.take();
    // Forever, four frames per pass (the schedule the real-time figures were measured at).
    let cfg = Config { frames: u32::MAX, block: 4, primer: 0, seed: 1, limits: true, style: 0 };
    let r = stream_to_queue(
        &cfg,
        arena,
        |p| free(|cs| PLAY.borrow(cs).borrow_mut().push(p).is_ok()),
        || free(|cs| PLAY.borrow(cs).borrow().stats()),
        || cp.SYST.enable_counter(),
        cortex_m::asm::wfi,
        &mut out,
    );
    match r {
        Ok(_) => halt(&mut out, &"the stream ended"),
        Err(e) => halt(&mut out, &e),
    }
}

/// Program metadata for `picotool info`.
#[link_section = ".bi_entries"]
#[used]
pub static PICOTOOL_ENTRIES: [hal::binary_info::EntryAddr; 3] = [
    hal::binary_info::rp_cargo_bin_name!(),
    hal::binary_info::rp_cargo_version!(),
    hal::binary_info::rp_program_description!(c"TEDi motion streamer, upper-body rig on PWM"),
];
