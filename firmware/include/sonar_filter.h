/*
 * Per-module reading filter: median of the last three readings (rejects a
 * single spike: one wrong reading among three never reaches the output), then
 * the mean of the last `average_len` medians (the thesis' averaging before
 * packing). No output until three readings have arrived. Lag: a step change
 * shows after 2 readings and is fully in after 1 + average_len readings.
 */
#ifndef SONAR_FILTER_H
#define SONAR_FILTER_H

#include <stdbool.h>
#include <stdint.h>

#define SONAR_FILTER_MAX_AVERAGE 8u

typedef struct {
    uint16_t raw[3];
    uint16_t medians[SONAR_FILTER_MAX_AVERAGE];
    uint8_t raw_count;       /* readings seen, saturates at 3 */
    uint8_t raw_next;
    uint8_t median_count;    /* saturates at average_len */
    uint8_t median_next;
    uint8_t average_len;     /* 1..SONAR_FILTER_MAX_AVERAGE */
} SonarFilter;

uint16_t SonarFilter_Median3(uint16_t a, uint16_t b, uint16_t c);
/* average_len outside 1..8 is clamped into it. */
void SonarFilter_Init(SonarFilter *f, uint8_t average_len);
/* Push one reading [mm]; true and *out_mm set once three readings are in. */
bool SonarFilter_Push(SonarFilter *f, uint16_t reading_mm, uint16_t *out_mm);

#endif
