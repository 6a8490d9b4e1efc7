/*
 * The board -> robot packet, both forms of spec/sonar_packet.md (the spec is
 * the authority; this is its C encoder and reference decoder).
 *   thesis:   ">" V ("," V)* CR LF                      V = 4 uppercase hex digits
 *   extended: ">" V ("," V)* ",#" SSSS "*" CC CR LF     SSSS = sequence, CC = XOR of
 *             the bytes between ">" and "*" (exclusive), as in NMEA 0183.
 * Values are millimetres; 0xFFFF = no reading.
 */
#ifndef PACKET_H
#define PACKET_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define PACKET_MAX_VALUES   16u
#define PACKET_MAX_BYTES    96u       /* longest frame a decoder accepts, ">" to LF */
#define PACKET_NO_READING   0xFFFFu

typedef enum { PACKET_FORM_THESIS = 0, PACKET_FORM_EXTENDED = 1 } PacketForm;

typedef struct {
    PacketForm form;
    uint8_t count;                        /* number of values */
    uint16_t values[PACKET_MAX_VALUES];   /* [mm], PACKET_NO_READING = none */
    uint16_t sequence;                    /* extended form only */
} PacketData;

/* Error reasons; the names (Packet_ErrorName) are the ones used in the spec and vectors. */
typedef enum {
    PACKET_OK = 0,
    PACKET_ERR_TRUNCATED,          /* frame ended before CR LF (stream end, or a new '>') */
    PACKET_ERR_OVERLONG,           /* no LF within PACKET_MAX_BYTES */
    PACKET_ERR_BAD_START,          /* single-frame decode: first byte is not '>' */
    PACKET_ERR_BAD_FRAME,          /* single-frame decode: '>' or LF inside the frame */
    PACKET_ERR_MISSING_CR,         /* LF not preceded by CR */
    PACKET_ERR_BAD_CHECKSUM_FIELD, /* '*' not followed by exactly two uppercase hex digits before CR */
    PACKET_ERR_BAD_CHECKSUM,       /* checksum does not match */
    PACKET_ERR_BAD_SEQUENCE,       /* extended: last field is not '#' + 4 uppercase hex digits */
    PACKET_ERR_BAD_VALUE,          /* a value field is not exactly 4 uppercase hex digits */
    PACKET_ERR_BAD_COUNT,          /* more than 16 values, or not the expected count */
    PACKET_ERR_COUNT_               /* number of reasons */
} PacketError;

const char *Packet_ErrorName(PacketError err);

/* XOR of the bytes, the NMEA 0183 checksum. */
uint8_t Packet_Checksum(const char *bytes, size_t len);

/* Encode; returns the frame length, or 0 if count is 0 or > 16 or cap too small.
 * No terminating NUL is written. */
size_t Packet_Encode(const PacketData *data, char *out, size_t cap);

/* Decode exactly one frame (">" through LF). expected_count 0 = any count 1..16. */
PacketError Packet_Decode(const char *frame, size_t len, uint8_t expected_count, PacketData *out);

/* ---- stream decoder: resynchronises on '>' and CR LF (spec section "Reading a stream") ---- */
typedef enum { PACKET_EVENT_NONE = 0, PACKET_EVENT_PACKET, PACKET_EVENT_ERROR } PacketEvent;

typedef struct {
    char frame[PACKET_MAX_BYTES];
    uint8_t len;
    bool in_frame;
    uint8_t expected_count;
    bool have_sequence;
    uint16_t last_sequence;
    uint32_t noise_bytes;             /* bytes outside any frame */
    uint32_t errors[PACKET_ERR_COUNT_];
    uint32_t packets;
    uint32_t lost;                    /* extended packets missing by sequence gaps */
    uint32_t duplicates;              /* same sequence as the previous packet */
    uint32_t sequence_resets;         /* a jump back (board restart): not counted as loss */
} PacketStream;

void PacketStream_Init(PacketStream *s, uint8_t expected_count);
PacketEvent PacketStream_Push(PacketStream *s, uint8_t byte, PacketData *out, PacketError *err);
/* End of stream: an open frame is reported as truncated. */
PacketEvent PacketStream_Finish(PacketStream *s, PacketError *err);

#endif
