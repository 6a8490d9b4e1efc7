#include "system_hardware.h"

#include "lpc214x.h"

static void pll_feed(void)
{
    PLL0FEED = 0xAAu;
    PLL0FEED = 0x55u;
}

bool SystemHardware_Init(void)
{
    PLL0CFG = SYSTEM_PLLCFG;
    PLL0CON = PLLCON_PLLE;
    pll_feed();
    bool locked = false;
    for (uint32_t i = 0u; i < SYSTEM_PLL_LOCK_POLLS; i++) {
        if ((PLL0STAT & PLLSTAT_PLOCK) != 0u) { locked = true; break; }
    }
    if (locked) {
        PLL0CON = PLLCON_PLLE | PLLCON_PLLC;
        pll_feed();
    }
    /* MAM: off while changing timing; 3 fetch cycles for CCLK > 40 MHz (UM10139), then fully on. */
    MAMCR = 0u;
    MAMTIM = 3u;
    MAMCR = 2u;
    VPBDIV = 2u;          /* PCLK = CCLK / 2 = 30 MHz */
    MEMMAP = 1u;          /* interrupt vectors from flash */
    return locked;
}

void SystemHardware_Idle(void)
{
    PCON = PCON_IDL;
}
