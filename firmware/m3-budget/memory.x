/* QEMU's mps2-an385 (Cortex-M3): 4 MiB SSRAM at 0x0 stands in for flash,
   RAM at 0x20000000. The STM32F103 has 20 KiB of RAM; 64 KiB here leaves
   room for the harness's own buffers (the device's RAM use is printed). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 64K
}
