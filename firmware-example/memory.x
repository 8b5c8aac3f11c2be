/* MPS2-AN386 (Cortex-M4 FPGA image, as emulated by qemu-system-arm -machine mps2-an386). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
