#include "timer_hardware.h"

#include "lpc214x.h"

static volatile uint32_t s_now_ms;

void TimerHardware_Init(void)
{
    PCONP |= PCONP_PCTIM0;
    T0TCR = TTCR_RESET;
    T0PR = 0u;                                         /* TC counts PCLK */
    T0MR0 = TIMER_PCLK_HZ / TIMER_TICK_HZ - 1u;        /* 29999: match every 1 ms */
    T0MCR = TMCR_MR0I | TMCR_MR0R;                     /* interrupt and reset on MR0 */
    T0IR = TIR_MR0;                                    /* clear a stale match flag */
    s_now_ms = 0u;
    VICVectAddr0 = LPC_FUNC_ADDR(TimerHardware_Isr);   /* slot 0: highest priority */
    VICVectCntl0 = VIC_VECTCNTL_ENABLE | VIC_CH_TIMER0;
    VICIntSelect &= ~(1u << VIC_CH_TIMER0);
    VICIntEnable = 1u << VIC_CH_TIMER0;
    T0TCR = TTCR_ENABLE;
}

uint32_t TimerHardware_NowMs(void)
{
    return s_now_ms;                                   /* 32-bit load: atomic on ARM7 */
}

void TimerHardware_Service(void)
{
    T0IR = TIR_MR0;
    s_now_ms = s_now_ms + 1u;
}

void TimerHardware_Isr(void)
{
    TimerHardware_Service();
    VICVectAddr = 0u;
}
