#include "gpio_hardware.h"

#include "board_pins.h"
#include "lpc214x.h"

/* IOxSET/IOxCLR are write-one registers: plain stores, never read-modify-write
 * (the thesis listing's `IO1SET |= ...` reads a register that reads back the pin
 * latch, which is harmless there but wrong in principle). */

void GpioHardware_Init(void)
{
    /* P1.16..P1.25 are GPIO unless TRACESEL is set at reset. P0.16..P0.20 are
     * PINSEL1 bits 9:0; 00 = GPIO. (Bits 11:10 are P0.21 = AD1.6, left alone.) */
    PINSEL1 &= ~0x3FFu;
    IO1CLR = PIN_STROBE;
    IO1SET = PIN_BW_MASK;
    IO1DIR |= PIN_BW_MASK | PIN_STROBE;
    IO0CLR = PIN_SUPPLY_MASK;           /* output latch low, so "on" = make it an output */
    IO0DIR &= ~PIN_SUPPLY_MASK;         /* all off: high-Z */
}

void GpioHardware_SetSupplies(uint8_t mask)
{
    uint32_t on = ((uint32_t)mask & 0x1Fu) << PIN_SUPPLY_SHIFT;
    IO0CLR = on;
    IO0DIR = (IO0DIR & ~PIN_SUPPLY_MASK) | on;
}

void GpioHardware_SetStrobe(StrobeLevel level)
{
    switch (level) {
    case STROBE_HIGH:
        IO1SET = PIN_STROBE;
        IO1DIR |= PIN_STROBE;
        break;
    case STROBE_LOW:
        IO1CLR = PIN_STROBE;
        IO1DIR |= PIN_STROBE;
        break;
    case STROBE_RELEASE:
    default:
        IO1DIR &= ~PIN_STROBE;
        break;
    }
}
