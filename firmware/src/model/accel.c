#include "accel.h"

int32_t Accel_CountsToMmPerS2(uint16_t counts, uint16_t zero_counts, const AccelConfig *cfg)
{
    int64_t d = (int64_t)counts - zero_counts;
    int64_t num = d * cfg->vref_mv * 980665;                 /* 9806.65 mm/s^2 * 100 */
    int64_t den = (int64_t)cfg->sensitivity_mv_g * 1024 * 100;
    int64_t q = (num >= 0 ? num + den / 2 : num - den / 2) / den;
    return (int32_t)q;
}

void Accel_Init(AccelState *st)
{
    *st = (AccelState){0};
}

void Accel_Update(AccelState *st, const AccelConfig *cfg, uint16_t x_counts, uint16_t y_counts)
{
    int32_t in[2] = {
        Accel_CountsToMmPerS2(x_counts, cfg->zero_counts[0], cfg),
        Accel_CountsToMmPerS2(y_counts, cfg->zero_counts[1], cfg),
    };
    uint8_t shift = cfg->lowpass_shift > 8u ? 8u : cfg->lowpass_shift;
    for (int i = 0; i < 2; i++) {
        if (!st->primed) {
            st->filtered_mm_s2[i] = in[i];
        } else {
            /* division, not >>, so negative differences round toward zero portably */
            st->filtered_mm_s2[i] += (in[i] - st->filtered_mm_s2[i]) / (int32_t)(1L << shift);
        }
    }
    st->primed = 1u;
}

uint16_t Accel_ZeroFromSamples(const uint16_t *counts, uint16_t n)
{
    if (n == 0u) return 512u;
    uint32_t sum = 0u;
    for (uint16_t i = 0u; i < n; i++) sum += counts[i];
    return (uint16_t)((sum + n / 2u) / n);
}
