/* BoardPorts implemented on the LPC2148 drivers (hardware layer). */
#ifndef BOARD_PORTS_LPC_H
#define BOARD_PORTS_LPC_H

#include "board_conductor.h"

extern const BoardPorts g_board_ports_lpc;

#endif
