#include "ring_buffer.h"

bool RingBuffer_Init(RingBuffer *ring, uint8_t *storage, uint16_t size)
{
    if (size < 2u || size > 32768u || (size & (uint16_t)(size - 1u)) != 0u) {
        return false;
    }
    ring->storage = storage;
    ring->mask = (uint16_t)(size - 1u);
    ring->head = 0u;
    ring->tail = 0u;
    return true;
}

bool RingBuffer_Put(RingBuffer *ring, uint8_t byte)
{
    uint16_t head = ring->head;
    uint16_t next = (uint16_t)((head + 1u) & ring->mask);
    if (next == ring->tail) {
        return false;
    }
    ring->storage[head] = byte;
    ring->head = next;
    return true;
}

bool RingBuffer_Get(RingBuffer *ring, uint8_t *byte)
{
    uint16_t tail = ring->tail;
    if (tail == ring->head) {
        return false;
    }
    *byte = ring->storage[tail];
    ring->tail = (uint16_t)((tail + 1u) & ring->mask);
    return true;
}

uint16_t RingBuffer_Count(const RingBuffer *ring)
{
    return (uint16_t)((ring->head - ring->tail) & ring->mask);
}

uint16_t RingBuffer_Free(const RingBuffer *ring)
{
    return (uint16_t)(ring->mask - RingBuffer_Count(ring));
}
