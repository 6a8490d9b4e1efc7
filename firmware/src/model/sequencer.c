#include "sequencer.h"

enum {
    S_POWER_ON = 0,
    S_STROBE_HIGH,
    S_STROBE_END,
    S_READ,
    S_SEND,
};

static bool reached(uint32_t now, uint32_t due)
{
    return (int32_t)(now - due) >= 0;
}

bool Sequencer_Init(Sequencer *seq, const SequencerConfig *cfg, uint32_t now_ms)
{
    if (cfg->module_count == 0u || cfg->module_count > 16u || cfg->reading_ms == 0u ||
        cfg->strobe_ms == 0u || (cfg->mode == SEQ_MODE_CONSTANT && cfg->sample_period_ms == 0u) ||
        (cfg->mode != SEQ_MODE_COMMANDED && cfg->mode != SEQ_MODE_CONSTANT)) {
        return false;
    }
    *seq = (Sequencer){0};
    seq->cfg = *cfg;
    seq->state = S_POWER_ON;
    seq->due_ms = now_ms;
    seq->t0_ms = now_ms;
    seq->calibration_cycle = true;
    return true;
}

uint32_t Sequencer_NextDueMs(const Sequencer *seq)
{
    return seq->due_ms;
}

static uint32_t slot_ms(const Sequencer *seq)
{
    return seq->calibration_cycle ? (uint32_t)seq->cfg.calibration_ms + seq->cfg.reading_ms
                                  : seq->cfg.reading_ms;
}

SequencerAction Sequencer_Next(Sequencer *seq, uint32_t now_ms)
{
    SequencerAction a = {SEQ_ACTION_NONE, 0u, false, seq->due_ms};
    if (!reached(now_ms, seq->due_ms)) {
        return a;
    }
    const SequencerConfig *c = &seq->cfg;
    switch (seq->state) {
    case S_POWER_ON:
        a.kind = SEQ_ACTION_POWER_ON;
        seq->state = S_STROBE_HIGH;
        seq->due_ms = seq->due_ms + c->power_up_ms;
        break;
    case S_STROBE_HIGH:
        a.kind = SEQ_ACTION_STROBE_HIGH;
        /* The modules react to the strobe when it really happens: time the cycle from now. */
        seq->t0_ms = now_ms;
        seq->state = S_STROBE_END;
        seq->due_ms = now_ms + c->strobe_ms;
        break;
    case S_STROBE_END:
        seq->state = S_READ;
        seq->next_module = 0u;
        if (c->mode == SEQ_MODE_COMMANDED) {
            a.kind = SEQ_ACTION_STROBE_LOW;
            seq->due_ms = seq->t0_ms + slot_ms(seq) + c->read_margin_ms;
        } else {
            a.kind = SEQ_ACTION_RELEASE;
            seq->due_ms = seq->t0_ms +
                          (uint32_t)c->module_count * ((uint32_t)c->calibration_ms + c->reading_ms) +
                          c->read_margin_ms;
            seq->t0_ms = seq->due_ms;   /* first sample instant */
        }
        break;
    case S_READ:
        a.kind = SEQ_ACTION_READ_MODULE;
        a.module = seq->next_module;
        a.discard = (c->mode == SEQ_MODE_COMMANDED) && seq->calibration_cycle;
        seq->next_module++;
        if (seq->next_module < c->module_count) {
            if (c->mode == SEQ_MODE_COMMANDED) {
                seq->due_ms = seq->t0_ms + (uint32_t)(seq->next_module + 1u) * slot_ms(seq) + c->read_margin_ms;
            }
            /* constant loop: all modules at the same sample instant */
        } else if (c->mode == SEQ_MODE_COMMANDED && seq->calibration_cycle) {
            seq->calibration_cycle = false;     /* calibration readings are not sent */
            seq->state = S_STROBE_HIGH;
            seq->due_ms = seq->due_ms + 1u;
        } else {
            seq->state = S_SEND;
        }
        break;
    case S_SEND:
        a.kind = SEQ_ACTION_SEND_PACKET;
        seq->cycles++;
        if (c->mode == SEQ_MODE_COMMANDED) {
            seq->state = S_STROBE_HIGH;
            seq->due_ms = seq->due_ms + 1u;   /* let the last module's TX pulse end */
        } else {
            seq->state = S_READ;
            seq->next_module = 0u;
            seq->t0_ms += c->sample_period_ms;
            if ((int32_t)(now_ms - seq->t0_ms) >= 0) {
                /* more than a period late: skip missed samples rather than burst */
                seq->t0_ms = now_ms + c->sample_period_ms;
            }
            seq->due_ms = seq->t0_ms;
        }
        break;
    default:
        break;
    }
    return a;
}
