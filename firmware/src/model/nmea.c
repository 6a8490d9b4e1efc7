#include "nmea.h"

#define NMEA_MAX_FIELDS 24u

typedef struct {
    const char *p;
    uint8_t n;
} Field;

static const char *const k_status_names[NMEA_STATUS_COUNT_] = {
    "ok", "no_fix", "bad_checksum", "no_checksum", "bad_frame",
    "unsupported", "truncated", "empty_field", "bad_field",
};

const char *Nmea_StatusName(NmeaStatus status)
{
    return (unsigned)status < (unsigned)NMEA_STATUS_COUNT_ ? k_status_names[status] : "unknown";
}

static int hex_digit(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    return -1;
}

static bool is_digit(char c) { return c >= '0' && c <= '9'; }

/* Fixed-count decimal digits -> value. */
static bool digits(const char *p, uint8_t n, uint32_t *out)
{
    uint32_t v = 0u;
    for (uint8_t i = 0u; i < n; i++) {
        if (!is_digit(p[i])) return false;
        v = v * 10u + (uint32_t)(p[i] - '0');
    }
    *out = v;
    return true;
}

/* Fraction digits after '.' scaled to `scale_digits` decimals (extra digits truncated). */
static bool fraction(const char *p, uint8_t n, uint8_t scale_digits, uint32_t *out)
{
    uint32_t v = 0u;
    for (uint8_t i = 0u; i < scale_digits; i++) {
        uint32_t d = 0u;
        if (i < n) {
            if (!is_digit(p[i])) return false;
            d = (uint32_t)(p[i] - '0');
        }
        v = v * 10u + d;
    }
    for (uint8_t i = scale_digits; i < n; i++) {
        if (!is_digit(p[i])) return false;
    }
    *out = v;
    return true;
}

/* "ddmm.mmmm" (deg_digits = 2) or "dddmm.mmmm" (3) + hemisphere -> 1e-7 deg. */
static NmeaStatus parse_angle(Field value, Field hemi, uint8_t deg_digits, char pos, char neg,
                              int32_t *out_e7)
{
    if (value.n == 0u || hemi.n == 0u) return NMEA_EMPTY_FIELD;
    uint8_t int_len = 0u;
    while (int_len < value.n && value.p[int_len] != '.') int_len++;
    if (int_len != deg_digits + 2u) return NMEA_BAD_FIELD;
    uint32_t deg, min_int, min_frac = 0u;
    if (!digits(value.p, deg_digits, &deg) || !digits(&value.p[deg_digits], 2u, &min_int)) {
        return NMEA_BAD_FIELD;
    }
    if (int_len < value.n) {
        uint8_t frac_len = (uint8_t)(value.n - int_len - 1u);
        if (!fraction(&value.p[int_len + 1u], frac_len, 7u, &min_frac)) return NMEA_BAD_FIELD;
    }
    uint32_t limit = deg_digits == 2u ? 90u : 180u;
    if (min_int >= 60u || deg > limit) return NMEA_BAD_FIELD;
    /* minutes in 1e-7 min (< 6e8) -> 1e-7 deg by /60, rounded */
    uint32_t min_e7 = min_int * 10000000u + min_frac;
    uint32_t e7 = deg * 10000000u + (min_e7 + 30u) / 60u;
    if (e7 > limit * 10000000u) return NMEA_BAD_FIELD;
    if (hemi.n != 1u || (hemi.p[0] != pos && hemi.p[0] != neg)) return NMEA_BAD_FIELD;
    *out_e7 = hemi.p[0] == neg ? -(int32_t)e7 : (int32_t)e7;
    return NMEA_OK;
}

/* "hhmmss" or "hhmmss.sss" -> ms of day. Empty -> has_time false. */
static NmeaStatus parse_time(Field f, bool *has, uint32_t *ms)
{
    *has = false;
    if (f.n == 0u) return NMEA_OK;
    uint32_t hh, mm, ss, frac = 0u;
    if (f.n < 6u || !digits(f.p, 2u, &hh) || !digits(&f.p[2], 2u, &mm) || !digits(&f.p[4], 2u, &ss)) {
        return NMEA_BAD_FIELD;
    }
    if (f.n > 6u) {
        if (f.p[6] != '.' || !fraction(&f.p[7], (uint8_t)(f.n - 7u), 3u, &frac)) return NMEA_BAD_FIELD;
    }
    if (hh > 23u || mm > 59u || ss > 60u) return NMEA_BAD_FIELD;   /* 60: leap second */
    *ms = ((hh * 60u + mm) * 60u + ss) * 1000u + frac;
    *has = true;
    return NMEA_OK;
}

static bool field_is(Field f, char c) { return f.n == 1u && f.p[0] == c; }

