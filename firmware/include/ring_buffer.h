/*
 * Single-producer single-consumer byte ring (one side in an ISR, the other in
 * the main loop). Capacity is a power of two; one slot is kept free, so a ring
 * of size N holds N-1 bytes. Indices are written by one side only, and 16-bit
 * stores are atomic on the ARM7, so no lock is needed.
 */
#ifndef RING_BUFFER_H
#define RING_BUFFER_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

typedef struct {
    uint8_t *storage;
    uint16_t mask;            /* size - 1, size a power of two */
    volatile uint16_t head;   /* written by the producer only */
    volatile uint16_t tail;   /* written by the consumer only */
} RingBuffer;

/* size must be a power of two in [2, 32768]; returns false otherwise. */
bool RingBuffer_Init(RingBuffer *ring, uint8_t *storage, uint16_t size);
bool RingBuffer_Put(RingBuffer *ring, uint8_t byte);       /* false when full */
bool RingBuffer_Get(RingBuffer *ring, uint8_t *byte);      /* false when empty */
uint16_t RingBuffer_Count(const RingBuffer *ring);
uint16_t RingBuffer_Free(const RingBuffer *ring);

#endif
