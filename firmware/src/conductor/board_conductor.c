#include "board_conductor.h"

#include "ez0.h"
#include "packet.h"

bool BoardConductor_Init(BoardConductor *bc, const BoardConfig *cfg, const BoardPorts *ports, uint32_t now_ms)
{
    *bc = (BoardConductor){0};
    bc->cfg = cfg;
    bc->ports = *ports;
    if (!Sequencer_Init(&bc->seq, &cfg->sequencer, now_ms) || cfg->sequencer.module_count > BOARD_SONAR_COUNT) {
        return false;
    }
    for (uint8_t i = 0u; i < BOARD_SONAR_COUNT; i++) {
        SonarFilter_Init(&bc->filter[i], cfg->average_len);
        bc->value_mm[i] = PACKET_NO_READING;
    }
    NmeaLine_Init(&bc->gps_line);
    GpsLocal_Init(&bc->gps_local);
    Accel_Init(&bc->accel);
    bc->accel_due_ms = now_ms;
    return true;
}

static void read_module(BoardConductor *bc, uint8_t k, bool discard)
{
    const AdcInput *in = &bc->cfg->sonar_input[k];
    uint16_t counts = 0u, mm = 0u, filtered = 0u;
    bc->value_mm[k] = PACKET_NO_READING;
    if (bc->ports.adc_read(bc->ports.ctx, in->adc, in->channel, &counts) != 0) {
        bc->counters.adc_errors++;
        return;
    }
    Ez0Status st = Ez0_CountsToMillimetres(counts, &bc->cfg->sonar_cal[k], &mm);
    if (st != EZ0_OK) {
        bc->counters.no_signal++;
        return;
    }
    if (discard) {
        return;
    }
    if (SonarFilter_Push(&bc->filter[k], mm, &filtered)) {
        bc->value_mm[k] = filtered;
    }
}

static void send_packet(BoardConductor *bc)
{
    PacketData d = {0};
    d.form = bc->cfg->packet_form;
    d.count = bc->cfg->sequencer.module_count;
    d.sequence = bc->sequence;
    for (uint8_t k = 0u; k < d.count; k++) {
        d.values[k] = bc->value_mm[k];
    }
    char frame[PACKET_MAX_BYTES];
    size_t n = Packet_Encode(&d, frame, sizeof frame);
    /* The sequence advances even when the link drops the packet, so the reader sees the loss. */
    bc->sequence++;
    if (n > 0u && bc->ports.robot_write(bc->ports.ctx, (const uint8_t *)frame, n)) {
        bc->counters.packets_sent++;
    } else {
        bc->counters.packets_dropped++;
    }
}

void BoardConductor_HandleNmea(BoardConductor *bc, const char *sentence, size_t len)
{
    NmeaFix fix;
    NmeaStatus st = Nmea_Parse(sentence, len, &fix);
    bc->counters.nmea_status[st]++;
    if (st != NMEA_OK) {
        return;           /* no fix, bad checksum, ...: the last position stays as it was */
    }
    bc->last_fix = fix;
    bc->has_fix = true;
    if (!bc->gps_local.has_origin) {
        GpsLocal_SaveOrigin(&bc->gps_local, fix.lat_e7, fix.lon_e7);
    }
    (void)GpsLocal_ToPlane(&bc->gps_local, fix.lat_e7, fix.lon_e7, &bc->gps_x_east_m, &bc->gps_y_north_m);
}

static void poll_gps(BoardConductor *bc)
{
    if (bc->ports.gps_read_byte == 0) return;
    /* bounded: at most one RX ring's worth per tick */
    for (int i = 0; i < 256; i++) {
        int c = bc->ports.gps_read_byte(bc->ports.ctx);
        if (c < 0) break;
        if (NmeaLine_Push(&bc->gps_line, (char)c)) {
            BoardConductor_HandleNmea(bc, bc->gps_line.buf, bc->gps_line.len);
        }
    }
}

static void poll_accel(BoardConductor *bc, uint32_t now_ms)
{
    const BoardConfig *c = bc->cfg;
    if (c->accel_period_ms == 0u || (int32_t)(now_ms - bc->accel_due_ms) < 0) return;
    bc->accel_due_ms = now_ms + c->accel_period_ms;
    uint16_t x, y;
    if (bc->ports.adc_read(bc->ports.ctx, c->accel_input[0].adc, c->accel_input[0].channel, &x) != 0 ||
        bc->ports.adc_read(bc->ports.ctx, c->accel_input[1].adc, c->accel_input[1].channel, &y) != 0) {
        bc->counters.adc_errors++;
        return;
    }
    Accel_Update(&bc->accel, &c->accel, x, y);
}

void BoardConductor_Run(BoardConductor *bc, uint32_t now_ms)
{
    /* bounded: a cycle has at most 3 + 2 * 16 actions */
    for (int i = 0; i < 40; i++) {
        SequencerAction a = Sequencer_Next(&bc->seq, now_ms);
        if (a.kind == SEQ_ACTION_NONE) break;
        switch (a.kind) {
        case SEQ_ACTION_POWER_ON:
            bc->ports.set_supplies(bc->ports.ctx, (uint8_t)((1u << bc->cfg->sequencer.module_count) - 1u));
            break;
        case SEQ_ACTION_STROBE_HIGH:
            bc->ports.set_strobe(bc->ports.ctx, STROBE_HIGH);
            break;
        case SEQ_ACTION_STROBE_LOW:
            bc->ports.set_strobe(bc->ports.ctx, STROBE_LOW);
            break;
        case SEQ_ACTION_RELEASE:
            bc->ports.set_strobe(bc->ports.ctx, STROBE_RELEASE);
            break;
        case SEQ_ACTION_READ_MODULE:
            read_module(bc, a.module, a.discard);
            break;
        case SEQ_ACTION_SEND_PACKET:
            send_packet(bc);
            break;
        default:
            break;
        }
    }
    poll_gps(bc);
    poll_accel(bc, now_ms);
}
