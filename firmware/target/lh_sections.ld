/*
 * lh_sections.ld - output sections shared by every image; INCLUDEd after a MEMORY block
 * with regions FLASH, SRAM and CCM (stm32f407.ld for the boards and netduinoplus2,
 * qemu_mps2_an386.ld for test images too large for the STM32's 128 KiB of SRAM).
 */
ENTRY(lh_reset_handler)

/* Main stack size; the size report counts it as RAM.  Override with -Wl,--defsym. */
PROVIDE(lh_stack_size = 2048);
_estack = ORIGIN(SRAM) + LENGTH(SRAM);

SECTIONS
{
    .isr_vector : ALIGN(4)
    {
        KEEP(*(.isr_vector))
    } > FLASH

    .text : ALIGN(4)
    {
        *(.text .text.*)
        *(.rodata .rodata.*)
        KEEP(*(.init))
        KEEP(*(.fini))
        . = ALIGN(4);
    } > FLASH

    .ARM.extab : { *(.ARM.extab* .gnu.linkonce.armextab.*) } > FLASH
    .ARM.exidx : { __exidx_start = .; *(.ARM.exidx* .gnu.linkonce.armexidx.*); __exidx_end = .; } > FLASH

    .init_array : ALIGN(4)
    {
        PROVIDE_HIDDEN(__preinit_array_start = .);
        KEEP(*(.preinit_array*))
        PROVIDE_HIDDEN(__preinit_array_end = .);
        PROVIDE_HIDDEN(__init_array_start = .);
        KEEP(*(SORT(.init_array.*)))
        KEEP(*(.init_array*))
        PROVIDE_HIDDEN(__init_array_end = .);
        PROVIDE_HIDDEN(__fini_array_start = .);
        KEEP(*(SORT(.fini_array.*)))
        KEEP(*(.fini_array*))
        PROVIDE_HIDDEN(__fini_array_end = .);
    } > FLASH

    .data : ALIGN(4)
    {
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > SRAM AT > FLASH
    _sidata = LOADADDR(.data);

    .bss (NOLOAD) : ALIGN(4)
    {
        _sbss = .;
        *(.bss .bss.*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > SRAM

    /* Heap for newlib (only the semihosting test images use it, through printf). */
    .heap (NOLOAD) : ALIGN(8)
    {
        end = .;
        __end__ = .;
        PROVIDE(__HeapBase = .);
    } > SRAM
    __HeapLimit = _estack - lh_stack_size;
    __StackLimit = __HeapLimit;

    /* The main stack: the top lh_stack_size bytes of SRAM, reserved so that the size report
     * counts it and a .bss that grows into it fails the link instead of the board. */
    .stack (ORIGIN(SRAM) + LENGTH(SRAM) - lh_stack_size) (NOLOAD) : ALIGN(8)
    {
        _sstack = .;
        . = . + lh_stack_size;
    } > SRAM
    ASSERT(__end__ <= _sstack, "SRAM overflow: .data + .bss reach into the stack")

    .ccm (NOLOAD) : ALIGN(4)
    {
        _sccm = .;
        *(.ccm .ccm.*)
        . = ALIGN(4);
        _eccm = .;
    } > CCM

}
