/* Register bits written by each driver, checked on the stand-in registers. */
#include "test_common.h"

#include "adc_hardware.h"
#include "board_pins.h"
#include "gpio_hardware.h"
#include "lpc214x.h"
#include "system_hardware.h"
#include "timer_hardware.h"
#include "uart_hardware.h"

static int reset(void **state)
{
    (void)state;
    Lpc214xStandin_Reset();
    return 0;
}

static void system_init_sets_pll_mam_vpb(void **state)
{
    (void)state;
    PLL0STAT = PLLSTAT_PLOCK;                  /* the stand-in PLL is locked */
    assert_true(SystemHardware_Init());
    assert_int_equal(PLL0CFG, 0x24u);          /* MSEL = 4 (M = 5), PSEL = 01 (P = 2) */
    assert_int_equal(PLL0CON, PLLCON_PLLE | PLLCON_PLLC);
    assert_int_equal(PLL0FEED, 0x55u);         /* the feed sequence ends with 0x55 */
    assert_int_equal(MAMTIM, 3u);
    assert_int_equal(MAMCR, 2u);
    assert_int_equal(VPBDIV, 2u);              /* PCLK = 60 / 2 = 30 MHz */
    assert_int_equal(MEMMAP, 1u);
}

static void system_init_does_not_hang_without_pll_lock(void **state)
{
    (void)state;
    PLL0STAT = 0u;
    assert_false(SystemHardware_Init());
    assert_int_equal(PLL0CON, PLLCON_PLLE);    /* enabled, never connected */
}

static void adc_init_selects_pins_power_and_clock(void **state)
{
    (void)state;
    PINSEL0 = 0x5u;                            /* UART0 pins already selected: must survive */
    AdcHardware_Init();
    assert_int_equal(PINSEL0, 0x5u | (3u << 24) | (3u << 26));
    assert_int_equal(PINSEL1, (2u << 10) | (1u << 12) | (1u << 24) | (1u << 26) | (1u << 28));
    assert_int_equal(PCONP, PCONP_PCAD0 | PCONP_PCAD1);
    /* CLKDIV = 6: 30 MHz / 7 = 4.29 MHz <= 4.5 MHz; PDN set; BURST clear */
    assert_int_equal(AD0CR, (6u << 8) | (1u << 21));
    assert_int_equal(AD1CR, (6u << 8) | (1u << 21));
}

static void adc_read_returns_result_bits(void **state)
{
    (void)state;
    AdcHardware_Init();
    /* AD1.3 holds a finished conversion of 0x2A5 = 677 counts in bits 15:6 */
    AD1DR3 = ADDR_DONE | (0x2A5u << 6) | 0x3Fu;   /* low bits are reserved garbage */
    uint16_t counts = 0u;
    assert_int_equal(AdcHardware_Read(1u, 3u, &counts), ADC_OK);
    assert_int_equal(counts, 0x2A5u);
    /* after the read the converter is stopped (START = 000), channel bit left */
    assert_int_equal(AD1CR & ADCR_START_MASK, 0u);
    AD0DR1 = ADDR_DONE | (1023u << 6);
    assert_int_equal(AdcHardware_Read(0u, 1u, &counts), ADC_OK);
    assert_int_equal(counts, 1023u);
}

static void adc_read_times_out_instead_of_hanging(void **state)
{
    (void)state;
    AdcHardware_Init();
    AD1DR4 = 0x2A5u << 6;                       /* DONE never set */
    uint16_t counts = 77u;
    assert_int_equal(AdcHardware_Read(1u, 4u, &counts), ADC_TIMEOUT);
    assert_int_equal(counts, 77u);              /* untouched */
    assert_int_equal(AD1CR & ADCR_START_MASK, 0u);
    assert_int_equal(AdcHardware_Read(2u, 0u, &counts), ADC_BAD_CHANNEL);
    assert_int_equal(AdcHardware_Read(0u, 8u, &counts), ADC_BAD_CHANNEL);
}

