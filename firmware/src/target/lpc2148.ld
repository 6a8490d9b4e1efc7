/*
 * LPC2148: 512 kB flash at 0 (the top 12 kB hold the boot loader, so 500 kB are
 * ours), 32 kB SRAM at 0x40000000 (the ISP/IAP code uses the top 288 bytes while
 * it runs, so they are left out). The stacks are a NOLOAD section at the top of
 * RAM so `size` and the RAM budget count them.
 */
INCLUDE lpc214x_regs.ld

ENTRY(Reset_Handler)

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 500K
    RAM   (rwx) : ORIGIN = 0x40000000, LENGTH = 32K - 288
}

STACK_SIZE = 16 + 16 + 16 + 256 + 64 + 1024;   /* UND ABT FIQ IRQ SVC + System (startup.S) */

SECTIONS
{
    .text :
    {
        KEEP(*(.vectors))
        *(.text .text.*)
        *(.rodata .rodata.*)
        *(.glue_7 .glue_7t .vfp11_veneer .v4_bx)
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > FLASH

    _sidata = LOADADDR(.data);
    .data : ALIGN(4)
    {
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH

    .bss (NOLOAD) : ALIGN(4)
    {
        _sbss = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM

    .stack (NOLOAD) : ALIGN(8)
    {
        . = . + STACK_SIZE;
        . = ALIGN(8);
        _stack_top = .;
    } > RAM

    /DISCARD/ : { *(.ARM.attributes) *(.comment) *(.note*) }
}
