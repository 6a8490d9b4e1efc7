/* Ring sequencing against a simulated clock: the pure sequencer, then the whole
 * conductor on the stand-in registers (ADC data registers preset, UART0 drained
 * through its THRE service routine, packets decoded with the spec's decoder). */
#include "test_common.h"

#include <stdio.h>
#include <string.h>

#include "adc_hardware.h"
#include "board_conductor.h"
#include "board_pins.h"
#include "board_ports_lpc.h"
#include "lpc214x.h"
#include "packet.h"
#include "sequencer.h"
#include "uart_hardware.h"

typedef struct {
    uint32_t t;
    SequencerActionKind kind;
    uint8_t module;
    bool discard;
} Logged;

static size_t run_clock(Sequencer *s, uint32_t until_ms, Logged *log, size_t cap)
{
    size_t n = 0u;
    for (uint32_t t = 0u; t <= until_ms; t++) {
        for (;;) {
            SequencerAction a = Sequencer_Next(s, t);
            if (a.kind == SEQ_ACTION_NONE) break;
            if (n < cap) log[n] = (Logged){t, a.kind, a.module, a.discard};
            n++;
        }
    }
    return n;
}

static SequencerConfig board_timing(SequencerMode mode)
{
    SequencerConfig c = g_board_config_default.sequencer;
    c.mode = mode;
    return c;
}

static void commanded_loop_timeline(void **state)
{
    (void)state;
    Sequencer s;
    SequencerConfig c = board_timing(SEQ_MODE_COMMANDED);
    assert_true(Sequencer_Init(&s, &c, 0u));
    Logged log[64];
    size_t n = run_clock(&s, 1238u, log, 64u);
    /* Hand timeline (power-up 250, calibration 49, reading 49, margin 2, strobe 1):
     *   0 POWER_ON; 250 STROBE_HIGH; 251 STROBE_LOW;
     *   calibration cycle, slot 49 + 49 = 98: reads at 250 + 98 (k + 1) + 2 = 350, 448, 546, 644, 742,
     *   discarded, no packet; 743 STROBE_HIGH; 744 LOW;
     *   reads at 743 + 49 (k + 1) + 2 = 794, 843, 892, 941, 990; 990 SEND;
     *   991 STROBE_HIGH; 992 LOW; reads 1042, 1091, 1140, 1189, 1238; 1238 SEND (period 248 ms). */
    const Logged want[] = {
        {0, SEQ_ACTION_POWER_ON, 0, false},
        {250, SEQ_ACTION_STROBE_HIGH, 0, false}, {251, SEQ_ACTION_STROBE_LOW, 0, false},
        {350, SEQ_ACTION_READ_MODULE, 0, true}, {448, SEQ_ACTION_READ_MODULE, 1, true},
        {546, SEQ_ACTION_READ_MODULE, 2, true}, {644, SEQ_ACTION_READ_MODULE, 3, true},
        {742, SEQ_ACTION_READ_MODULE, 4, true},
        {743, SEQ_ACTION_STROBE_HIGH, 0, false}, {744, SEQ_ACTION_STROBE_LOW, 0, false},
        {794, SEQ_ACTION_READ_MODULE, 0, false}, {843, SEQ_ACTION_READ_MODULE, 1, false},
        {892, SEQ_ACTION_READ_MODULE, 2, false}, {941, SEQ_ACTION_READ_MODULE, 3, false},
        {990, SEQ_ACTION_READ_MODULE, 4, false}, {990, SEQ_ACTION_SEND_PACKET, 0, false},
        {991, SEQ_ACTION_STROBE_HIGH, 0, false}, {992, SEQ_ACTION_STROBE_LOW, 0, false},
        {1042, SEQ_ACTION_READ_MODULE, 0, false}, {1091, SEQ_ACTION_READ_MODULE, 1, false},
        {1140, SEQ_ACTION_READ_MODULE, 2, false}, {1189, SEQ_ACTION_READ_MODULE, 3, false},
        {1238, SEQ_ACTION_READ_MODULE, 4, false}, {1238, SEQ_ACTION_SEND_PACKET, 0, false},
    };
    assert_int_equal(n, sizeof want / sizeof want[0]);
    for (size_t i = 0u; i < n; i++) {
        if (log[i].t != want[i].t || log[i].kind != want[i].kind || log[i].module != want[i].module ||
            log[i].discard != want[i].discard) {
            fail_msg("action %zu: got t=%u kind=%d module=%u discard=%d, want t=%u kind=%d module=%u", i,
                     (unsigned)log[i].t, log[i].kind, log[i].module, log[i].discard, (unsigned)want[i].t,
                     want[i].kind, want[i].module);
        }
    }
}

