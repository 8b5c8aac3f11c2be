//! A second board: servos on an NXP PCA9685 over I2C (`pwm-pca9685`, embedded-hal 1.0), the
//! usual 16-channel servo driver. Compiles for the Cortex-M target; give it your HAL's I2C.

use crate::Board;
use tedi_core::rig::Rig;

pub use tedi_core::rig::{pca9685_counts as counts, PCA9685_PRESCALE as PRESCALE};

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
