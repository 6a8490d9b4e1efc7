/*
 * CPU-level helpers that differ between the ARM7TDMI-S target and the host.
 * FW_IRQ marks an IRQ handler (ARM IRQ entry/exit sequence on the target,
 * a plain function the tests call on the host).
 */
#ifndef FW_CPU_H
#define FW_CPU_H

#ifdef FW_HOST
#define FW_IRQ
static inline void Cpu_EnableIrq(void) {}
#else
#define FW_IRQ __attribute__((interrupt("IRQ")))
/* Clear the I bit in CPSR (we run in System mode, IRQ enabled, FIQ disabled). */
static inline void Cpu_EnableIrq(void)
{
    __asm__ volatile("msr cpsr_c, #0x5F" ::: "memory");
}
#endif

#endif /* FW_CPU_H */
