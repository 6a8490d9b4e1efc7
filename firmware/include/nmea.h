/*
 * NMEA 0183 GLL / RMC / GGA parsing (any talker: GP, GN, GL, ...), field by
 * field: the sentence is split at commas up to '*', each field is checked for
 * syntax and range; nothing is read at a fixed offset and nothing is written
 * outside the caller's struct. The checksum is mandatory and verified.
 * Positions are integers in 1e-7 degree (no floating point in the parser).
 */
#ifndef NMEA_H
#define NMEA_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define NMEA_MAX_SENTENCE 82u   /* NMEA 0183: at most 82 chars including '$' and CR LF */

typedef enum { NMEA_KIND_GLL = 1, NMEA_KIND_RMC = 2, NMEA_KIND_GGA = 3 } NmeaKind;

typedef enum {
    NMEA_OK = 0,          /* valid sentence with a valid fix: fix fields set */
    NMEA_NO_FIX,          /* valid sentence, receiver says no fix (status V / quality 0 / mode N) */
    NMEA_BAD_CHECKSUM,    /* checksum present and wrong */
    NMEA_NO_CHECKSUM,     /* no "*hh" before the end */
    NMEA_BAD_FRAME,       /* does not start with '$', or bad characters */
    NMEA_UNSUPPORTED,     /* a sentence type other than GLL/RMC/GGA */
    NMEA_TRUNCATED,       /* fewer fields than the sentence type requires */
    NMEA_EMPTY_FIELD,     /* a field the fix needs is empty */
    NMEA_BAD_FIELD,       /* a field has bad syntax or is out of range */
    NMEA_STATUS_COUNT_
} NmeaStatus;

typedef struct {
    NmeaKind kind;
    int32_t lat_e7;          /* [1e-7 deg], north positive */
    int32_t lon_e7;          /* [1e-7 deg], east positive */
    bool has_time;
    uint32_t time_ms;        /* UTC time of day [ms] */
    uint8_t quality;         /* GGA fix quality (1 GPS, 2 DGPS, ...); 1 for GLL/RMC with a fix */
    uint8_t satellites;      /* GGA only, else 0 */
} NmeaFix;

const char *Nmea_StatusName(NmeaStatus status);

/* Parse one sentence: s[0] = '$', optionally ending in CR and/or LF.
 * *fix is written only when the result is NMEA_OK. */
NmeaStatus Nmea_Parse(const char *s, size_t len, NmeaFix *fix);

/* Line assembler for bytes from the GPS UART: collects '$'..CR/LF into a bounded
 * buffer. Overlong lines are dropped (counted) and never overflow the buffer. */
typedef struct {
    char buf[NMEA_MAX_SENTENCE + 2u];
    uint8_t len;
    bool in_sentence;
    uint32_t overlong;
} NmeaLine;

void NmeaLine_Init(NmeaLine *line);
/* Returns true when a sentence is complete: it is line->buf[0..line->len). */
bool NmeaLine_Push(NmeaLine *line, char c);

#endif
