/* Pure calculators: EZ0 conversion, spike filter, ring buffer, accelerometer, GPS plane. */
#include "test_common.h"

#include "accel.h"
#include "ez0.h"
#include "gps_local.h"
#include "ring_buffer.h"
#include "sonar_filter.h"

static const Ez0Calibration k_cal = {3300u, 4300u, EZ0_Q16_ONE, 0};

static void ez0_counts_to_mm_hand_values(void **state)
{
    (void)state;
    uint16_t mm;
    /* 100 counts: 100*3.3/1024 = 0.32227 V; /(4.3/512) = 38.372 in = 974.65 mm -> 975 */
    assert_int_equal(Ez0_CountsToRawMillimetres(100u, 3300u, 4300u), 975u);
    assert_int_equal(Ez0_CountsToMillimetres(100u, &k_cal, &mm), EZ0_OK);
    assert_int_equal(mm, 975u);
    /* resolution: one count = 12.7 * 3300 / 4300 = 9.7465 mm; 1000 counts = 9746.5 -> 9747 raw */
    assert_int_equal(Ez0_CountsToRawMillimetres(1000u, 3300u, 4300u), 9747u);
    /* ratiometric (Vref = Vcc = 5 V): 0.5 in per count; 200 counts = 100 in = 2540 mm */
    assert_int_equal(Ez0_CountsToRawMillimetres(200u, 5000u, 5000u), 2540u);
    /* cap: 1000 counts = 9747 mm > 254 in -> 6452 */
    assert_int_equal(Ez0_CountsToMillimetres(1000u, &k_cal, &mm), EZ0_OK);
    assert_int_equal(mm, EZ0_CAP_MM);
    /* floor: 10 counts = 97 mm, a reading under 6 in (but >= 76 mm, so a real signal) -> 152 */
    assert_int_equal(Ez0_CountsToMillimetres(10u, &k_cal, &mm), EZ0_OK);
    assert_int_equal(mm, EZ0_FLOOR_MM);
    /* 7 counts = 68 mm < 152/2: no EZ0 outputs that -> no signal */
    assert_int_equal(Ez0_CountsToMillimetres(7u, &k_cal, &mm), EZ0_NO_SIGNAL);
    assert_int_equal(Ez0_CountsToMillimetres(0u, &k_cal, &mm), EZ0_NO_SIGNAL);
}

static void ez0_calibration_applies_scale_then_offset(void **state)
{
    (void)state;
    uint16_t mm;
    /* 100 counts = 975 mm raw; scale 1.1 (72090/65536 = 1.10000610) -> 1072.5 -> 1073 (round
     * half up of 1072.506); offset -20 -> 1053 */
    Ez0Calibration cal = {3300u, 4300u, 72090, -20};
    assert_int_equal(Ez0_CountsToMillimetres(100u, &cal, &mm), EZ0_OK);
    assert_int_equal(mm, 1053u);
    Ez0Calibration bad = {3300u, 0u, EZ0_Q16_ONE, 0};
    assert_int_equal(Ez0_CountsToMillimetres(100u, &bad, &mm), EZ0_BAD_CONFIG);
}

static void ez0_inches_to_counts_inverts_conversion(void **state)
{
    (void)state;
    /* 40 in at Vcc 4.3 V: 40*4.3/512 = 0.33594 V -> *1024/3.3 = 104.24 counts -> 104 */
    assert_int_equal(Ez0_InchesToCounts(40u, 3300u, 4300u), 104u);
    for (uint16_t in = 6u; in <= 254u; in++) {
        uint16_t mm;
        assert_int_equal(Ez0_CountsToMillimetres(Ez0_InchesToCounts(in, 3300u, 4300u), &k_cal, &mm), EZ0_OK);
        /* ADC rounding: within half a count, 4.87 mm, of in * 25.4 (plus the 1 mm integer rounding) */
        assert_near(mm, in * 25.4, 5.9);
    }
}

static void filter_median_rejects_single_spike(void **state)
{
    (void)state;
    assert_int_equal(SonarFilter_Median3(1, 2, 3), 2);
    assert_int_equal(SonarFilter_Median3(3, 1, 2), 2);
    assert_int_equal(SonarFilter_Median3(2, 3, 1), 2);
    assert_int_equal(SonarFilter_Median3(5, 5, 1), 5);
    SonarFilter f;
    SonarFilter_Init(&f, 1u);
    uint16_t out = 0u;
    assert_false(SonarFilter_Push(&f, 1000u, &out));
    assert_false(SonarFilter_Push(&f, 1000u, &out));
    assert_true(SonarFilter_Push(&f, 6452u, &out));    /* spike */
    assert_int_equal(out, 1000u);
    assert_true(SonarFilter_Push(&f, 1000u, &out));
    assert_int_equal(out, 1000u);
}

