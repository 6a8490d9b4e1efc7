/*
 * Sonar ring sequencing as a pure state machine of time (no hardware access):
 * the conductor calls Sequencer_Next(now_ms) on every timer tick and performs
 * the actions it returns, so the timing is tested against a simulated clock.
 *
 * Both EZ0 chain wirings of the thesis (BW high on every module):
 * - COMMANDED loop (TX of module k -> RX of module k+1, MCU strobes RX of module 0):
 *     t=0 POWER_ON; wait power_up_ms (250, EZ0 datasheet) ; then per cycle:
 *     STROBE_HIGH, STROBE_LOW after strobe_ms; module k's analog output is valid
 *     after (k+1) ranging slots, so READ_MODULE k at t_cycle + (k+1)*slot + margin;
 *     after the last read SEND_PACKET, and the next cycle strobes 1 ms later.
 *     The first cycle after power-up includes each module's calibration
 *     (slot = calibration_ms + reading_ms = 98 ms) and its readings are discarded
 *     (READ_MODULE flagged `discard`, no packet); later cycles use slot = reading_ms.
 * - CONSTANT loop (plus feedback from the last module's TX to the first RX):
 *     POWER_ON; after power_up_ms STROBE_HIGH, then RELEASE (RX to high-Z) after
 *     strobe_ms; the ring then cycles on its own. After one full ring including
 *     calibration (n * (calibration_ms + reading_ms) + margin) every
 *     sample_period_ms: READ_MODULE 0..n-1 then SEND_PACKET.
 * Time is uint32 ms and compared by signed difference, so it may wrap.
 */
#ifndef SEQUENCER_H
#define SEQUENCER_H

#include <stdbool.h>
#include <stdint.h>

typedef enum { SEQ_MODE_COMMANDED = 0, SEQ_MODE_CONSTANT = 1 } SequencerMode;

typedef enum {
    SEQ_ACTION_NONE = 0,
    SEQ_ACTION_POWER_ON,      /* switch the supplies on, BW high */
    SEQ_ACTION_STROBE_HIGH,   /* chain RX of module 0 driven high */
    SEQ_ACTION_STROBE_LOW,    /* driven low */
    SEQ_ACTION_RELEASE,       /* RX of module 0 to high-Z (constant loop) */
    SEQ_ACTION_READ_MODULE,   /* read module `module` on its ADC channel */
    SEQ_ACTION_SEND_PACKET,
} SequencerActionKind;

typedef struct {
    SequencerActionKind kind;
    uint8_t module;           /* READ_MODULE only */
    bool discard;             /* READ_MODULE during the calibration cycle */
    uint32_t due_ms;          /* when the action was scheduled */
} SequencerAction;

typedef struct {
    SequencerMode mode;
    uint8_t module_count;       /* 1..16 */
    uint16_t power_up_ms;       /* 250 */
    uint16_t calibration_ms;    /* 49 */
    uint16_t reading_ms;        /* 49 */
    uint16_t read_margin_ms;    /* after a slot ends, before the ADC read (analog settled) */
    uint16_t strobe_ms;         /* RX high time, >= 20 us on the EZ0; 1 tick here */
    uint16_t sample_period_ms;  /* constant loop packet period, 50 */
} SequencerConfig;

typedef struct {
    SequencerConfig cfg;
    uint8_t state;
    uint8_t next_module;
    bool calibration_cycle;
    uint32_t t0_ms;             /* start of the current phase/cycle */
    uint32_t due_ms;            /* when the next action is due */
    uint32_t cycles;            /* packets scheduled so far */
} Sequencer;

/* false if the configuration is unusable (0 modules, > 16, zero periods). */
bool Sequencer_Init(Sequencer *seq, const SequencerConfig *cfg, uint32_t now_ms);
/* Next action due at or before now_ms (NONE if nothing is due). Call until NONE. */
SequencerAction Sequencer_Next(Sequencer *seq, uint32_t now_ms);
/* Time of the next pending action (for idling until then). */
uint32_t Sequencer_NextDueMs(const Sequencer *seq);

#endif
