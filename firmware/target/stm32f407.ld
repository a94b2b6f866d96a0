/*
 * stm32f407.ld - linker script for the STM32F407VG of both boards (and the STM32F405 of the
 * qemu netduinoplus2 machine, which has the same memory map).
 * Memory map: RM0090 section 2.3 (Table 1) and section 2.4 (embedded SRAM):
 *   flash main memory  1 MiB at 0x0800 0000 (boot from main flash aliases it at 0)
 *   SRAM1 + SRAM2    128 KiB at 0x2000 0000 (112 + 16 KiB, contiguous; DMA can reach it)
 *   CCM data RAM      64 KiB at 0x1000 0000 (CPU data bus only: no DMA, no code)
 * Layout: vector table first in flash (VTOR reset value 0 = flash alias), .data copied from
 * flash by the reset handler, .bss zeroed, .ccm (NOLOAD) for CPU-only buffers such as the
 * pulse ring, main stack at the top of SRAM.
 */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    SRAM  (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
    CCM   (rw)  : ORIGIN = 0x10000000, LENGTH = 64K
}

INCLUDE lh_sections.ld
