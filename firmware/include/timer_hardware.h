/* Timer0 tick: a 1 kHz match interrupt counting milliseconds (the sampling clock). */
#ifndef TIMER_HARDWARE_H
#define TIMER_HARDWARE_H

#include <stdint.h>

#include "fw_cpu.h"

#define TIMER_PCLK_HZ 30000000u
#define TIMER_TICK_HZ 1000u

void TimerHardware_Init(void);
uint32_t TimerHardware_NowMs(void);
void TimerHardware_Isr(void) FW_IRQ;
void TimerHardware_Service(void);

#endif
