/* libFuzzer harness: NMEA parser and line assembler on arbitrary bytes (ASan + UBSan).
 * Besides memory safety it checks the parser's contract: NMEA_OK only with a
 * position inside +-90 / +-180 degrees. */
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>

#include "nmea.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    NmeaFix fix;
    if (Nmea_Parse((const char *)data, size, &fix) == NMEA_OK) {
        if (fix.lat_e7 > 900000000 || fix.lat_e7 < -900000000 ||
            fix.lon_e7 > 1800000000 || fix.lon_e7 < -1800000000) {
            abort();
        }
    }
    NmeaLine line;
    NmeaLine_Init(&line);
    for (size_t i = 0; i < size; i++) {
        if (NmeaLine_Push(&line, (char)data[i])) {
            if (line.len > NMEA_MAX_SENTENCE) abort();
            (void)Nmea_Parse(line.buf, line.len, &fix);
        }
    }
    return 0;
}
