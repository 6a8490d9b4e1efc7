/* NMEA parsing on reference sentences (the widely used examples from the NMEA 0183
 * documentation, gpsd's and SiRF's manuals; every checksum verified) and broken ones. */
#include "test_common.h"

#include <stdio.h>
#include <string.h>

#include "nmea.h"

static NmeaStatus parse(const char *s, NmeaFix *fix)
{
    return Nmea_Parse(s, strlen(s), fix);
}

/* "$" + body + "*" + checksum: for the constructed broken cases. */
static const char *with_checksum(const char *body)
{
    static char buf[128];
    uint8_t x = 0u;
    for (const char *p = body; *p; p++) x ^= (uint8_t)*p;
    snprintf(buf, sizeof buf, "$%s*%02X\r\n", body, x);
    return buf;
}

static void gga_reference_sentence(void **state)
{
    (void)state;
    NmeaFix f;
    assert_int_equal(parse("$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n", &f), NMEA_OK);
    assert_int_equal(f.kind, NMEA_KIND_GGA);
    /* 48 deg 07.038 min = 48 + 7.038/60 = 48.1173 deg */
    assert_int_equal(f.lat_e7, 481173000);
    /* 11 deg 31.000 min = 11 + 31/60 = 11.51666667 deg -> 115166667 (rounded) */
    assert_int_equal(f.lon_e7, 115166667);
    assert_true(f.has_time);
    assert_int_equal(f.time_ms, (12u * 3600u + 35u * 60u + 19u) * 1000u);
    assert_int_equal(f.quality, 1);
    assert_int_equal(f.satellites, 8);
    /* 53 deg 21.6802 N, 006 deg 30.3372 W; 09:27:50.000 */
    assert_int_equal(parse("$GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,*76", &f), NMEA_OK);
    assert_int_equal(f.lat_e7, 533613367);    /* 53 + 21.6802/60 = 53.36133667 */
    assert_int_equal(f.lon_e7, -65056200);    /* -(6 + 30.3372/60) = -6.505620 */
    assert_int_equal(f.time_ms, 34070000u);
}

static void rmc_reference_sentence_southern_hemisphere(void **state)
{
    (void)state;
    NmeaFix f;
    assert_int_equal(parse("$GPRMC,081836,A,3751.65,S,14507.36,E,000.0,360.0,130998,011.3,E*62", &f), NMEA_OK);
    assert_int_equal(f.kind, NMEA_KIND_RMC);
    assert_int_equal(f.lat_e7, -378608333);   /* -(37 + 51.65/60) = -37.86083333 */
    assert_int_equal(f.lon_e7, 1451226667);   /* 145 + 7.36/60 = 145.12266667 */
    assert_int_equal(f.time_ms, (8u * 3600u + 18u * 60u + 36u) * 1000u);
    /* NMEA 2.3 RMC with mode indicator A and empty magnetic variation */
    assert_int_equal(parse("$GPRMC,092750.000,A,5321.6802,N,00630.3372,W,0.02,31.66,280511,,,A*43", &f), NMEA_OK);
    assert_int_equal(f.lat_e7, 533613367);
}

static void gll_reference_sentence(void **state)
{
    (void)state;
    NmeaFix f;
    assert_int_equal(parse("$GPGLL,4916.45,N,12311.12,W,225444,A,*1D", &f), NMEA_OK);
    assert_int_equal(f.kind, NMEA_KIND_GLL);
    assert_int_equal(f.lat_e7, 492741667);    /* 49 + 16.45/60 = 49.27416667 */
    assert_int_equal(f.lon_e7, -1231853333);  /* -(123 + 11.12/60) = -123.18533333 */
    assert_int_equal(f.time_ms, 82484000u);
    /* the pre-2.0 GLL (no time, no status) cannot say whether it has a fix: truncated */
    assert_int_equal(parse("$GPGLL,3751.65,S,14507.36,E*77", &f), NMEA_TRUNCATED);
    /* GN talker (multi-constellation receivers) is accepted too */
    assert_int_equal(parse(with_checksum("GNGLL,4916.45,N,12311.12,W,225444,A,A"), &f), NMEA_OK);
}

static void bad_checksum_is_rejected_and_fix_untouched(void **state)
{
    (void)state;
    NmeaFix f;
    memset(&f, 0x5A, sizeof f);
    NmeaFix before = f;
    /* one digit of the latitude changed (4807 -> 4806), checksum kept */
    assert_int_equal(parse("$GPGGA,123519,4806.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47", &f), NMEA_BAD_CHECKSUM);
    assert_memory_equal(&f, &before, sizeof f);
    assert_int_equal(parse("$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*48", &f), NMEA_BAD_CHECKSUM);
    /* no checksum at all, or a malformed one */
    assert_int_equal(parse("$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,", &f), NMEA_NO_CHECKSUM);
    assert_int_equal(parse("$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*4", &f), NMEA_NO_CHECKSUM);
    assert_int_equal(parse("$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*4G", &f), NMEA_NO_CHECKSUM);
    /* lowercase checksum digits are allowed by NMEA */
    assert_int_equal(parse("$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6a", &f), NMEA_OK);
}

