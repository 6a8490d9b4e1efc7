/*
 * EXPERIMENTAL (as in the thesis, where integrating it for position drifted and
 * was left as future work): Freescale MMA7360L X/Y analog outputs -> m/s^2.
 *   MMA7360L, 1.5 g range, Vdd = 3.3 V: zero-g at Vdd/2, 800 mV/g (both
 *   ratiometric to Vdd). With the ADC's Vref = Vdd:
 *   a [mm/s^2] = (counts - zero_counts) * Vref_mV * 9806.65 / (sens_mV_per_g * 1024)
 *   Resolution at defaults: 1 count = 3300/1024/800 g = 4.03 mg = 39.5 mm/s^2.
 * Then a first-order low-pass y += (x - y) / 2^shift (sample-rate dependent cut-off:
 * fc = fs / (2 pi (2^shift - 1)) approximately; 4.55 Hz at fs = 200 Hz, shift = 3).
 * Only the conversion and the filter are offered: no integration to position.
 */
#ifndef ACCEL_H
#define ACCEL_H

#include <stdint.h>

typedef struct {
    uint16_t vref_mv;            /* 3300 */
    uint16_t sensitivity_mv_g;   /* 800 in the 1.5 g range, 206 in the 6 g range */
    uint16_t zero_counts[2];     /* X, Y zero-g level; 512 = Vdd/2 nominal */
    uint8_t lowpass_shift;       /* 0 = no filtering, up to 8 */
} AccelConfig;

typedef struct {
    int32_t filtered_mm_s2[2];   /* X, Y [mm/s^2] */
    uint8_t primed;
} AccelState;

int32_t Accel_CountsToMmPerS2(uint16_t counts, uint16_t zero_counts, const AccelConfig *cfg);
void Accel_Init(AccelState *st);
/* Convert one X/Y sample and low-pass it; the first sample initialises the filter. */
void Accel_Update(AccelState *st, const AccelConfig *cfg, uint16_t x_counts, uint16_t y_counts);
/* Zero-g offset from samples taken at rest, level: mean of n counts. */
uint16_t Accel_ZeroFromSamples(const uint16_t *counts, uint16_t n);

#endif