static void constant_loop_timeline(void **state)
{
    (void)state;
    Sequencer s;
    SequencerConfig c = board_timing(SEQ_MODE_CONSTANT);
    assert_true(Sequencer_Init(&s, &c, 0u));
    Logged log[64];
    size_t n = run_clock(&s, 842u, log, 64u);
    /* 0 POWER_ON, 250 STROBE_HIGH, 251 RELEASE; first sample after one full ring with
     * calibration: 250 + 5 * 98 + 2 = 742; then every 50 ms: 792, 842. Each sample = 5 reads + SEND. */
    assert_int_equal(n, 3u + 3u * 6u);
    assert_int_equal(log[1].kind, SEQ_ACTION_STROBE_HIGH);
    assert_int_equal(log[1].t, 250u);
    assert_int_equal(log[2].kind, SEQ_ACTION_RELEASE);
    assert_int_equal(log[2].t, 251u);
    for (int k = 0; k < 3; k++) {
        for (int m = 0; m < 5; m++) {
            const Logged *l = &log[3 + 6 * k + m];
            assert_int_equal(l->kind, SEQ_ACTION_READ_MODULE);
            assert_int_equal(l->module, m);
            assert_int_equal(l->t, 742u + 50u * (uint32_t)k);
            assert_false(l->discard);
        }
        assert_int_equal(log[3 + 6 * k + 5].kind, SEQ_ACTION_SEND_PACKET);
    }
}

static void late_clock_skips_instead_of_bursting(void **state)
{
    (void)state;
    Sequencer s;
    SequencerConfig c = board_timing(SEQ_MODE_CONSTANT);
    Sequencer_Init(&s, &c, 0u);
    Logged log[64];
    run_clock(&s, 800u, log, 64u);
    /* the main loop stalls for 1 s: one catch-up sample, then back on a 50 ms grid */
    int sends = 0;
    for (;;) {
        SequencerAction a = Sequencer_Next(&s, 1800u);
        if (a.kind == SEQ_ACTION_NONE) break;
        if (a.kind == SEQ_ACTION_SEND_PACKET) sends++;
    }
    assert_int_equal(sends, 1);
    assert_int_equal(Sequencer_NextDueMs(&s), 1850u);
}

static void wraps_around_uint32_clock(void **state)
{
    (void)state;
    Sequencer s;
    SequencerConfig c = board_timing(SEQ_MODE_COMMANDED);
    uint32_t t0 = 0xFFFFFF00u;   /* 256 ms before the millisecond counter wraps */
    Sequencer_Init(&s, &c, t0);
    assert_int_equal(Sequencer_Next(&s, t0).kind, SEQ_ACTION_POWER_ON);
    assert_int_equal(Sequencer_Next(&s, t0 + 249u).kind, SEQ_ACTION_NONE);
    assert_int_equal(Sequencer_Next(&s, t0 + 250u).kind, SEQ_ACTION_STROBE_HIGH);   /* = 0xFA after wrap */
}

static void rejects_bad_config(void **state)
{
    (void)state;
    Sequencer s;
    SequencerConfig c = board_timing(SEQ_MODE_COMMANDED);
    c.module_count = 0u;
    assert_false(Sequencer_Init(&s, &c, 0u));
    c.module_count = 17u;
    assert_false(Sequencer_Init(&s, &c, 0u));
    c = board_timing(SEQ_MODE_CONSTANT);
    c.sample_period_ms = 0u;
    assert_false(Sequencer_Init(&s, &c, 0u));
}

/* ---- the conductor on the stand-in registers ---- */
static const char *s_gps_bytes;
static int gps_from_string(void *ctx)
{
    (void)ctx;
    return (s_gps_bytes && *s_gps_bytes) ? (unsigned char)*s_gps_bytes++ : -1;
}

