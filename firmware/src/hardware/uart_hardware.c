#include "uart_hardware.h"

#include "lpc214x.h"
#include "ring_buffer.h"

#define TX_RING_SIZE 256u    /* > 2 extended packets (36 bytes) */
#define RX0_RING_SIZE 32u
#define RX1_RING_SIZE 256u   /* > 3 NMEA sentences (82 bytes) */
#define RX_FIFO_DEPTH 16u

typedef struct {
    volatile uint32_t *rbr, *thr, *dll, *dlm, *ier, *iir, *fcr, *lcr, *lsr;
} UartRegs;

static const UartRegs k_regs[2] = {
    {&U0RBR, &U0THR, &U0DLL, &U0DLM, &U0IER, &U0IIR, &U0FCR, &U0LCR, &U0LSR},
    {&U1RBR, &U1THR, &U1DLL, &U1DLM, &U1IER, &U1IIR, &U1FCR, &U1LCR, &U1LSR},
};

typedef struct {
    RingBuffer tx, rx;
    volatile bool tx_idle;
    UartStats stats;
} UartData;

static uint8_t s_tx0[TX_RING_SIZE], s_rx0[RX0_RING_SIZE];
static uint8_t s_tx1[16], s_rx1[RX1_RING_SIZE];
static UartData s_uart[2];

uint16_t UartHardware_Divisor(uint32_t baud)
{
    if (baud == 0u) return 0u;
    uint32_t div = (UART_PCLK_HZ + 8u * baud) / (16u * baud);
    if (div == 0u) div = 1u;
    if (div > 0xFFFFu) div = 0xFFFFu;
    return (uint16_t)div;
}

bool UartHardware_Init(uint8_t port, uint32_t baud)
{
    if (port > 1u || baud == 0u) return false;
    const UartRegs *r = &k_regs[port];
    UartData *u = &s_uart[port];
    if (port == 0u) {
        RingBuffer_Init(&u->tx, s_tx0, sizeof s_tx0);
        RingBuffer_Init(&u->rx, s_rx0, sizeof s_rx0);
        PINSEL0 = (PINSEL0 & ~0xFu) | 0x5u;                    /* P0.0 TXD0, P0.1 RXD0 */
        PCONP |= PCONP_PCUART0;
    } else {
        RingBuffer_Init(&u->tx, s_tx1, sizeof s_tx1);
        RingBuffer_Init(&u->rx, s_rx1, sizeof s_rx1);
        PINSEL0 = (PINSEL0 & ~(0xFu << 16)) | (0x5u << 16);    /* P0.8 TXD1, P0.9 RXD1 */
        PCONP |= PCONP_PCUART1;
    }
    u->tx_idle = true;
    u->stats = (UartStats){0};
    uint16_t div = UartHardware_Divisor(baud);
    *r->lcr = UART_LCR_8N1 | UART_LCR_DLAB;
    *r->dll = div & 0xFFu;
    *r->dlm = (uint32_t)div >> 8;
    *r->lcr = UART_LCR_8N1;
    *r->fcr = UART_FCR_ENABLE_RESET;                            /* FIFOs on, RX trigger 1 byte */
    *r->ier = UART_IER_RBR | UART_IER_RLS;

    uint32_t ch = port == 0u ? VIC_CH_UART0 : VIC_CH_UART1;
    void (*isr)(void) = port == 0u ? UartHardware_Isr0 : UartHardware_Isr1;
    if (port == 0u) {
        VICVectAddr1 = LPC_FUNC_ADDR(isr);
        VICVectCntl1 = VIC_VECTCNTL_ENABLE | ch;
    } else {
        VICVectAddr2 = LPC_FUNC_ADDR(isr);
        VICVectCntl2 = VIC_VECTCNTL_ENABLE | ch;
    }
    VICIntSelect &= ~(1u << ch);                                /* IRQ, not FIQ */
    VICIntEnable = 1u << ch;
    return true;
}

/* Move up to UART_TX_BURST bytes from the ring into the TX FIFO. Caller has
 * THRE set (or is the THRE interrupt). */
static void tx_fill(uint8_t port)
{
    UartData *u = &s_uart[port];
    const UartRegs *r = &k_regs[port];
    uint8_t b;
    uint32_t n = 0u;
    while (n < UART_TX_BURST && RingBuffer_Get(&u->tx, &b)) {
        *r->thr = b;
        n++;
    }
    u->tx_idle = (n == 0u);
}

bool UartHardware_Write(uint8_t port, const uint8_t *data, size_t len)
{
    if (port > 1u) return false;
    UartData *u = &s_uart[port];
    const UartRegs *r = &k_regs[port];
    if (len > RingBuffer_Free(&u->tx)) {
        u->stats.tx_dropped += (uint32_t)len;
        return false;
    }
    for (size_t i = 0u; i < len; i++) {
        (void)RingBuffer_Put(&u->tx, data[i]);
    }
    /* Kick the transmitter if it went idle; THRE interrupt masked meanwhile so
     * the ISR and this code never fill the FIFO at the same time. */
    *r->ier &= ~UART_IER_THRE;
    if (u->tx_idle && (*r->lsr & UART_LSR_THRE) != 0u) {
        tx_fill(port);
    }
    *r->ier |= UART_IER_THRE;
    return true;
}

int UartHardware_ReadByte(uint8_t port)
{
    uint8_t b;
    if (port > 1u || !RingBuffer_Get(&s_uart[port].rx, &b)) return -1;
    return b;
}

uint16_t UartHardware_TxPending(uint8_t port)
{
    return port > 1u ? 0u : RingBuffer_Count(&s_uart[port].tx);
}

const UartStats *UartHardware_Stats(uint8_t port)
{
    return &s_uart[port > 1u ? 1u : port].stats;
}

void UartHardware_Service(uint8_t port)
{
    UartData *u = &s_uart[port];
    const UartRegs *r = &k_regs[port];
    uint32_t iir = *r->iir;
    if ((iir & UART_IIR_NO_INT) != 0u) return;
    switch (iir & UART_IIR_ID_MASK) {
    case UART_IIR_RLS: {
        uint32_t lsr = *r->lsr;                                 /* reading LSR clears it */
        if (lsr & UART_LSR_OE) u->stats.rx_overrun++;
        if (lsr & (UART_LSR_PE | UART_LSR_FE | (1u << 4))) u->stats.rx_line_errors++;
        if (lsr & UART_LSR_RDR) (void)*r->rbr;                  /* discard the bad byte */
        break;
    }
    case UART_IIR_RDA:
    case UART_IIR_CTI:
        /* bounded by the FIFO depth: never spins on a stuck RDR */
        for (uint32_t i = 0u; i < RX_FIFO_DEPTH && (*r->lsr & UART_LSR_RDR) != 0u; i++) {
            uint8_t b = (uint8_t)*r->rbr;
            if (!RingBuffer_Put(&u->rx, b)) u->stats.rx_overrun++;
        }
        break;
    case UART_IIR_THRE:
        tx_fill(port);
        break;
    default:
        break;
    }
}

void UartHardware_Isr0(void)
{
    UartHardware_Service(0u);
    VICVectAddr = 0u;     /* end of interrupt for the VIC */
}

void UartHardware_Isr1(void)
{
    UartHardware_Service(1u);
    VICVectAddr = 0u;
}