static void uart_divisor_rounding(void **state)
{
    (void)state;
    /* 30e6 / (16 * 9600) = 195.31 -> 195 (9615 baud, +0.16 %) */
    assert_int_equal(UartHardware_Divisor(9600u), 195u);
    /* 30e6 / (16 * 38400) = 48.83 -> 49 */
    assert_int_equal(UartHardware_Divisor(38400u), 49u);
    /* 30e6 / (16 * 4800) = 390.6 -> 391 */
    assert_int_equal(UartHardware_Divisor(4800u), 391u);
}

static void uart_init_registers(void **state)
{
    (void)state;
    assert_true(UartHardware_Init(0u, 9600u));
    assert_int_equal(PINSEL0 & 0xFu, 0x5u);              /* P0.0 TXD0, P0.1 RXD0 */
    assert_int_equal(U0DLL, 195u);
    assert_int_equal(U0DLM, 0u);
    assert_int_equal(U0LCR, 0x03u);                      /* 8N1, DLAB cleared again */
    assert_int_equal(U0FCR, 0x07u);
    assert_int_equal(U0IER, UART_IER_RBR | UART_IER_RLS);
    assert_true(PCONP & PCONP_PCUART0);
    assert_int_equal(VICVectCntl1, (1u << 5) | 6u);      /* slot 1 <- UART0 (channel 6) */
    assert_int_equal(VICVectAddr1, LPC_FUNC_ADDR(UartHardware_Isr0));
    assert_int_equal(VICIntEnable, 1u << 6);
    assert_true(UartHardware_Init(1u, 4800u));
    assert_int_equal(PINSEL0 & (0xFu << 16), 0x5u << 16); /* P0.8 TXD1, P0.9 RXD1 */
    assert_int_equal(PINSEL0 & 0xFu, 0x5u);              /* UART0 pins kept */
    assert_int_equal(U1DLL, 391u & 0xFFu);
    assert_int_equal(U1DLM, 391u >> 8);
    assert_int_equal(VICVectCntl2, (1u << 5) | 7u);
    assert_false(UartHardware_Init(2u, 9600u));
}

static void uart_tx_is_interrupt_driven(void **state)
{
    (void)state;
    UartHardware_Init(0u, 9600u);
    U0LSR = UART_LSR_THRE;
    const uint8_t msg[] = "ABC";
    assert_true(UartHardware_Write(0u, msg, 3u));
    /* idle transmitter kicked: first byte in THR, THRE interrupt enabled, two pending */
    assert_int_equal(U0THR, 'A');
    assert_true(U0IER & UART_IER_THRE);
    assert_int_equal(UartHardware_TxPending(0u), 2u);
    U0IIR = UART_IIR_THRE;
    UartHardware_Service(0u);
    assert_int_equal(U0THR, 'B');
    UartHardware_Service(0u);
    assert_int_equal(U0THR, 'C');
    assert_int_equal(UartHardware_TxPending(0u), 0u);
    U0THR = 0u;
    UartHardware_Service(0u);                  /* empty: nothing written, goes idle */
    assert_int_equal(U0THR, 0u);
    /* a write that does not fit is refused whole and counted */
    uint8_t big[300] = {0};
    assert_false(UartHardware_Write(0u, big, sizeof big));
    assert_int_equal(UartHardware_Stats(0u)->tx_dropped, 300u);
}

static void uart_rx_isr_fills_ring_bounded(void **state)
{
    (void)state;
    UartHardware_Init(1u, 9600u);
    U1IIR = UART_IIR_RDA;
    U1LSR = UART_LSR_RDR;                      /* stand-in RDR never clears: the ISR must stop */
    U1RBR = '$';
    UartHardware_Service(1u);
    for (int i = 0; i < 16; i++) assert_int_equal(UartHardware_ReadByte(1u), '$');
    assert_int_equal(UartHardware_ReadByte(1u), -1);   /* exactly one FIFO's worth */
    U1IIR = UART_IIR_RLS;
    U1LSR = UART_LSR_OE | UART_LSR_FE;
    UartHardware_Service(1u);
    assert_int_equal(UartHardware_Stats(1u)->rx_overrun, 1u);
    assert_int_equal(UartHardware_Stats(1u)->rx_line_errors, 1u);
    U1IIR = UART_IIR_NO_INT;
    U1LSR = UART_LSR_RDR;
    UartHardware_Service(1u);                  /* nothing pending: nothing read */
    assert_int_equal(UartHardware_ReadByte(1u), -1);
}

