#include "packet.h"

static const char k_hex[16] = {'0','1','2','3','4','5','6','7','8','9','A','B','C','D','E','F'};

static const char *const k_error_names[PACKET_ERR_COUNT_] = {
    "ok", "truncated", "overlong", "bad_start", "bad_frame", "missing_cr",
    "bad_checksum_field", "bad_checksum", "bad_sequence", "bad_value", "bad_count",
};

const char *Packet_ErrorName(PacketError err)
{
    return (unsigned)err < (unsigned)PACKET_ERR_COUNT_ ? k_error_names[err] : "unknown";
}

uint8_t Packet_Checksum(const char *bytes, size_t len)
{
    uint8_t x = 0u;
    for (size_t i = 0u; i < len; i++) {
        x ^= (uint8_t)bytes[i];
    }
    return x;
}

/* Uppercase hex only: the encoder never emits lowercase, so lowercase is corruption. */
static int hex_value(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

static bool parse_hex(const char *p, size_t n, uint32_t *value)
{
    uint32_t v = 0u;
    for (size_t i = 0u; i < n; i++) {
        int d = hex_value(p[i]);
        if (d < 0) return false;
        v = (v << 4) | (uint32_t)d;
    }
    *value = v;
    return true;
}

static void put_hex16(char *out, uint16_t v)
{
    out[0] = k_hex[(v >> 12) & 0xFu];
    out[1] = k_hex[(v >> 8) & 0xFu];
    out[2] = k_hex[(v >> 4) & 0xFu];
    out[3] = k_hex[v & 0xFu];
}

size_t Packet_Encode(const PacketData *data, char *out, size_t cap)
{
    if (data->count == 0u || data->count > PACKET_MAX_VALUES) return 0u;
    size_t need = 1u + 5u * data->count - 1u + 2u;
    if (data->form == PACKET_FORM_EXTENDED) need += 9u;   /* ",#SSSS*CC" */
    if (cap < need) return 0u;
    size_t n = 0u;
    out[n++] = '>';
    for (uint8_t i = 0u; i < data->count; i++) {
        if (i > 0u) out[n++] = ',';
        put_hex16(&out[n], data->values[i]);
        n += 4u;
    }
    if (data->form == PACKET_FORM_EXTENDED) {
        out[n++] = ',';
        out[n++] = '#';
        put_hex16(&out[n], data->sequence);
        n += 4u;
        uint8_t cs = Packet_Checksum(&out[1], n - 1u);
        out[n++] = '*';
        out[n++] = k_hex[cs >> 4];
        out[n++] = k_hex[cs & 0xFu];
    }
    out[n++] = '\r';
    out[n++] = '\n';
    return n;
}

PacketError Packet_Decode(const char *frame, size_t len, uint8_t expected_count, PacketData *out)
{
    if (len == 0u || frame[len - 1u] != '\n') return PACKET_ERR_TRUNCATED;
    if (frame[0] != '>') return PACKET_ERR_BAD_START;
    for (size_t i = 1u; i + 1u < len; i++) {
        if (frame[i] == '>' || frame[i] == '\n') return PACKET_ERR_BAD_FRAME;
    }
    if (len < 2u || frame[len - 2u] != '\r') return PACKET_ERR_MISSING_CR;

    const char *body = &frame[1];
    size_t body_len = len - 3u;                  /* between '>' and CR */
    size_t fields_len = body_len;                /* the part holding comma-separated fields */
    PacketForm form = PACKET_FORM_THESIS;

    size_t star = body_len;
    for (size_t i = 0u; i < body_len; i++) {
        if (body[i] == '*') { star = i; break; }
    }
    if (star < body_len) {
        uint32_t cs;
        if (star + 3u != body_len || !parse_hex(&body[star + 1u], 2u, &cs)) {
            return PACKET_ERR_BAD_CHECKSUM_FIELD;
        }
        if (Packet_Checksum(body, star) != (uint8_t)cs) return PACKET_ERR_BAD_CHECKSUM;
        form = PACKET_FORM_EXTENDED;
        fields_len = star;
    }

    PacketData d = {0};
    d.form = form;
    if (form == PACKET_FORM_EXTENDED) {
        /* The sequence field is the last one: ",#SSSS" ends the field part. */
        uint32_t seq;
        if (fields_len < 6u || body[fields_len - 6u] != ',' || body[fields_len - 5u] != '#' ||
            !parse_hex(&body[fields_len - 4u], 4u, &seq)) {
            return PACKET_ERR_BAD_SEQUENCE;
        }
        d.sequence = (uint16_t)seq;
        fields_len -= 6u;
    }

    size_t start = 0u;
    uint8_t count = 0u;
    for (size_t i = 0u; i <= fields_len; i++) {
        if (i < fields_len && body[i] != ',') continue;
        if (count >= PACKET_MAX_VALUES) return PACKET_ERR_BAD_COUNT;
        uint32_t v;
        if (i - start != 4u || !parse_hex(&body[start], 4u, &v)) return PACKET_ERR_BAD_VALUE;
        d.values[count++] = (uint16_t)v;
        start = i + 1u;
    }
    if (expected_count != 0u && count != expected_count) return PACKET_ERR_BAD_COUNT;
    d.count = count;
    *out = d;
    return PACKET_OK;
}

void PacketStream_Init(PacketStream *s, uint8_t expected_count)
{
    *s = (PacketStream){0};
    s->expected_count = expected_count;
}

static void track_sequence(PacketStream *s, const PacketData *d)
{
    if (d->form != PACKET_FORM_EXTENDED) return;
    if (s->have_sequence) {
        uint16_t gap = (uint16_t)(d->sequence - s->last_sequence);
        if (gap == 0u) {
            s->duplicates++;
        } else if (gap > 32768u) {
            s->sequence_resets++;
        } else {
            s->lost += (uint32_t)gap - 1u;
        }
    }
    s->have_sequence = true;
    s->last_sequence = d->sequence;
}

PacketEvent PacketStream_Push(PacketStream *s, uint8_t byte, PacketData *out, PacketError *err)
{
    if (byte == (uint8_t)'>') {
        bool was_open = s->in_frame;
        s->in_frame = true;
        s->frame[0] = '>';
        s->len = 1u;
        if (was_open) {
            s->errors[PACKET_ERR_TRUNCATED]++;
            *err = PACKET_ERR_TRUNCATED;
            return PACKET_EVENT_ERROR;
        }
        return PACKET_EVENT_NONE;
    }
    if (!s->in_frame) {
        s->noise_bytes++;
        return PACKET_EVENT_NONE;
    }
    if (s->len >= PACKET_MAX_BYTES) {
        s->in_frame = false;
        s->len = 0u;
        s->errors[PACKET_ERR_OVERLONG]++;
        *err = PACKET_ERR_OVERLONG;
        return PACKET_EVENT_ERROR;
    }
    s->frame[s->len++] = (char)byte;
    if (byte != (uint8_t)'\n') return PACKET_EVENT_NONE;

    s->in_frame = false;
    PacketError e = Packet_Decode(s->frame, s->len, s->expected_count, out);
    s->len = 0u;
    if (e != PACKET_OK) {
        s->errors[e]++;
        *err = e;
        return PACKET_EVENT_ERROR;
    }
    s->packets++;
    track_sequence(s, out);
    return PACKET_EVENT_PACKET;
}

PacketEvent PacketStream_Finish(PacketStream *s, PacketError *err)
{
    if (!s->in_frame) return PACKET_EVENT_NONE;
    s->in_frame = false;
    s->len = 0u;
    s->errors[PACKET_ERR_TRUNCATED]++;
    *err = PACKET_ERR_TRUNCATED;
    return PACKET_EVENT_ERROR;
}
