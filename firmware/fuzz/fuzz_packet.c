/* libFuzzer harness: packet frame decoder and stream decoder on arbitrary bytes.
 * Checks the contract too: a frame that decodes re-encodes to exactly the same
 * bytes (the grammar has one spelling per packet), and the stream decoder never
 * returns more packets than there are LFs. */
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "packet.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    PacketData d;
    if (Packet_Decode((const char *)data, size, 0u, &d) == PACKET_OK) {
        char out[PACKET_MAX_BYTES + 8];
        size_t n = Packet_Encode(&d, out, sizeof out);
        if (n != size || memcmp(out, data, size) != 0) abort();
    }
    PacketStream s;
    PacketStream_Init(&s, 5u);
    size_t lf = 0, packets = 0;
    for (size_t i = 0; i < size; i++) {
        PacketError e;
        if (data[i] == '\n') lf++;
        if (PacketStream_Push(&s, data[i], &d, &e) == PACKET_EVENT_PACKET) {
            packets++;
            if (d.count != 5u) abort();
        }
    }
    if (packets > lf) abort();
    return 0;
}
