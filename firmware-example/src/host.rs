//! Host-only pieces of the firmware binaries: standard output as a `core::fmt::Write` (the
//! firmware writes through semihosting instead).

/// Standard output for the host builds' JSON lines.
pub struct Stdout;

impl core::fmt::Write for Stdout {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        print!("{s}");
        Ok(())
    }
}
