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
    uint8_t reply_pending; /* a reply waits for tp_device_take_reply */
    uint8_t reply_seq, reply_type, reply_len;
    uint8_t reply_payload[TP_MAX_REPLY_LEN];
} tp_device_t;

/* Starts with every valve vented. A watchdog reset latches TP_FAULT_WATCHDOG. */
void tp_device_init(tp_device_t *d, uint8_t reset_cause, uint8_t mcusr);

/* Feeds one received byte and acts on a completed frame (the mask is updated at once).
 * Returns 1 when a reply is pending: drive the pins from d->mask first, then fetch the reply
 * with tp_device_take_reply. */
uint8_t tp_device_feed(tp_device_t *d, uint8_t byte, uint32_t now_ms);

/* Builds the pending reply's wire frame into out (out_cap >= TP_MAX_WIRE); returns its
 * length, or 0 when none is pending or out is too small (the reply is then dropped). */
size_t tp_device_take_reply(tp_device_t *d, uint8_t *out, size_t out_cap);

/* tp_device_feed and tp_device_take_reply in one call: returns the reply length or 0. */
size_t tp_device_rx_byte(tp_device_t *d, uint8_t byte, uint32_t now_ms, uint8_t *out,
                         size_t out_cap);

/* Checks the deadman; call at least every millisecond. Returns 1 when it just tripped. */
uint8_t tp_device_tick(tp_device_t *d, uint32_t now_ms);

/* Counts n bytes lost by the UART layer (ring full or hardware data overrun). */
void tp_device_note_overrun(tp_device_t *d, uint16_t n);

/* Maps ATmega MCUSR bits (PORF 0, EXTRF 1, BORF 2, WDRF 3) to a TP_RESET_* cause. */
uint8_t tp_reset_cause_from_mcusr(uint8_t mcusr);

#endif
