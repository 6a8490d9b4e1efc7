/*
 * GPS fix -> local plane [m] against a saved origin (equirectangular
 * approximation on a sphere of radius 6371008.8 m, the IUGG mean radius):
 *   m_per_deg = 2 pi R / 360 = 111194.93 m
 *   x_east  = (lon - lon0) * m_per_deg * cos(lat0)
 *   y_north = (lat - lat0) * m_per_deg
 * Frame: x east, y north (ENU, as REP-103 uses for world-fixed frames). Good to
 * well under 1 % within a few km of the origin, far below GPS's ~5 m error.
 * (The thesis' listing used fixed 111132 / 78847 m per degree, i.e. one latitude.)
 */
#ifndef GPS_LOCAL_H
#define GPS_LOCAL_H

#include <stdbool.h>
#include <stdint.h>

#define GPS_METRES_PER_DEGREE 111194.93f

typedef struct {
    bool has_origin;
    int32_t lat0_e7;
    int32_t lon0_e7;
    float cos_lat0;
} GpsLocal;

/* cos of a latitude in 1e-7 deg, |lat| <= 90 deg (polynomial, no libm). */
float GpsLocal_CosLatitude(int32_t lat_e7);
void GpsLocal_Init(GpsLocal *g);
void GpsLocal_SaveOrigin(GpsLocal *g, int32_t lat_e7, int32_t lon_e7);
/* false (outputs untouched) until an origin is saved. */
bool GpsLocal_ToPlane(const GpsLocal *g, int32_t lat_e7, int32_t lon_e7, float *x_east_m, float *y_north_m);

#endif
