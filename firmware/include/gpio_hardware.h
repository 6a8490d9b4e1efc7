/* GPIO of the sonar chain: BW pins, RX strobe, LM317 supply switches. */
#ifndef GPIO_HARDWARE_H
#define GPIO_HARDWARE_H

#include <stdint.h>

typedef enum { STROBE_LOW = 0, STROBE_HIGH = 1, STROBE_RELEASE = 2 } StrobeLevel;

/* BW and strobe pins as outputs (BW high, strobe low); supply switches off (high-Z). */
void GpioHardware_Init(void);
/* Bit k of mask = module k+1's supply on. */
void GpioHardware_SetSupplies(uint8_t mask);
void GpioHardware_SetStrobe(StrobeLevel level);

#endif
