/* Clocks: PLL0 12 MHz crystal -> 60 MHz CCLK, VPB 30 MHz, MAM fully enabled. */
#ifndef SYSTEM_HARDWARE_H
#define SYSTEM_HARDWARE_H

#include <stdbool.h>
#include <stdint.h>

/* M = 5 (MSEL = 4), P = 2 (PSEL = 01): CCLK = 12 MHz * 5 = 60 MHz,
 * Fcco = CCLK * 2 * P = 240 MHz, inside the 156..320 MHz range. */
#define SYSTEM_PLLCFG 0x24u
#define SYSTEM_PLL_LOCK_POLLS 100000u

/* false if PLL0 did not lock within SYSTEM_PLL_LOCK_POLLS (the CPU then stays on
 * the 12 MHz oscillator; the caller decides what to do). */
bool SystemHardware_Init(void);
/* Idle mode until the next interrupt (the timer tick wakes us every ms). */
void SystemHardware_Idle(void);

#endif
