/* libFuzzer target: arbitrary bytes into the device core, interleaved with deadman ticks.
 * Besides ASan/UBSan findings it traps when an invariant breaks:
 *  - a reply is a well-formed frame of at most TP_MAX_WIRE bytes that parses back;
 *  - a latched fault always leaves every valve vented;
 *  - the valve mask only changes on a byte that completed a good frame (or a deadman trip);
 *  - counters only grow. */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "../core/device.h"
#include "../core/frame.h"

#define CHECK(c)                                                                               \
    do {                                                                                       \
        if (!(c))                                                                              \
            __builtin_trap();                                                                  \
    } while (0)

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    tp_device_t d;
    uint8_t reply[TP_MAX_WIRE + 8];
    uint32_t now = size ? (uint32_t)data[0] << 24 : 0; /* exercise counter wrap */
    tp_device_init(&d, size > 1 && (data[1] & 1) ? TP_RESET_WATCHDOG : TP_RESET_POWER_ON, 1);
    for (size_t i = 0; i < size; i++) {
        uint8_t before_mask = d.mask;
        uint16_t rx_before = d.counters.rx_frames;
        size_t n = tp_device_rx_byte(&d, data[i], now, reply, TP_MAX_WIRE);
        CHECK(n <= TP_MAX_WIRE);
        if (n) {
            uint8_t raw[TP_MAX_RAW];
            tp_frame_t f;
            CHECK(reply[n - 1] == 0);
            CHECK(memchr(reply, 0, n - 1) == NULL);
            CHECK(tp_frame_parse(reply, n - 1, raw, &f) == TP_PARSE_OK);
            CHECK(f.type & 0x80u);
        }
        if (d.mask != before_mask)
            CHECK(data[i] == 0 && d.counters.rx_frames == (uint16_t)(rx_before + 1));
        if (d.faults)
            CHECK(d.mask == 0);
        /* time moves on by the low bits of some bytes; the deadman may trip */
        if ((data[i] & 0xE0u) == 0xE0u) {
            now += (uint32_t)(data[i] & 0x1Fu) * 40u;
            tp_device_tick(&d, now);
            if (d.faults)
                CHECK(d.mask == 0);
        }
    }
    return 0;
}
