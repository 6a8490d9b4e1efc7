/* ADC0/ADC1 software-started conversions with a bounded wait for DONE. */
#ifndef ADC_HARDWARE_H
#define ADC_HARDWARE_H

#include <stdint.h>

/* PCLK 30 MHz / (6 + 1) = 4.29 MHz <= 4.5 MHz maximum ADC clock (UM10139). */
#define ADC_CLKDIV 6u
/* A 10-bit conversion takes 11 ADC clocks = 2.6 us; a poll of the data register
 * over the VPB costs >= 4 CCLK, so 4000 polls (>= 0.27 ms) is a generous bound. */
#define ADC_POLL_LIMIT 4000u

typedef enum { ADC_OK = 0, ADC_TIMEOUT = 1, ADC_BAD_CHANNEL = 2 } AdcStatus;

/* Power both ADCs, set the clock divider, select the pin functions of the sonar
 * and accelerometer inputs (thesis wiring, README "Wiring"). */
void AdcHardware_Init(void);
/* One conversion of channel 0..7 on ADC 0 or 1; *counts valid only on ADC_OK. */
AdcStatus AdcHardware_Read(uint8_t adc, uint8_t channel, uint16_t *counts);

#endif
