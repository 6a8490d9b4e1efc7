/* LPC2148 sonar interface board: initialise, then run the conductor on every tick. */
#include "adc_hardware.h"
#include "board_conductor.h"
#include "board_ports_lpc.h"
#include "fw_cpu.h"
#include "gpio_hardware.h"
#include "lpc214x.h"
#include "system_hardware.h"
#include "timer_hardware.h"
#include "uart_hardware.h"

static BoardConductor s_board;

static void default_irq(void) FW_IRQ;
static void default_irq(void)
{
    VICVectAddr = 0u;     /* spurious / unvectored interrupt: acknowledge and return */
}

int main(void)
{
    (void)SystemHardware_Init();   /* without lock the board runs slow but the timer still ticks */
    VICIntEnClr = 0xFFFFFFFFu;
    VICDefVectAddr = LPC_FUNC_ADDR(default_irq);
    const BoardConfig *cfg = &g_board_config_default;
    GpioHardware_Init();
    AdcHardware_Init();
    (void)UartHardware_Init(0u, cfg->robot_baud);
    (void)UartHardware_Init(1u, cfg->gps_baud);
    TimerHardware_Init();
    (void)BoardConductor_Init(&s_board, cfg, &g_board_ports_lpc, TimerHardware_NowMs());
    Cpu_EnableIrq();
    for (;;) {
        BoardConductor_Run(&s_board, TimerHardware_NowMs());
        SystemHardware_Idle();     /* sleep until the next interrupt (1 ms tick at the latest) */
    }
}
