/* Host register stand-in: every LPC214x register is an ordinary variable. */
#include "lpc214x.h"

#define LPC_REG(name, addr) volatile uint32_t name;
#include "lpc214x_regs.def"
#undef LPC_REG

void Lpc214xStandin_Reset(void)
{
#define LPC_REG(name, addr) name = 0u;
#include "lpc214x_regs.def"
#undef LPC_REG
}