static void filter_averages_medians(void **state)
{
    (void)state;
    SonarFilter f;
    SonarFilter_Init(&f, 2u);
    uint16_t out = 0u;
    /* readings 1000,1000,1000 -> median 1000, mean{1000} = 1000 */
    SonarFilter_Push(&f, 1000u, &out);
    SonarFilter_Push(&f, 1000u, &out);
    assert_true(SonarFilter_Push(&f, 1000u, &out));
    assert_int_equal(out, 1000u);
    /* step to 2000: window 1000,1000,2000 -> median 1000; mean(1000,1000) = 1000 */
    assert_true(SonarFilter_Push(&f, 2000u, &out));
    assert_int_equal(out, 1000u);
    /* 1000,2000,2000 -> 2000; mean(1000, 2000) = 1500 */
    assert_true(SonarFilter_Push(&f, 2000u, &out));
    assert_int_equal(out, 1500u);
    /* 2000,2000,2000 -> 2000; mean(2000,2000) = 2000: fully in after 1 + average_len readings */
    assert_true(SonarFilter_Push(&f, 2000u, &out));
    assert_int_equal(out, 2000u);
    SonarFilter_Init(&f, 0u);
    assert_int_equal(f.average_len, 1u);
    SonarFilter_Init(&f, 200u);
    assert_int_equal(f.average_len, SONAR_FILTER_MAX_AVERAGE);
}

static void ring_buffer_fifo_and_capacity(void **state)
{
    (void)state;
    uint8_t storage[8];
    RingBuffer r;
    assert_false(RingBuffer_Init(&r, storage, 6u));
    assert_true(RingBuffer_Init(&r, storage, 8u));
    for (uint8_t i = 0u; i < 7u; i++) assert_true(RingBuffer_Put(&r, i));
    assert_false(RingBuffer_Put(&r, 99u));                /* holds size - 1 */
    assert_int_equal(RingBuffer_Count(&r), 7u);
    uint8_t b;
    for (uint8_t i = 0u; i < 7u; i++) { assert_true(RingBuffer_Get(&r, &b)); assert_int_equal(b, i); }
    assert_false(RingBuffer_Get(&r, &b));
    /* wrap-around */
    for (int k = 0; k < 20; k++) { assert_true(RingBuffer_Put(&r, (uint8_t)k)); assert_true(RingBuffer_Get(&r, &b)); assert_int_equal(b, k); }
}

static void accel_conversion_and_lowpass(void **state)
{
    (void)state;
    AccelConfig cfg = {3300u, 800u, {512u, 512u}, 2u};
    /* 760 counts: 248 counts * 3300 mV / 1024 = 799.2 mV / 800 mV/g = 0.99902 g = 9797.1 mm/s^2 */
    assert_int_equal(Accel_CountsToMmPerS2(760u, 512u, &cfg), 9797);
    assert_int_equal(Accel_CountsToMmPerS2(264u, 512u, &cfg), -9797);
    assert_int_equal(Accel_CountsToMmPerS2(512u, 512u, &cfg), 0);
    AccelState st;
    Accel_Init(&st);
    Accel_Update(&st, &cfg, 512u, 512u);                 /* primes at 0 */
    Accel_Update(&st, &cfg, 760u, 264u);                 /* 0 + (9797 - 0)/4 = 2449 (trunc) */
    assert_int_equal(st.filtered_mm_s2[0], 2449);
    assert_int_equal(st.filtered_mm_s2[1], -2449);
    Accel_Update(&st, &cfg, 760u, 264u);                 /* 2449 + (9797-2449)/4 = 2449 + 1837 */
    assert_int_equal(st.filtered_mm_s2[0], 4286);
    uint16_t rest[4] = {510u, 511u, 513u, 514u};
    assert_int_equal(Accel_ZeroFromSamples(rest, 4u), 512u);
}

static void gps_local_plane_hand_values(void **state)
{
    (void)state;
    GpsLocal g;
    GpsLocal_Init(&g);
    float x = 1.0f, y = 1.0f;
    assert_false(GpsLocal_ToPlane(&g, 0, 0, &x, &y));
    GpsLocal_SaveOrigin(&g, 450000000, 260000000);      /* 45 N, 26 E */
    /* +0.001 deg latitude: 0.001 * 111194.93 = 111.195 m north */
    assert_true(GpsLocal_ToPlane(&g, 450010000, 260000000, &x, &y));
    assert_near(x, 0.0, 1e-4);
    assert_near(y, 111.195, 0.01);
    /* +0.001 deg longitude: 111.195 * cos(45 deg) = 78.626 m east */
    assert_true(GpsLocal_ToPlane(&g, 450000000, 260010000, &x, &y));
    assert_near(x, 78.626, 0.01);
    assert_near(y, 0.0, 1e-4);
    /* across the antimeridian: origin 179.9995 E, point 179.9995 W = +0.001 deg east */
    GpsLocal_SaveOrigin(&g, 0, 1799995000);
    assert_true(GpsLocal_ToPlane(&g, 0, -1799995000, &x, &y));
    assert_near(x, 111.195, 0.01);
}

static void gps_cos_polynomial_matches_libm(void **state)
{
    (void)state;
    for (int32_t lat = -900000000; lat <= 900000000; lat += 1000000) {
        double ref = cos((double)lat * 1e-7 * 3.14159265358979323846 / 180.0);
        assert_near(GpsLocal_CosLatitude(lat), ref, 1e-6);
    }
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(ez0_counts_to_mm_hand_values),
        cmocka_unit_test(ez0_calibration_applies_scale_then_offset),
        cmocka_unit_test(ez0_inches_to_counts_inverts_conversion),
        cmocka_unit_test(filter_median_rejects_single_spike),
        cmocka_unit_test(filter_averages_medians),
        cmocka_unit_test(ring_buffer_fifo_and_capacity),
        cmocka_unit_test(accel_conversion_and_lowpass),
        cmocka_unit_test(gps_local_plane_hand_values),
        cmocka_unit_test(gps_cos_polynomial_matches_libm),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
