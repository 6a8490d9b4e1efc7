#include "gps_local.h"

float GpsLocal_CosLatitude(int32_t lat_e7)
{
    /* Taylor series to x^12 on |x| <= pi/2 (latitudes only): the first omitted
     * term is (pi/2)^14 / 14! < 6e-9, below float resolution. libm's cosf would
     * add ~5 kB of general range reduction to a 16 kB image. */
    float x = (float)lat_e7 * (3.14159265358979f / 1.8e9f);
    float x2 = x * x;
    float c = 1.0f / 479001600.0f;                   /* 1/12! */
    c = c * x2 * -1.0f + 1.0f / 3628800.0f;          /* 1/10! */
    c = c * x2 * -1.0f + 1.0f / 40320.0f;
    c = c * x2 * -1.0f + 1.0f / 720.0f;
    c = c * x2 * -1.0f + 1.0f / 24.0f;
    c = c * x2 * -1.0f + 0.5f;
    c = c * x2 * -1.0f + 1.0f;
    return c;
}

void GpsLocal_Init(GpsLocal *g)
{
    *g = (GpsLocal){0};
}

void GpsLocal_SaveOrigin(GpsLocal *g, int32_t lat_e7, int32_t lon_e7)
{
    g->lat0_e7 = lat_e7;
    g->lon0_e7 = lon_e7;
    g->cos_lat0 = GpsLocal_CosLatitude(lat_e7);
    g->has_origin = true;
}

bool GpsLocal_ToPlane(const GpsLocal *g, int32_t lat_e7, int32_t lon_e7, float *x_east_m, float *y_north_m)
{
    if (!g->has_origin) return false;
    int64_t dlon = (int64_t)lon_e7 - g->lon0_e7;
    /* across the antimeridian take the short way round */
    if (dlon > 1800000000LL) dlon -= 3600000000LL;
    if (dlon < -1800000000LL) dlon += 3600000000LL;
    int64_t dlat = (int64_t)lat_e7 - g->lat0_e7;
    *x_east_m = (float)dlon * 1e-7f * GPS_METRES_PER_DEGREE * g->cos_lat0;
    *y_north_m = (float)dlat * 1e-7f * GPS_METRES_PER_DEGREE;
    return true;
}