NmeaStatus Nmea_Parse(const char *s, size_t len, NmeaFix *fix)
{
    while (len > 0u && (s[len - 1u] == '\n' || s[len - 1u] == '\r')) len--;
    if (len < 1u || s[0] != '$') return NMEA_BAD_FRAME;
    if (len > NMEA_MAX_SENTENCE) return NMEA_BAD_FRAME;

    /* Find '*' and verify the checksum: XOR of the bytes between '$' and '*'. */
    size_t star = len;
    uint8_t sum = 0u;
    for (size_t i = 1u; i < len; i++) {
        char c = s[i];
        if (c == '*') { star = i; break; }
        if ((unsigned char)c < 0x20u || (unsigned char)c > 0x7Eu || c == '$') return NMEA_BAD_FRAME;
        sum ^= (uint8_t)c;
    }
    if (star == len || star + 3u != len) return NMEA_NO_CHECKSUM;
    int hi = hex_digit(s[star + 1u]), lo = hex_digit(s[star + 2u]);
    if (hi < 0 || lo < 0) return NMEA_NO_CHECKSUM;
    if ((uint8_t)((hi << 4) | lo) != sum) return NMEA_BAD_CHECKSUM;

    /* Split the part between '$' and '*' into fields. */
    Field fields[NMEA_MAX_FIELDS];
    uint8_t nf = 0u;
    size_t start = 1u;
    for (size_t i = 1u; i <= star; i++) {
        if (i < star && s[i] != ',') continue;
        if (nf >= NMEA_MAX_FIELDS || i - start > 255u) return NMEA_BAD_FRAME;
        fields[nf].p = &s[start];
        fields[nf].n = (uint8_t)(i - start);
        nf++;
        start = i + 1u;
    }
    Field addr = fields[0];
    if (addr.n != 5u) return NMEA_UNSUPPORTED;
    const char *t = &addr.p[2];
    NmeaKind kind;
    uint8_t need;
    if (t[0] == 'G' && t[1] == 'L' && t[2] == 'L') { kind = NMEA_KIND_GLL; need = 7u; }
    else if (t[0] == 'R' && t[1] == 'M' && t[2] == 'C') { kind = NMEA_KIND_RMC; need = 12u; }
    else if (t[0] == 'G' && t[1] == 'G' && t[2] == 'A') { kind = NMEA_KIND_GGA; need = 15u; }
    else return NMEA_UNSUPPORTED;
    if (nf < need) return NMEA_TRUNCATED;

    NmeaFix f = {0};
    f.kind = kind;
    Field lat, ns, lon, ew, time;
    NmeaStatus st;
    if (kind == NMEA_KIND_GLL) {
        /* GLL,lat,N,lon,E,hhmmss.ss,A[,mode] */
        lat = fields[1]; ns = fields[2]; lon = fields[3]; ew = fields[4]; time = fields[5];
        Field status = fields[6];
        if (status.n == 0u) return NMEA_EMPTY_FIELD;
        if (field_is(status, 'V')) return NMEA_NO_FIX;
        if (!field_is(status, 'A')) return NMEA_BAD_FIELD;
        if (nf > 7u && field_is(fields[7], 'N')) return NMEA_NO_FIX;
        f.quality = 1u;
    } else if (kind == NMEA_KIND_RMC) {
        /* RMC,time,A,lat,N,lon,E,speed,course,date,magvar,E[,mode] */
        time = fields[1]; lat = fields[3]; ns = fields[4]; lon = fields[5]; ew = fields[6];
        Field status = fields[2];
        if (status.n == 0u) return NMEA_EMPTY_FIELD;
        if (field_is(status, 'V')) return NMEA_NO_FIX;
        if (!field_is(status, 'A')) return NMEA_BAD_FIELD;
        if (nf > 12u && field_is(fields[12], 'N')) return NMEA_NO_FIX;
        f.quality = 1u;
    } else {
        /* GGA,time,lat,N,lon,E,quality,sats,hdop,alt,M,geoid,M,age,station */
        time = fields[1]; lat = fields[2]; ns = fields[3]; lon = fields[4]; ew = fields[5];
        Field q = fields[6];
        uint32_t quality, sats = 0u;
        if (q.n == 0u) return NMEA_EMPTY_FIELD;
        if (q.n != 1u || !digits(q.p, 1u, &quality)) return NMEA_BAD_FIELD;
        if (quality == 0u) return NMEA_NO_FIX;
        if (fields[7].n > 0u && (fields[7].n > 2u || !digits(fields[7].p, fields[7].n, &sats))) {
            return NMEA_BAD_FIELD;
        }
        f.quality = (uint8_t)quality;
        f.satellites = (uint8_t)sats;
    }
    st = parse_angle(lat, ns, 2u, 'N', 'S', &f.lat_e7);
    if (st != NMEA_OK) return st;
    st = parse_angle(lon, ew, 3u, 'E', 'W', &f.lon_e7);
    if (st != NMEA_OK) return st;
    st = parse_time(time, &f.has_time, &f.time_ms);
    if (st != NMEA_OK) return st;
    *fix = f;
    return NMEA_OK;
}

void NmeaLine_Init(NmeaLine *line)
{
    *line = (NmeaLine){0};
}

bool NmeaLine_Push(NmeaLine *line, char c)
{
    if (c == '$') {
        line->in_sentence = true;
        line->buf[0] = '$';
        line->len = 1u;
        return false;
    }
    if (!line->in_sentence) return false;
    if (c == '\r' || c == '\n') {
        line->in_sentence = false;
        return line->len > 1u;
    }
    if (line->len >= NMEA_MAX_SENTENCE) {   /* would exceed 82 chars: drop the line */
        line->in_sentence = false;
        line->len = 0u;
        line->overlong++;
        return false;
    }
    line->buf[line->len++] = c;
    return false;
}
