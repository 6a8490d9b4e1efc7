/*
 * Interrupt-driven UART0 (robot link) and UART1 (GPS), 8N1, with ring buffers.
 * Writers never wait: bytes that do not fit in the TX ring are dropped and
 * counted (a packet is written whole or not at all, see UartHardware_Write).
 */
#ifndef UART_HARDWARE_H
#define UART_HARDWARE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "fw_cpu.h"

#define UART_PCLK_HZ 30000000u
#ifndef UART_TX_BURST
#define UART_TX_BURST 16u        /* bytes loaded into the 16-byte TX FIFO per THRE interrupt */
#endif

typedef struct {
    uint32_t rx_overrun;         /* bytes lost: RX ring full, or the UART's own OE flag */
    uint32_t rx_line_errors;     /* parity / framing / break */
    uint32_t tx_dropped;         /* writes refused for lack of TX ring space */
} UartStats;

/* Divisor for 16x oversampling, rounded to nearest: PCLK / (16 * baud). */
uint16_t UartHardware_Divisor(uint32_t baud);
/* port 0 or 1. Sets pins, divisor, FIFOs, enables RX interrupts and the VIC slot. */
bool UartHardware_Init(uint8_t port, uint32_t baud);
/* All-or-nothing enqueue; false (and tx_dropped += len) if it does not fit. */
bool UartHardware_Write(uint8_t port, const uint8_t *data, size_t len);
/* One received byte, or -1 if none. */
int UartHardware_ReadByte(uint8_t port);
uint16_t UartHardware_TxPending(uint8_t port);
const UartStats *UartHardware_Stats(uint8_t port);

void UartHardware_Isr0(void) FW_IRQ;
void UartHardware_Isr1(void) FW_IRQ;
/* The ISR bodies without the IRQ entry/exit (used by the ISRs and by host tests). */
void UartHardware_Service(uint8_t port);

#endif
