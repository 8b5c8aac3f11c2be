//! TEDi on an ST Nucleo-F429ZI (STM32F429ZI: Cortex-M4F at 168 MHz, 2 MiB flash, 192 KiB SRAM):
//! the default model streams forever at B = 4, the servos of the upper-body rig are driven by a
//! PCA9685 on I2C1 (PB8 SCL, PB9 SDA, 400 kHz) from the SysTick interrupt at the rig's rate,
//! and a status line goes out on USART3 (PD8, the ST-LINK's virtual COM port, 115,200 baud)
//! once a second.
//!
//! The structure is `firmware-example/src/bin/realtime.rs` on real peripherals: the network
//! passes run in thread mode into a queue of ticks; the interrupt plays one tick per period and
//! never waits on a pass (a tick that finds the queue empty is late: the servos hold their
//! pulses, and the motion resumes delayed, never skipped).
#![no_std]
#![no_main]

use core::cell::RefCell;
use core::fmt::Write;
use cortex_m::interrupt::{free, Mutex};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::{entry, exception};
use panic_halt as _;
use static_cell::ConstStaticCell;
use stm32f4xx_hal::i2c::{DutyCycle, I2c, Mode};
use stm32f4xx_hal::pac::{self, I2C1};
use stm32f4xx_hal::prelude::*;
use tedi_core::blob::Model;
use tedi_core::rig::Rig;
use tedi_firmware_example::pca9685::Pca9685Board;
use tedi_firmware_example::{stream_to_queue, Board, Config, TickQueue, ARENA_LEN, BLOB, RIG_JSON};

/// The core clock: the top of the range the firmware's real-time runs were measured at
/// without the F429's over-drive mode (`python3 firmware-example/measure.py`: no late tick at
/// 168 MHz and B = 4).
const SYSCLK_MHZ: u32 = 168;

/// The PCA9685's I2C address (all address pins low).
const PCA9685_ADDRESS: u8 = 0x40;

/// Ticks queued ahead of the interrupt: one block's ticks plus those that play during the next
/// block's pass, with room to spare (as in `realtime.rs`).
const QUEUE: usize = 16;

static ARENA: ConstStaticCell<[i16; ARENA_LEN]> = ConstStaticCell::new([0; ARENA_LEN]);

/// The servo output and the rig it maps, used by the interrupt only once set up.
type Servos = (Pca9685Board<I2c<I2C1>>, Rig<'static>);
static SERVOS: Mutex<RefCell<Option<Servos>>> = Mutex::new(RefCell::new(None));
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

/// Stops here for good, the reason on the console.
fn halt(out: &mut impl Write, why: &dyn core::fmt::Display) -> ! {
    let _ = writeln!(out, "{{\"error\":\"{why}\"}}\r");
    loop {
        cortex_m::asm::wfi();
    }
}

#[entry]
fn main() -> ! {
    let (Some(dp), Some(mut cp)) = (pac::Peripherals::take(), cortex_m::Peripherals::take()) else {
        loop {
            cortex_m::asm::wfi();
        }
    };
    // The ST-LINK feeds the HSE input an 8 MHz clock (bypass mode).
    let clocks = dp.RCC.constrain().cfgr.use_hse(8.MHz()).bypass_hse_oscillator().sysclk(SYSCLK_MHZ.MHz()).freeze();
    let (gpiob, gpiod) = (dp.GPIOB.split(), dp.GPIOD.split());
    let Ok(mut out) = dp.USART3.tx(gpiod.pd8, 115_200.bps(), &clocks) else {
        loop {
            cortex_m::asm::wfi();
        }
    };
    let i2c = I2c::new(dp.I2C1, (gpiob.pb8, gpiob.pb9), Mode::fast(400.kHz(), DutyCycle::Ratio2to1), &clocks);
    let board = match Pca9685Board::new(i2c, PCA9685_ADDRESS) {
        Ok(b) => b,
        Err(_) => halt(&mut out, &"no PCA9685 answers at 0x40 on I2C1 (PB8/PB9)"),
    };
    let rig = match Model::parse(&BLOB.0).and_then(|m| Rig::parse(RIG_JSON.as_bytes(), &m)) {
        Ok(r) => r,
        Err(e) => halt(&mut out, &e),
    };
    let rate = rig.update_hz.max(1);
    free(|cs| *SERVOS.borrow(cs).borrow_mut() = Some((board, rig)));

    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(clocks.sysclk().raw() / rate - 1);
    cp.SYST.clear_current();
    cp.SYST.enable_interrupt();
    let _ = writeln!(
        out,
        "{{\"board\":\"nucleo-f429zi\",\"mhz\":{},\"rate_hz\":{rate}}}\r",
        clocks.sysclk().raw() / 1_000_000
    );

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
