#include "board_config.h"

/* Sonar supply: LM317 set to 4.3 V as in the thesis; ADC Vref = 3.3 V.
 * Calibration 1.0 / 0 mm until a board is measured (README "Calibration"). */
#define SONAR_CAL_DEFAULT {3300u, 4300u, EZ0_Q16_ONE, 0}

#ifndef BOARD_PACKET_FORM
#define BOARD_PACKET_FORM PACKET_FORM_EXTENDED
#endif
#ifndef BOARD_SEQ_MODE
#define BOARD_SEQ_MODE SEQ_MODE_COMMANDED
#endif
#ifndef BOARD_ACCEL_PERIOD_MS
#define BOARD_ACCEL_PERIOD_MS 0u   /* experimental: off unless built with ACCEL=1 */
#endif

const BoardConfig g_board_config_default = {
    /* thesis wiring: S1 AD1.3 (P0.12), S2 AD1.4 (P0.13), S3 AD1.6 (P0.21),
     * S4 AD1.7 (P0.22), S5 AD0.1 (P0.28) */
    .sonar_input = {{1u, 3u}, {1u, 4u}, {1u, 6u}, {1u, 7u}, {0u, 1u}},
    .sonar_cal = {SONAR_CAL_DEFAULT, SONAR_CAL_DEFAULT, SONAR_CAL_DEFAULT,
                  SONAR_CAL_DEFAULT, SONAR_CAL_DEFAULT},
    .average_len = 2u,
    .sequencer = {
        .mode = BOARD_SEQ_MODE,
        .module_count = BOARD_SONAR_COUNT,
        .power_up_ms = 250u,
        .calibration_ms = 49u,
        .reading_ms = 49u,
        .read_margin_ms = 2u,
        .strobe_ms = 1u,
        .sample_period_ms = 50u,
    },
    .packet_form = BOARD_PACKET_FORM,
    .robot_baud = 9600u,
    .gps_baud = 9600u,
    /* accelerometer X on AD0.2 (P0.29), Y on AD0.3 (P0.30): the thesis put it on
     * AD1.6/AD1.7, which sonars 3 and 4 use (its listing has a TODO about it). */
    .accel_input = {{0u, 2u}, {0u, 3u}},
    .accel = {3300u, 800u, {512u, 512u}, 3u},
    .accel_period_ms = BOARD_ACCEL_PERIOD_MS,
};
