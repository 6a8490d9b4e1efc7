#include "sonar_filter.h"

uint16_t SonarFilter_Median3(uint16_t a, uint16_t b, uint16_t c)
{
    if (a > b) { uint16_t t = a; a = b; b = t; }
    if (b > c) { b = c; }
    return a > b ? a : b;
}

void SonarFilter_Init(SonarFilter *f, uint8_t average_len)
{
    *f = (SonarFilter){0};
    if (average_len < 1u) average_len = 1u;
    if (average_len > SONAR_FILTER_MAX_AVERAGE) average_len = SONAR_FILTER_MAX_AVERAGE;
    f->average_len = average_len;
}

bool SonarFilter_Push(SonarFilter *f, uint16_t reading_mm, uint16_t *out_mm)
{
    f->raw[f->raw_next] = reading_mm;
    f->raw_next = (uint8_t)((f->raw_next + 1u) % 3u);
    if (f->raw_count < 3u) {
        f->raw_count++;
        if (f->raw_count < 3u) {
            return false;
        }
    }
    f->medians[f->median_next] = SonarFilter_Median3(f->raw[0], f->raw[1], f->raw[2]);
    f->median_next = (uint8_t)((f->median_next + 1u) % f->average_len);
    if (f->median_count < f->average_len) {
        f->median_count++;
    }
    uint32_t sum = 0u;
    for (uint8_t i = 0u; i < f->median_count; i++) {
        sum += f->medians[i];
    }
    *out_mm = (uint16_t)((sum + f->median_count / 2u) / f->median_count);
    return true;
}
