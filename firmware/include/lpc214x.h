/*
 * LPC214x registers: declarations shared by the target and the host build.
 *
 * Each register in lpc214x_regs.def is declared `extern volatile uint32_t NAME`.
 * Target: the linker places NAME at its silicon address (build/target/lpc214x_regs.ld,
 * generated from the .def). Host: src/host/lpc214x_standin.c defines NAME as an
 * ordinary variable ("register stand-in"); registers that share an address on
 * silicon (U0RBR/U0THR/U0DLL, IIR/FCR) are separate variables there on purpose,
 * so a test can check each one a driver wrote.
 */
#ifndef LPC214X_H
#define LPC214X_H

#include <stdint.h>

#define LPC_REG(name, addr) extern volatile uint32_t name;
#include "lpc214x_regs.def"
#undef LPC_REG

/* A handler's address as stored in a VIC slot (32 bits on the target; on a
 * 64-bit host truncated: tests only compare it with the expected function's). */
#define LPC_FUNC_ADDR(f) ((uint32_t)(uintptr_t)(f))

#ifdef FW_HOST
/* Zero every stand-in register (test set-up). */
void Lpc214xStandin_Reset(void);
#endif

/* ---- bit definitions (UM10139) ---- */
#define PLLCON_PLLE       (1u << 0)
#define PLLCON_PLLC       (1u << 1)
#define PLLSTAT_PLOCK     (1u << 10)
#define PCONP_PCTIM0      (1u << 1)
#define PCONP_PCUART0     (1u << 3)
#define PCONP_PCUART1     (1u << 4)
#define PCONP_PCAD0       (1u << 12)
#define PCONP_PCAD1       (1u << 20)
#define PCON_IDL          (1u << 0)

#define ADCR_CLKDIV_SHIFT 8u
#define ADCR_BURST        (1u << 16)
#define ADCR_PDN          (1u << 21)
#define ADCR_START_MASK   (7u << 24)
#define ADCR_START_NOW    (1u << 24)
#define ADDR_DONE         (1u << 31)
#define ADDR_OVERRUN      (1u << 30)
#define ADDR_RESULT_SHIFT 6u
#define ADDR_RESULT_MASK  0x3FFu

#define UART_LCR_8N1      0x03u
#define UART_LCR_DLAB     0x80u
#define UART_FCR_ENABLE_RESET 0x07u
#define UART_IER_RBR      (1u << 0)
#define UART_IER_THRE     (1u << 1)
#define UART_IER_RLS      (1u << 2)
#define UART_IIR_NO_INT   (1u << 0)
#define UART_IIR_ID_MASK  0x0Eu
#define UART_IIR_RLS      0x06u
#define UART_IIR_RDA      0x04u
#define UART_IIR_CTI      0x0Cu
#define UART_IIR_THRE     0x02u
#define UART_LSR_RDR      (1u << 0)
#define UART_LSR_OE       (1u << 1)
#define UART_LSR_PE       (1u << 2)
#define UART_LSR_FE       (1u << 3)
#define UART_LSR_THRE     (1u << 5)

#define TMCR_MR0I         (1u << 0)
#define TMCR_MR0R         (1u << 1)
#define TIR_MR0           (1u << 0)
#define TTCR_ENABLE       (1u << 0)
#define TTCR_RESET        (1u << 1)

#define VIC_CH_TIMER0     4u
#define VIC_CH_UART0      6u
#define VIC_CH_UART1      7u
#define VIC_VECTCNTL_ENABLE (1u << 5)

#endif /* LPC214X_H */
