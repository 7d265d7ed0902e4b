/* Linker script for QEMU's mps2-an500 (Cortex-M7) and mps2-an386 (Cortex-M4): code in ZBT SSRAM1
 * (0x00000000, 4 MB, where the vector table is fetched at reset), data in ZBT SSRAM2/3 (0x20000000, 4 MB).
 * The model object's sections are placed first in each output section so the map shows them together. */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 4M
    RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 4M
}
ENTRY(Reset_Handler)

SECTIONS
{
    .vectors : { KEEP(*(.vectors)) } > FLASH
    .text : {
        *haarn_int8.o(.text .text.*)
        *(.text .text.*)
        *haarn_int8.o(.rodata .rodata.*)
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } > FLASH
    .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > FLASH
    _sidata = LOADADDR(.data);
    .data : {
        . = ALIGN(4);
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH
    .bss (NOLOAD) : {
        . = ALIGN(4);
        _sbss = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM
    _estack = ORIGIN(RAM) + LENGTH(RAM);
}
