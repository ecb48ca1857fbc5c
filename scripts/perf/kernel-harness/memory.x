/* mps2-an386 maps flash at 0x0 and RAM at 0x2000_0000. The sizes are trimmed to an
   STM32F4-class part (1 MiB flash, 128 KiB RAM) so that the linker catches images
   that would not fit a real board. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K
}