static void gpio_bw_strobe_and_supplies(void **state)
{
    (void)state;
    PINSEL1 = 0x3FFu | (2u << 10);             /* junk in P0.16-20's bits; AD1.6 on P0.21 */
    IO0DIR = PIN_SUPPLY_MASK;
    GpioHardware_Init();
    assert_int_equal(PINSEL1, 2u << 10);       /* P0.16..20 GPIO, P0.21 untouched */
    assert_int_equal(IO1SET, 0x1Fu << 16);     /* BW of modules 1..5 high */
    assert_int_equal(IO1CLR, 1u << 21);        /* strobe low */
    assert_int_equal(IO1DIR, (0x1Fu << 16) | (1u << 21));
    assert_int_equal(IO0DIR & PIN_SUPPLY_MASK, 0u);   /* supplies off = high-Z */
    GpioHardware_SetSupplies(0x05u);           /* modules 1 and 3 */
    assert_int_equal(IO0DIR & PIN_SUPPLY_MASK, (1u << 16) | (1u << 18));
    assert_int_equal(IO0CLR, (1u << 16) | (1u << 18));  /* driven low = PNP on */
    GpioHardware_SetSupplies(0x1Fu);
    assert_int_equal(IO0DIR & PIN_SUPPLY_MASK, PIN_SUPPLY_MASK);
    IO1SET = 0u;
    GpioHardware_SetStrobe(STROBE_HIGH);
    assert_int_equal(IO1SET, 1u << 21);
    GpioHardware_SetStrobe(STROBE_RELEASE);
    assert_int_equal(IO1DIR & (1u << 21), 0u);
    assert_int_equal(IO1DIR & PIN_BW_MASK, PIN_BW_MASK);
}

static void timer_tick_is_1khz_match_interrupt(void **state)
{
    (void)state;
    TimerHardware_Init();
    assert_int_equal(T0MR0, 29999u);           /* 30 MHz / 1 kHz - 1 */
    assert_int_equal(T0PR, 0u);
    assert_int_equal(T0MCR, TMCR_MR0I | TMCR_MR0R);
    assert_int_equal(T0TCR, TTCR_ENABLE);
    assert_true(PCONP & PCONP_PCTIM0);
    assert_int_equal(VICVectCntl0, (1u << 5) | 4u);
    assert_int_equal(VICVectAddr0, LPC_FUNC_ADDR(TimerHardware_Isr));
    assert_int_equal(TimerHardware_NowMs(), 0u);
    T0IR = 0u;
    TimerHardware_Isr();
    TimerHardware_Isr();
    assert_int_equal(TimerHardware_NowMs(), 2u);
    assert_int_equal(T0IR, TIR_MR0);           /* match flag cleared (write 1) */
    assert_int_equal(VICVectAddr, 0u);         /* end of interrupt written */
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test_setup(system_init_sets_pll_mam_vpb, reset),
        cmocka_unit_test_setup(system_init_does_not_hang_without_pll_lock, reset),
        cmocka_unit_test_setup(adc_init_selects_pins_power_and_clock, reset),
        cmocka_unit_test_setup(adc_read_returns_result_bits, reset),
        cmocka_unit_test_setup(adc_read_times_out_instead_of_hanging, reset),
        cmocka_unit_test_setup(uart_divisor_rounding, reset),
        cmocka_unit_test_setup(uart_init_registers, reset),
        cmocka_unit_test_setup(uart_tx_is_interrupt_driven, reset),
        cmocka_unit_test_setup(uart_rx_isr_fills_ring_bounded, reset),
        cmocka_unit_test_setup(gpio_bw_strobe_and_supplies, reset),
        cmocka_unit_test_setup(timer_tick_is_1khz_match_interrupt, reset),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
