/* The valve board's protocol state machine: dispatch, shadow valve mask, deadman, fault latch.
 * Portable C99; time comes in as milliseconds from any monotonic clock (wraps at 2^32). */
#ifndef TP_DEVICE_H
#define TP_DEVICE_H
#include <stddef.h>
#include <stdint.h>

#include "frame.h"
#include "protocol.h"

typedef struct {
    uint16_t rx_frames; /* frames with a good CRC */
    uint16_t crc_errors;
    uint16_t framing_errors; /* bad COBS, too short, oversized */
    uint16_t overruns; /* bytes lost before the parser saw them (reported by the HAL) */
    uint16_t rejected; /* good frames answered with ERROR */
} tp_counters_t;

/* Bytes of replies the device holds while its transmitter is busy: replies are queued here,
 * never dropped, and input waits (tp_device_ready) while the longest reply would not fit. */
#ifndef TP_TX_QUEUE
#define TP_TX_QUEUE 640u /* 25 STATUS_INFO replies, 64 ACKs */
#endif
/* Wire length of the longest reply: COBS adds one byte to a raw frame under 254, then the
 * delimiter. */
#define TP_MAX_REPLY_WIRE (TP_MIN_RAW + TP_MAX_REPLY_LEN + 2u)

typedef struct {
    tp_framer_t framer;
    tp_counters_t counters;
    uint32_t last_valid_ms; /* arrival of the last accepted command */
    uint16_t deadman_ms;
    uint8_t deadman_armed; /* from the first accepted command after boot or CLEAR */
    uint8_t mask; /* shadow valve mask: bit i = channel i; the HAL drives the pins from it */
    uint8_t faults; /* TP_FAULT_* latched until CLEAR; any fault forces mask 0 */
    uint8_t reset_cause;
    uint8_t mcusr;
    uint8_t stall_requested; /* WDT_TEST accepted: the HAL vents and stops kicking the watchdog */
    uint8_t reply_held; /* the last frame's reply, not yet encoded into the queue */
    uint8_t reply_seq, reply_type, reply_len;
    uint8_t reply_payload[TP_MAX_REPLY_LEN];
    uint16_t tx_head, tx_len; /* the reply queue: first byte, bytes queued */
    uint8_t tx[TP_TX_QUEUE];
} tp_device_t;

typedef enum {
    TP_FEED_TAKEN = 0, /* the byte is consumed; no reply came of it */
    TP_FEED_REPLIED = 1, /* the byte completed a frame whose reply is now queued */
    TP_FEED_BUSY = 2, /* refused: the reply queue lacks room; feed the byte again later */
} tp_feed_t;

/* Starts with every valve vented. A watchdog reset latches TP_FAULT_WATCHDOG. */
void tp_device_init(tp_device_t *d, uint8_t reset_cause, uint8_t mcusr);

/* 1 while the reply queue has room for the longest reply, so the next byte is taken. */
static inline uint8_t tp_device_ready(const tp_device_t *d)
{
    uint16_t used = d->tx_len;
    if (d->reply_held)
        used = (uint16_t)(used + d->reply_len + TP_MIN_RAW + 2u);
    return (uint16_t)(TP_TX_QUEUE - used) >= TP_MAX_REPLY_WIRE;
}

/* Feeds one received byte and acts on a completed frame at once (the mask is updated before
 * its reply is queued: drive the pins from d->mask before sending queued bytes). Every good
 * frame gets exactly one reply, in order. While the device is not ready the byte is refused
 * (TP_FEED_BUSY) and nothing changes. */
tp_feed_t tp_device_feed(tp_device_t *d, uint8_t byte, uint32_t now_ms);

/* Bytes of queued replies waiting for the transmitter. A reply is encoded (CRC, COBS) when
 * its bytes are first asked for, so drive the pins before calling this or the two below. */
uint16_t tp_device_tx_pending(tp_device_t *d);

/* Removes and returns the next queued reply byte; call only while tx_pending > 0. */
uint8_t tp_device_tx_pop(tp_device_t *d);

/* Moves up to out_cap queued reply bytes into out; returns how many. The rest stays queued. */
size_t tp_device_tx_take(tp_device_t *d, uint8_t *out, size_t out_cap);

/* tp_device_feed, then tp_device_tx_take: returns the reply bytes taken, or 0. A caller that
 * takes every queued byte each time (out_cap >= TP_MAX_WIRE) is never refused a byte. */
size_t tp_device_rx_byte(tp_device_t *d, uint8_t byte, uint32_t now_ms, uint8_t *out,
                         size_t out_cap);

/* Checks the deadman; call at least every millisecond. Returns 1 when it just tripped. */
uint8_t tp_device_tick(tp_device_t *d, uint32_t now_ms);

/* Counts n bytes lost by the UART layer (ring full or hardware data overrun). */
void tp_device_note_overrun(tp_device_t *d, uint16_t n);

/* Maps ATmega MCUSR bits (PORF 0, EXTRF 1, BORF 2, WDRF 3) to a TP_RESET_* cause. */
uint8_t tp_reset_cause_from_mcusr(uint8_t mcusr);

#endif
