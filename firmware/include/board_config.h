/*
 * Board configuration: which ADC channel each sonar is on, its calibration,
 * the sequencing timings and the link settings. Const data, separate from the
 * conductor's mutable state (BoardConductor).
 */
#ifndef BOARD_CONFIG_H
#define BOARD_CONFIG_H

#include <stdint.h>

#include "accel.h"
#include "ez0.h"
#include "packet.h"
#include "sequencer.h"

#define BOARD_SONAR_COUNT 5u

typedef struct {
    uint8_t adc;        /* 0 = ADC0, 1 = ADC1 */
    uint8_t channel;    /* 0..7 */
} AdcInput;

typedef struct {
    AdcInput sonar_input[BOARD_SONAR_COUNT];
    Ez0Calibration sonar_cal[BOARD_SONAR_COUNT];
    uint8_t average_len;            /* readings averaged after the median of three */
    SequencerConfig sequencer;
    PacketForm packet_form;
    uint32_t robot_baud;            /* UART0 */
    uint32_t gps_baud;              /* UART1 */
    AdcInput accel_input[2];        /* X, Y (experimental) */
    AccelConfig accel;
    uint16_t accel_period_ms;       /* 0 = accelerometer off */
} BoardConfig;

/* The wiring and settings of the thesis board (README "Wiring"). */
extern const BoardConfig g_board_config_default;

#endif
