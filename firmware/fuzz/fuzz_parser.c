/* libFuzzer target: arbitrary bytes into the device core, interleaved with deadman ticks.
 * Besides ASan/UBSan findings it traps when an invariant breaks:
 *  - replies come out as well-formed frames of at most TP_MAX_WIRE bytes that parse back;
 *  - every good frame gets exactly one reply (replies are held, never dropped);
 *  - a byte is refused only while the reply queue is full, and taken once it drained;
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

/* Takes every queued reply byte and checks each frame; returns how many frames came out. */
static unsigned drain(tp_device_t *d)
{
    static uint8_t out[TP_TX_QUEUE];
    size_t n = tp_device_tx_take(d, out, sizeof out);
    CHECK(tp_device_tx_pending(d) == 0);
    unsigned frames = 0;
    size_t start = 0;
    for (size_t i = 0; i < n; i++) {
        if (out[i] != 0)
            continue;
        uint8_t raw[TP_MAX_RAW];
        tp_frame_t f;
        CHECK(i + 1 - start <= TP_MAX_WIRE);
        CHECK(tp_frame_parse(out + start, i - start, raw, &f) == TP_PARSE_OK);
        CHECK(f.type & 0x80u);
        frames++;
        start = i + 1;
    }
    CHECK(start == n); /* whole frames only */
    return frames;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    tp_device_t d;
    uint32_t now = size ? (uint32_t)data[0] << 24 : 0; /* exercise counter wrap */
    /* a lazy host reads replies only when the device refuses a byte */
    uint8_t lazy = size > 1 && (data[1] & 2);
    unsigned replies = 0;
    tp_device_init(&d, size > 1 && (data[1] & 1) ? TP_RESET_WATCHDOG : TP_RESET_POWER_ON, 1);
    for (size_t i = 0; i < size; i++) {
        uint8_t before_mask = d.mask;
        tp_counters_t before = d.counters;
        tp_feed_t r = tp_device_feed(&d, data[i], now);
        if (r == TP_FEED_BUSY) {
            CHECK(!tp_device_ready(&d));
            CHECK(d.mask == before_mask && d.counters.rx_frames == before.rx_frames);
            replies += drain(&d);
            r = tp_device_feed(&d, data[i], now);
            CHECK(r != TP_FEED_BUSY);
        }
        if (r == TP_FEED_REPLIED)
            CHECK(d.counters.rx_frames == (uint16_t)(before.rx_frames + 1));
        if (!lazy)
            replies += drain(&d);
        if (d.mask != before_mask)
            CHECK(data[i] == 0 && d.counters.rx_frames == (uint16_t)(before.rx_frames + 1));
        if (d.faults)
            CHECK(d.mask == 0);
        CHECK(d.counters.crc_errors >= before.crc_errors);
        CHECK(d.counters.framing_errors >= before.framing_errors);
        CHECK(d.counters.rejected >= before.rejected);
        /* time moves on by the low bits of some bytes; the deadman may trip */
        if ((data[i] & 0xE0u) == 0xE0u) {
            now += (uint32_t)(data[i] & 0x1Fu) * 40u;
            tp_device_tick(&d, now);
            if (d.faults)
                CHECK(d.mask == 0);
        }
    }
    replies += drain(&d);
    CHECK(replies == d.counters.rx_frames);
    return 0;
}
