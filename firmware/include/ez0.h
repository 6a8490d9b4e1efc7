/*
 * MaxBotix LV-MaxSonar-EZ0 analog output -> millimetres (pure calculator).
 *
 * Derivation (spec/sonar_packet.md repeats it):
 *   EZ0 analog output: V_an = inches * Vcc / 512            (datasheet: Vcc/512 per inch)
 *   LPC2148 10-bit ADC:  counts = V_an * 1024 / Vref        (Vref = the ADC's VREF pin)
 *   => inches = counts * Vref * 512 / (1024 * Vcc) = counts * Vref / (2 * Vcc)
 *   => mm     = inches * 25.4 = counts * Vref * 12.7 / Vcc
 *             = counts * Vref_mV * 127 / (Vcc_mV * 10)      (integer form used here)
 *   Resolution: one ADC count = 12.7 * Vref / Vcc mm. With the thesis supply
 *   (LM317 set to 4.3 V) and Vref = 3.3 V: 9.746 mm per count (0.384 in), finer
 *   than the sensor's own 1-inch step (25.4 mm). Ratiometric (Vref = Vcc): 12.7 mm.
 * Then per-module calibration mm' = mm * scale + offset (scale in Q16), then the
 * EZ0 limits: the sensor reports anything closer than 6 in as 6 in (152 mm) and
 * at most 254 in (6452 mm); values are clamped into [152, 6452].
 * A count below half the 6-inch level cannot come from a powered EZ0 (it never
 * outputs less than 6 in): reported as EZ0_NO_SIGNAL (unpowered / disconnected).
 */
#ifndef EZ0_H
#define EZ0_H

#include <stdint.h>

#define EZ0_FLOOR_MM 152u    /* 6 in = 152.4 mm */
#define EZ0_CAP_MM   6452u   /* 254 in = 6451.6 mm */
#define EZ0_Q16_ONE  65536L

typedef struct {
    uint16_t vref_mv;        /* ADC reference, e.g. 3300 */
    uint16_t vcc_mv;         /* sonar supply set by its LM317, e.g. 4300 */
    int32_t scale_q16;       /* calibration gain, 65536 = 1.0 */
    int16_t offset_mm;       /* calibration offset added after the gain */
} Ez0Calibration;

typedef enum { EZ0_OK = 0, EZ0_NO_SIGNAL = 1, EZ0_BAD_CONFIG = 2 } Ez0Status;

/* Uncalibrated counts -> mm, rounded to nearest; no clamping. */
uint32_t Ez0_CountsToRawMillimetres(uint16_t counts, uint16_t vref_mv, uint16_t vcc_mv);
/* Full conversion: formula, calibration, clamp to [EZ0_FLOOR_MM, EZ0_CAP_MM]. */
Ez0Status Ez0_CountsToMillimetres(uint16_t counts, const Ez0Calibration *cal, uint16_t *mm);
/* Inverse used by the simulator: the count an ideal ADC reads for a range in inches. */
uint16_t Ez0_InchesToCounts(uint16_t inches, uint16_t vref_mv, uint16_t vcc_mv);

#endif
