//! A second board: servos on an NXP PCA9685 over I2C (`pwm-pca9685`, embedded-hal 1.0), the
//! usual 16-channel servo driver. Compiles for the Cortex-M target; give it your HAL's I2C.
//! The host simulator drives the same board through Linux I2C (`tedi-sim --servo pca9685:DEV`).

use crate::Board;
use tedi_core::rig::Rig;

/// Prescale for 50 Hz from the chip's 25 MHz oscillator: round(25e6 / (4096 * 50)) - 1.
pub const PRESCALE: u8 = 121;

/// Off count (of 4096) for a pulse in quarter-microseconds at [`PRESCALE`]: one count lasts
/// (prescale + 1) / 25 MHz = 4.88 us.
pub fn counts(quarter_us: u16) -> u16 {
    let (q, p) = (quarter_us as u32, PRESCALE as u32 + 1);
    ((q * 25 + 2 * p) / (4 * p)).min(4095) as u16
}

pub struct Pca9685Board<I2C> {
    pub dev: pwm_pca9685::Pca9685<I2C>,
}

impl<I2C: embedded_hal::i2c::I2c> Pca9685Board<I2C> {
    /// Sets the 50 Hz prescale (the chip sleeps after power-on, when the prescaler is
    /// writable) and wakes the oscillator.
    pub fn new(i2c: I2C, address: u8) -> Result<Self, pwm_pca9685::Error<I2C::Error>> {
        let mut dev = pwm_pca9685::Pca9685::new(i2c, address)?;
        dev.set_prescale(PRESCALE)?;
        dev.enable()?;
        Ok(Pca9685Board { dev })
    }
}

impl<I2C: embedded_hal::i2c::I2c> Board for Pca9685Board<I2C> {
    type Error = pwm_pca9685::Error<I2C::Error>;
    fn set_pulses(&mut self, rig: &Rig, pulses: &[u16]) -> Result<(), Self::Error> {
        for (s, &p) in rig.servos.iter().zip(pulses) {
            let ch = pwm_pca9685::Channel::try_from(s.channel).map_err(|_| pwm_pca9685::Error::InvalidInputData)?;
            self.dev.set_channel_on_off(ch, 0, counts(p))?;
        }
        Ok(())
    }
    fn now(&mut self) -> u64 {
        0
    }
}
