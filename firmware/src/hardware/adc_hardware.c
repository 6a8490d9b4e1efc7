#include "adc_hardware.h"

#include "lpc214x.h"

/* Pin functions (UM10139 table "Pin function select register"):
 *   PINSEL0 25:24 = 11  P0.12 -> AD1.3 (sonar 1)
 *   PINSEL0 27:26 = 11  P0.13 -> AD1.4 (sonar 2)
 *   PINSEL1 11:10 = 10  P0.21 -> AD1.6 (sonar 3)
 *   PINSEL1 13:12 = 01  P0.22 -> AD1.7 (sonar 4)
 *   PINSEL1 25:24 = 01  P0.28 -> AD0.1 (sonar 5)
 *   PINSEL1 27:26 = 01  P0.29 -> AD0.2 (accelerometer X)
 *   PINSEL1 29:28 = 01  P0.30 -> AD0.3 (accelerometer Y) */
#define PINSEL0_ADC_MASK  ((3u << 24) | (3u << 26))
#define PINSEL0_ADC_BITS  ((3u << 24) | (3u << 26))
#define PINSEL1_ADC_MASK  ((3u << 10) | (3u << 12) | (3u << 24) | (3u << 26) | (3u << 28))
#define PINSEL1_ADC_BITS  ((2u << 10) | (1u << 12) | (1u << 24) | (1u << 26) | (1u << 28))

static volatile uint32_t *const k_ad0dr[8] = {&AD0DR0, &AD0DR1, &AD0DR2, &AD0DR3,
                                              &AD0DR4, &AD0DR5, &AD0DR6, &AD0DR7};
static volatile uint32_t *const k_ad1dr[8] = {&AD1DR0, &AD1DR1, &AD1DR2, &AD1DR3,
                                              &AD1DR4, &AD1DR5, &AD1DR6, &AD1DR7};

void AdcHardware_Init(void)
{
    PINSEL0 = (PINSEL0 & ~PINSEL0_ADC_MASK) | PINSEL0_ADC_BITS;
    PINSEL1 = (PINSEL1 & ~PINSEL1_ADC_MASK) | PINSEL1_ADC_BITS;
    PCONP |= PCONP_PCAD0 | PCONP_PCAD1;
    /* software-controlled mode (BURST = 0), powered (PDN), clock divider set */
    AD0CR = (ADC_CLKDIV << ADCR_CLKDIV_SHIFT) | ADCR_PDN;
    AD1CR = (ADC_CLKDIV << ADCR_CLKDIV_SHIFT) | ADCR_PDN;
}

AdcStatus AdcHardware_Read(uint8_t adc, uint8_t channel, uint16_t *counts)
{
    if (adc > 1u || channel > 7u) {
        return ADC_BAD_CHANNEL;
    }
    volatile uint32_t *cr = adc == 0u ? &AD0CR : &AD1CR;
    volatile uint32_t *dr = adc == 0u ? k_ad0dr[channel] : k_ad1dr[channel];
    /* Writing ADCR with START = 001 selects the one channel and starts; the write
     * also clears DONE of the previous conversion. */
    *cr = (ADC_CLKDIV << ADCR_CLKDIV_SHIFT) | ADCR_PDN | (1u << channel) | ADCR_START_NOW;
    for (uint32_t i = 0u; i < ADC_POLL_LIMIT; i++) {
        uint32_t v = *dr;
        if ((v & ADDR_DONE) != 0u) {
            *cr = (ADC_CLKDIV << ADCR_CLKDIV_SHIFT) | ADCR_PDN;     /* stop: START = 000 */
            *counts = (uint16_t)((v >> ADDR_RESULT_SHIFT) & ADDR_RESULT_MASK);
            return ADC_OK;
        }
    }
    *cr = (ADC_CLKDIV << ADCR_CLKDIV_SHIFT) | ADCR_PDN;
    return ADC_TIMEOUT;
}
