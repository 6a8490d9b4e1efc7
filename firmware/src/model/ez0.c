#include "ez0.h"

uint32_t Ez0_CountsToRawMillimetres(uint16_t counts, uint16_t vref_mv, uint16_t vcc_mv)
{
    /* counts <= 1023, vref <= 3600 mV: numerator < 4.7e8, fits in 32 bits. */
    uint32_t num = (uint32_t)counts * vref_mv * 127u;
    uint32_t den = (uint32_t)vcc_mv * 10u;
    return (num + den / 2u) / den;
}

Ez0Status Ez0_CountsToMillimetres(uint16_t counts, const Ez0Calibration *cal, uint16_t *mm)
{
    if (cal->vcc_mv == 0u || cal->vref_mv == 0u || cal->scale_q16 <= 0) {
        return EZ0_BAD_CONFIG;
    }
    uint32_t raw = Ez0_CountsToRawMillimetres(counts, cal->vref_mv, cal->vcc_mv);
    if (raw < EZ0_FLOOR_MM / 2u) {
        return EZ0_NO_SIGNAL;
    }
    int64_t scaled = ((int64_t)raw * cal->scale_q16 + EZ0_Q16_ONE / 2) / EZ0_Q16_ONE;
    scaled += cal->offset_mm;
    if (scaled < (int64_t)EZ0_FLOOR_MM) {
        scaled = EZ0_FLOOR_MM;
    } else if (scaled > (int64_t)EZ0_CAP_MM) {
        scaled = EZ0_CAP_MM;
    }
    *mm = (uint16_t)scaled;
    return EZ0_OK;
}

uint16_t Ez0_InchesToCounts(uint16_t inches, uint16_t vref_mv, uint16_t vcc_mv)
{
    /* counts = inches * Vcc / 512 * 1024 / Vref = 2 * inches * Vcc / Vref, rounded, 10-bit. */
    uint32_t counts = (2u * (uint32_t)inches * vcc_mv + vref_mv / 2u) / vref_mv;
    return (uint16_t)(counts > 1023u ? 1023u : counts);
}
