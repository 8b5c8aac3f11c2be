/* STM32F429ZI: 2 MiB of flash; 192 KiB of contiguous SRAM (SRAM1, SRAM2, SRAM3). The
   64 KiB of CCM RAM at 0x10000000 is left out: the network's arena and the stack live here. */
MEMORY
{
  FLASH : ORIGIN = 0x08000000, LENGTH = 2048K
  RAM   : ORIGIN = 0x20000000, LENGTH = 192K
}
