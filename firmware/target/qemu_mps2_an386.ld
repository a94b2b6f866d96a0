/*
 * qemu_mps2_an386.ld - memory of qemu's mps2-an386 machine (ARM MPS2 + AN386: a Cortex-M4
 * with the same FPv4-SP FPU as the STM32F407), used only for test images whose static
 * buffers exceed the STM32's SRAM (the core's host unit tests keep ~0.5 MB of frames).
 * Same CPU and FPU, so the arithmetic is the board's; only the memory map differs:
 *   ZBT SSRAM1 4 MiB at 0x0000 0000 (code, loaded by qemu), SSRAM2/3 4 MiB at 0x2000 0000.
 * The last 64 KiB of SSRAM2/3 stands in for the CCM region.
 */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 4096K
    SRAM  (rwx) : ORIGIN = 0x20000000, LENGTH = 4032K
    CCM   (rw)  : ORIGIN = 0x203F0000, LENGTH = 64K
}

INCLUDE lh_sections.ld
