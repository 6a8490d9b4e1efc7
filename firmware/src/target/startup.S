/*
 * LPC2148 start-up (ARM7TDMI-S, ARM state).
 * - exception vectors at 0; IRQ goes through the VIC (ldr pc, [pc, #-0xFF0]
 *   loads VICVectAddr, 0xFFFFF030, the handler of the highest-priority source);
 * - word 0x14 is the vector checksum the LPC2000 boot loader checks; lpc21isp
 *   writes it while flashing (README "Flashing");
 * - one stack per mode, carved from the top of RAM (sizes below, linker script
 *   reserves them in .stack so the RAM budget counts them);
 * - .data copied from flash, .bss zeroed, then main() in System mode with IRQ
 *   still masked (main enables it after the drivers are set up).
 */
    .equ MODE_USR, 0x10
    .equ MODE_FIQ, 0x11
    .equ MODE_IRQ, 0x12
    .equ MODE_SVC, 0x13
    .equ MODE_ABT, 0x17
    .equ MODE_UND, 0x1B
    .equ MODE_SYS, 0x1F
    .equ I_BIT, 0x80
    .equ F_BIT, 0x40

    .equ UND_STACK_SIZE, 16
    .equ ABT_STACK_SIZE, 16
    .equ FIQ_STACK_SIZE, 16
    .equ IRQ_STACK_SIZE, 256
    .equ SVC_STACK_SIZE, 64

    .section .vectors, "ax"
    .arm
    .global _vectors
_vectors:
    ldr pc, =Reset_Handler
    ldr pc, =Undef_Handler
    ldr pc, =Swi_Handler
    ldr pc, =PAbt_Handler
    ldr pc, =DAbt_Handler
    .word 0                         /* boot loader vector checksum (written by lpc21isp) */
    ldr pc, [pc, #-0xFF0]           /* IRQ: jump to VICVectAddr */
    ldr pc, =Fiq_Handler
    .ltorg

    .text
    .arm
    .global Reset_Handler
Reset_Handler:
    ldr r0, =_stack_top
    msr cpsr_c, #MODE_UND | I_BIT | F_BIT
    mov sp, r0
    sub r0, r0, #UND_STACK_SIZE
    msr cpsr_c, #MODE_ABT | I_BIT | F_BIT
    mov sp, r0
    sub r0, r0, #ABT_STACK_SIZE
    msr cpsr_c, #MODE_FIQ | I_BIT | F_BIT
    mov sp, r0
    sub r0, r0, #FIQ_STACK_SIZE
    msr cpsr_c, #MODE_IRQ | I_BIT | F_BIT
    mov sp, r0
    sub r0, r0, #IRQ_STACK_SIZE
    msr cpsr_c, #MODE_SVC | I_BIT | F_BIT
    mov sp, r0
    sub r0, r0, #SVC_STACK_SIZE
    msr cpsr_c, #MODE_SYS | I_BIT | F_BIT
    mov sp, r0                      /* the rest of .stack is the System/User stack */

    /* copy .data from its load address in flash */
    ldr r1, =_sidata
    ldr r2, =_sdata
    ldr r3, =_edata
1:  cmp r2, r3
    ldrlo r0, [r1], #4
    strlo r0, [r2], #4
    blo 1b
    /* zero .bss */
    mov r0, #0
    ldr r1, =_sbss
    ldr r2, =_ebss
2:  cmp r1, r2
    strlo r0, [r1], #4
    blo 2b

    bl main
3:  b 3b                            /* main never returns */

    /* Unexpected exceptions: park here (a debugger shows which one). */
    .weak Undef_Handler, Swi_Handler, PAbt_Handler, DAbt_Handler, Fiq_Handler
Undef_Handler:
Swi_Handler:
PAbt_Handler:
DAbt_Handler:
Fiq_Handler:
    b .
    .ltorg
