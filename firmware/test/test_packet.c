/* The C encoder and decoders against spec/packet_vectors.json (via the generated header). */
#include "test_common.h"

#include <stdio.h>
#include <string.h>

#include "packet.h"
#include "packet_vectors.h"

#define N(a) (sizeof(a) / sizeof((a)[0]))

static void frame_vectors_decode_as_specified(void **state)
{
    (void)state;
    for (size_t i = 0u; i < N(k_packet_vectors); i++) {
        const PacketVector *v = &k_packet_vectors[i];
        PacketData d;
        memset(&d, 0xA5, sizeof d);
        PacketError e = Packet_Decode(v->bytes, v->len, VEC_VALUE_COUNT, &d);
        if (strcmp(Packet_ErrorName(e), v->error) != 0) {
            fail_msg("vector %s: got %s, spec says %s", v->name, Packet_ErrorName(e), v->error);
        }
        if (v->valid) {
            assert_int_equal(d.form, v->extended ? PACKET_FORM_EXTENDED : PACKET_FORM_THESIS);
            assert_int_equal(d.count, v->count);
            for (uint8_t k = 0u; k < v->count; k++) assert_int_equal(d.values[k], v->values[k]);
            if (v->extended) assert_int_equal(d.sequence, v->sequence);
        }
    }
}

static void encoder_reproduces_valid_vectors(void **state)
{
    (void)state;
    int checked = 0;
    for (size_t i = 0u; i < N(k_packet_vectors); i++) {
        const PacketVector *v = &k_packet_vectors[i];
        if (!v->valid) continue;
        PacketData d = {0};
        d.form = v->extended ? PACKET_FORM_EXTENDED : PACKET_FORM_THESIS;
        d.count = v->count;
        d.sequence = v->sequence;
        memcpy(d.values, v->values, sizeof d.values);
        char out[PACKET_MAX_BYTES];
        size_t n = Packet_Encode(&d, out, sizeof out);
        assert_int_equal(n, v->len);
        assert_memory_equal(out, v->bytes, n);
        checked++;
    }
    assert_int_equal(checked, 5);
}

static void encoder_rejects_bad_requests(void **state)
{
    (void)state;
    PacketData d = {0};
    char out[PACKET_MAX_BYTES];
    d.count = 0u;
    assert_int_equal(Packet_Encode(&d, out, sizeof out), 0u);
    d.count = 17u;
    assert_int_equal(Packet_Encode(&d, out, sizeof out), 0u);
    d.count = 5u;
    d.form = PACKET_FORM_EXTENDED;
    assert_int_equal(Packet_Encode(&d, out, 35u), 0u);    /* needs 36 */
    assert_int_equal(Packet_Encode(&d, out, 36u), 36u);
}

static void stream_vectors_decode_as_specified(void **state)
{
    (void)state;
    for (size_t i = 0u; i < N(k_stream_vectors); i++) {
        const StreamVector *v = &k_stream_vectors[i];
        PacketStream s;
        PacketStream_Init(&s, VEC_VALUE_COUNT);
        size_t got = 0u;
        for (size_t b = 0u; b < v->len; b++) {
            PacketData d;
            PacketError e;
            if (PacketStream_Push(&s, (uint8_t)v->bytes[b], &d, &e) == PACKET_EVENT_PACKET) {
                if (got >= v->npackets) fail_msg("stream %s: more packets than expected", v->name);
                assert_int_equal(d.form, v->extended[got] ? PACKET_FORM_EXTENDED : PACKET_FORM_THESIS);
                for (uint8_t k = 0u; k < VEC_VALUE_COUNT; k++) assert_int_equal(d.values[k], v->values[got][k]);
                if (v->extended[got]) assert_int_equal(d.sequence, v->sequence[got]);
                got++;
            }
        }
        PacketError e;
        (void)PacketStream_Finish(&s, &e);
        if (got != v->npackets) fail_msg("stream %s: %zu packets, expected %zu", v->name, got, v->npackets);
        for (int r = 1; r < PACKET_ERR_COUNT_; r++) {
            if (s.errors[r] != v->errors[r]) {
                fail_msg("stream %s: %s = %u, expected %u", v->name, Packet_ErrorName((PacketError)r),
                         (unsigned)s.errors[r], (unsigned)v->errors[r]);
            }
        }
        assert_int_equal(s.noise_bytes, v->noise);
        assert_int_equal(s.lost, v->lost);
        assert_int_equal(s.duplicates, v->duplicates);
        assert_int_equal(s.sequence_resets, v->resets);
    }
}

static void every_single_byte_corruption_is_caught_in_extended_form(void **state)
{
    (void)state;
    /* Property behind the checksum: changing any one byte of an extended packet to any
     * other value never yields a valid packet with different values or sequence. */
    PacketData d = {PACKET_FORM_EXTENDED, 5u, {152u, 975u, 1000u, 6452u, 0xFFFFu}, 0x2Au};
    char good[PACKET_MAX_BYTES], bad[PACKET_MAX_BYTES];
    size_t n = Packet_Encode(&d, good, sizeof good);
    for (size_t i = 0u; i < n; i++) {
        for (int c = 0; c < 256; c++) {
            if ((char)c == good[i]) continue;
            memcpy(bad, good, n);
            bad[i] = (char)c;
            PacketData out;
            assert_int_not_equal(Packet_Decode(bad, n, 5u, &out), PACKET_OK);
        }
    }
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(frame_vectors_decode_as_specified),
        cmocka_unit_test(encoder_reproduces_valid_vectors),
        cmocka_unit_test(encoder_rejects_bad_requests),
        cmocka_unit_test(stream_vectors_decode_as_specified),
        cmocka_unit_test(every_single_byte_corruption_is_caught_in_extended_form),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