static void truncated_sentences(void **state)
{
    (void)state;
    NmeaFix f;
    /* cut mid-sentence (line noise ate the rest): no checksum */
    assert_int_equal(parse("$GPGGA,123519,4807.0", &f), NMEA_NO_CHECKSUM);
    /* fewer fields than the type needs, but a correct checksum */
    assert_int_equal(parse(with_checksum("GPRMC,123519,A,4807.038,N"), &f), NMEA_TRUNCATED);
    assert_int_equal(parse(with_checksum("GPGGA,123519,4807.038,N,01131.000,E,1"), &f), NMEA_TRUNCATED);
    assert_int_equal(parse("", &f), NMEA_BAD_FRAME);
    assert_int_equal(parse("$", &f), NMEA_NO_CHECKSUM);
    assert_int_equal(parse("GPGGA,123519*00", &f), NMEA_BAD_FRAME);
}

static void empty_fields_and_no_fix(void **state)
{
    (void)state;
    NmeaFix f;
    /* receivers without a fix send the structure with empty fields and status V / quality 0 */
    assert_int_equal(parse(with_checksum("GPRMC,,V,,,,,,,,,,N"), &f), NMEA_NO_FIX);
    assert_int_equal(parse(with_checksum("GPGGA,,,,,,0,00,99.99,,,,,,"), &f), NMEA_NO_FIX);
    assert_int_equal(parse(with_checksum("GPGLL,,,,,,V,N"), &f), NMEA_NO_FIX);
    /* a fix claimed with the position missing */
    assert_int_equal(parse(with_checksum("GPRMC,123519,A,,N,01131.000,E,022.4,084.4,230394,003.1,W"), &f), NMEA_EMPTY_FIELD);
    assert_int_equal(parse(with_checksum("GPGGA,123519,4807.038,N,01131.000,,1,08,0.9,545.4,M,46.9,M,,"), &f), NMEA_EMPTY_FIELD);
    assert_int_equal(parse(with_checksum("GPRMC,123519,,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W"), &f), NMEA_EMPTY_FIELD);
    /* status A but NMEA 2.3 mode N (not valid) */
    assert_int_equal(parse(with_checksum("GPRMC,123519,A,4807.038,N,01131.000,E,0,0,230394,,,N"), &f), NMEA_NO_FIX);
}

static void bad_fields(void **state)
{
    (void)state;
    NmeaFix f;
    /* minutes >= 60, latitude > 90, wrong hemisphere letter, degrees digits wrong, bad time */
    assert_int_equal(parse(with_checksum("GPGLL,4866.45,N,12311.12,W,225444,A"), &f), NMEA_BAD_FIELD);
    assert_int_equal(parse(with_checksum("GPGLL,9116.45,N,12311.12,W,225444,A"), &f), NMEA_BAD_FIELD);
    assert_int_equal(parse(with_checksum("GPGLL,4916.45,E,12311.12,W,225444,A"), &f), NMEA_BAD_FIELD);
    assert_int_equal(parse(with_checksum("GPGLL,916.45,N,12311.12,W,225444,A"), &f), NMEA_BAD_FIELD);
    assert_int_equal(parse(with_checksum("GPGLL,4916.4x,N,12311.12,W,225444,A"), &f), NMEA_BAD_FIELD);
    assert_int_equal(parse(with_checksum("GPGLL,4916.45,N,12311.12,W,255444,A"), &f), NMEA_BAD_FIELD);
    assert_int_equal(parse(with_checksum("GPGLL,4916.45,N,12311.12,W,225444,X"), &f), NMEA_BAD_FIELD);
    assert_int_equal(parse(with_checksum("GPGGA,123519,4807.038,N,01131.000,E,x,08,0.9,545.4,M,46.9,M,,"), &f), NMEA_BAD_FIELD);
    assert_int_equal(parse("$GPGSA,A,3,10,07,05,02,29,04,08,13,,,,,1.72,1.03,1.38*0A", &f), NMEA_UNSUPPORTED);
}

static void line_assembler_is_bounded(void **state)
{
    (void)state;
    NmeaLine line;
    NmeaLine_Init(&line);
    const char *in = "junk$GPGLL,4916.45,N,12311.12,W,225444,A,*1D\r\n";
    int complete = 0;
    for (const char *p = in; *p; p++) {
        if (NmeaLine_Push(&line, *p)) {
            complete++;
            NmeaFix f;
            assert_int_equal(Nmea_Parse(line.buf, line.len, &f), NMEA_OK);
        }
    }
    assert_int_equal(complete, 1);
    /* 300 bytes without a line end: dropped once, never written past the buffer */
    NmeaLine_Push(&line, '$');
    for (int i = 0; i < 300; i++) assert_false(NmeaLine_Push(&line, 'A'));
    assert_int_equal(line.overlong, 1u);
    assert_true(line.len <= NMEA_MAX_SENTENCE);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(gga_reference_sentence),
        cmocka_unit_test(rmc_reference_sentence_southern_hemisphere),
        cmocka_unit_test(gll_reference_sentence),
        cmocka_unit_test(bad_checksum_is_rejected_and_fix_untouched),
        cmocka_unit_test(truncated_sentences),
        cmocka_unit_test(empty_fields_and_no_fix),
        cmocka_unit_test(bad_fields),
        cmocka_unit_test(line_assembler_is_bounded),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
