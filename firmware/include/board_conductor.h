/*
 * The board's top level: runs the sequencer, reads each sonar when its reading
 * is valid, converts and filters, sends a packet per cycle on the robot link,
 * and feeds GPS bytes to the NMEA parser. Hardware is reached only through
 * BoardPorts, so the same conductor drives the LPC2148 (board_ports_lpc.c), the
 * host tests and the board simulator (tools/board_sim.c).
 */
#ifndef BOARD_CONDUCTOR_H
#define BOARD_CONDUCTOR_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "accel.h"
#include "board_config.h"
#include "gpio_hardware.h"
#include "gps_local.h"
#include "nmea.h"
#include "sequencer.h"
#include "sonar_filter.h"

typedef struct {
    /* 0 = ok; anything else = failed conversion (timeout). */
    int (*adc_read)(void *ctx, uint8_t adc, uint8_t channel, uint16_t *counts);
    void (*set_strobe)(void *ctx, StrobeLevel level);
    void (*set_supplies)(void *ctx, uint8_t mask);
    /* all-or-nothing; false = not sent (link busy) */
    bool (*robot_write)(void *ctx, const uint8_t *data, size_t len);
    /* next GPS byte or -1 */
    int (*gps_read_byte)(void *ctx);
    void *ctx;
} BoardPorts;

typedef struct {
    uint32_t adc_errors;       /* timeouts: the value is sent as "no reading" */
    uint32_t no_signal;        /* counts below any EZ0 output: sent as "no reading" */
    uint32_t packets_sent;
    uint32_t packets_dropped;  /* robot link busy */
    uint32_t nmea_status[NMEA_STATUS_COUNT_];
} BoardCounters;

typedef struct {
    const BoardConfig *cfg;
    BoardPorts ports;
    Sequencer seq;
    SonarFilter filter[BOARD_SONAR_COUNT];
    uint16_t value_mm[BOARD_SONAR_COUNT];   /* this cycle's value, PACKET_NO_READING if none */
    uint16_t sequence;
    NmeaLine gps_line;
    NmeaFix last_fix;
    bool has_fix;
    GpsLocal gps_local;
    float gps_x_east_m, gps_y_north_m;
    AccelState accel;                       /* experimental */
    uint32_t accel_due_ms;
    BoardCounters counters;
} BoardConductor;

/* false if the configuration is unusable. now_ms = the clock at power-up. */
bool BoardConductor_Init(BoardConductor *bc, const BoardConfig *cfg, const BoardPorts *ports, uint32_t now_ms);
/* Do everything due at now_ms. Never waits. */
void BoardConductor_Run(BoardConductor *bc, uint32_t now_ms);
/* The first valid fix becomes the origin; later fixes update gps_x/y. Exposed for tests. */
void BoardConductor_HandleNmea(BoardConductor *bc, const char *sentence, size_t len);

#endif