static void conductor_streams_decodable_packets(void **state)
{
    (void)state;
    Lpc214xStandin_Reset();
    const BoardConfig *cfg = &g_board_config_default;
    GpioHardware_Init();
    AdcHardware_Init();
    UartHardware_Init(0u, cfg->robot_baud);
    /* sonars 1..4 (AD1.3, AD1.4, AD1.6, AD1.7) hold 100, 200, 300, 400 counts; sonar 5 (AD0.1)
     * never finishes a conversion. mm = counts * 3300 * 127 / 43000: 975, 1949, 2924, 3899 */
    AD1DR3 = ADDR_DONE | (100u << 6);
    AD1DR4 = ADDR_DONE | (200u << 6);
    AD1DR6 = ADDR_DONE | (300u << 6);
    AD1DR7 = ADDR_DONE | (400u << 6);
    AD0DR1 = 0u;
    BoardPorts ports = g_board_ports_lpc;
    ports.gps_read_byte = gps_from_string;
    s_gps_bytes = NULL;
    BoardConductor bc;
    assert_true(BoardConductor_Init(&bc, cfg, &ports, 0u));

    PacketStream ps;
    PacketStream_Init(&ps, 5u);
    PacketData got[8];
    size_t npk = 0u;
    U0LSR = UART_LSR_THRE;
    for (uint32_t t = 0u; t <= 1982u; t++) {
        U0THR = 0xFFFFFFFFu;
        BoardConductor_Run(&bc, t);
        if (t == 0u) {
            assert_int_equal(IO0DIR & PIN_SUPPLY_MASK, PIN_SUPPLY_MASK);   /* all supplies on */
        }
        if (t == 250u) assert_int_equal(IO1SET, PIN_STROBE);
        if (U0THR == 0xFFFFFFFFu) continue;
        /* a packet went out: its first byte is in THR, the rest comes one THRE interrupt at a time */
        for (;;) {
            PacketData d;
            PacketError e;
            if (PacketStream_Push(&ps, (uint8_t)U0THR, &d, &e) == PACKET_EVENT_PACKET && npk < 8u) got[npk++] = d;
            U0IIR = UART_IIR_THRE;
            if (UartHardware_TxPending(0u) == 0u) {
                /* the FIFO empties once more after the last byte: that THRE interrupt
                 * finds the ring empty, writes nothing and marks the transmitter idle */
                U0THR = 0xFFFFFFFFu;
                UartHardware_Service(0u);
                assert_int_equal(U0THR, 0xFFFFFFFFu);
                break;
            }
            UartHardware_Service(0u);
        }
    }
    /* packets at 990, 1238, 1486, 1734, 1982; the filter needs three readings, so the
     * first two carry "no reading" and the values appear from the third on */
    assert_int_equal(npk, 5u);
    assert_int_equal(ps.noise_bytes, 0u);
    for (size_t i = 0u; i < npk; i++) {
        assert_int_equal(got[i].form, PACKET_FORM_EXTENDED);
        assert_int_equal(got[i].sequence, i);
        assert_int_equal(got[i].values[4], PACKET_NO_READING);   /* ADC timeout, every cycle */
        const uint16_t want[4] = {975u, 1949u, 2924u, 3899u};
        for (int k = 0; k < 4; k++) assert_int_equal(got[i].values[k], i < 2u ? PACKET_NO_READING : want[k]);
    }
    /* 5 modules x (1 calibration + 5 normal cycles) reads of sonar 5 timed out: 6 */
    assert_int_equal(bc.counters.adc_errors, 6u);
    assert_int_equal(bc.counters.packets_sent, 5u);
}

static void conductor_gps_origin_and_fix_status(void **state)
{
    (void)state;
    Lpc214xStandin_Reset();
    BoardPorts ports = g_board_ports_lpc;
    ports.gps_read_byte = gps_from_string;
    BoardConductor bc;
    assert_true(BoardConductor_Init(&bc, &g_board_config_default, &ports, 0u));
    /* first fix = origin; then 4807.100 N: +0.062 min = +0.00103333 deg (10333e-7 after
     * rounding both) * 111194.93 = 114.90 m north; then a no-fix RMC and a corrupted GGA,
     * which must leave the position alone */
    s_gps_bytes = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n"
                  "$GPGGA,123520,4807.100,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n"
                  "$GPRMC,,V,,,,,,,,,,N*53\r\n"
                  "$GPGGA,123521,4817.100,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*4E\r\n";
    BoardConductor_Run(&bc, 0u);
    assert_true(bc.has_fix);
    assert_int_equal(bc.counters.nmea_status[NMEA_OK], 2u);
    assert_int_equal(bc.counters.nmea_status[NMEA_NO_FIX], 1u);
    assert_int_equal(bc.counters.nmea_status[NMEA_BAD_CHECKSUM], 1u);
    assert_near(bc.gps_y_north_m, 114.90, 0.05);
    assert_near(bc.gps_x_east_m, 0.0, 1e-3);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(commanded_loop_timeline),
        cmocka_unit_test(constant_loop_timeline),
        cmocka_unit_test(late_clock_skips_instead_of_bursting),
        cmocka_unit_test(wraps_around_uint32_clock),
        cmocka_unit_test(rejects_bad_config),
        cmocka_unit_test(conductor_streams_decodable_packets),
        cmocka_unit_test(conductor_gps_origin_and_fix_status),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
