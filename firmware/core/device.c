#include "device.h"

#include "version.h"

uint8_t tp_reset_cause_from_mcusr(uint8_t mcusr)
{
    if (mcusr & 0x08u)
        return TP_RESET_WATCHDOG;
    if (mcusr & 0x04u)
        return TP_RESET_BROWN_OUT;
    if (mcusr & 0x02u)
        return TP_RESET_EXTERNAL;
    if (mcusr & 0x01u)
        return TP_RESET_POWER_ON;
    return TP_RESET_UNKNOWN;
}

void tp_device_init(tp_device_t *d, uint8_t reset_cause, uint8_t mcusr)
{
    uint8_t *p = (uint8_t *)d;
    for (size_t i = 0; i < sizeof(*d); i++)
        p[i] = 0;
    tp_framer_reset(&d->framer);
    d->deadman_ms = TP_DEADMAN_DEFAULT_MS;
    d->reset_cause = reset_cause;
    d->mcusr = mcusr;
    if (reset_cause == TP_RESET_WATCHDOG)
        d->faults = TP_FAULT_WATCHDOG;
}

void tp_device_note_overrun(tp_device_t *d, uint16_t n)
{
    d->counters.overruns = (uint16_t)(d->counters.overruns + n);
}

static void vent_and_latch(tp_device_t *d, uint8_t fault)
{
    d->mask = 0;
    d->faults |= fault;
    d->deadman_armed = 0;
}

uint8_t tp_device_tick(tp_device_t *d, uint32_t now_ms)
{
    /* Strictly greater: arrival is only known to the millisecond, so trip no earlier than the
     * full timeout and at most one tick after it. */
    if (d->deadman_armed && (uint32_t)(now_ms - d->last_valid_ms) > d->deadman_ms) {
        vent_and_latch(d, TP_FAULT_DEADMAN);
        return 1;
    }
    return 0;
}

/* The queue holds at least one reply of the longest kind. */
typedef char tp_tx_queue_holds_a_reply[(TP_TX_QUEUE >= TP_MAX_REPLY_WIRE) ? 1 : -1];

/* Starts the reply to frame f and returns its payload buffer. The reply is held in its slot
 * and encoded into the queue only when its bytes are asked for, so that the HAL drives the
 * pins before the CRC and COBS work of the reply that reports them. */
static uint8_t *reply(tp_device_t *d, const tp_frame_t *f, uint8_t type, uint8_t len)
{
    d->reply_held = 1;
    d->reply_seq = f->seq;
    d->reply_type = type;
    d->reply_len = len;
    return d->reply_payload;
}

/* Encodes the held reply into the queue (tp_device_ready left room for it). */
static void encode_reply(tp_device_t *d)
{
    uint8_t wire[TP_MAX_REPLY_WIRE];
    d->reply_held = 0;
    size_t n = tp_frame_build(d->reply_seq, d->reply_type, d->reply_payload, d->reply_len, wire,
                              sizeof wire);
    uint16_t at = (uint16_t)(d->tx_head + d->tx_len);
    for (size_t i = 0; i < n; i++) {
        if (at >= TP_TX_QUEUE)
            at = (uint16_t)(at - TP_TX_QUEUE);
        d->tx[at++] = wire[i];
    }
    d->tx_len = (uint16_t)(d->tx_len + n);
}

/* The check stays inline: the byte-by-byte path pays no call when nothing is held. */
#define ENCODE_HELD_REPLY(d)                                                                   \
    do {                                                                                       \
        if ((d)->reply_held)                                                                   \
            encode_reply(d);                                                                   \
    } while (0)

uint16_t tp_device_tx_pending(tp_device_t *d)
{
    ENCODE_HELD_REPLY(d);
    return d->tx_len;
}

uint8_t tp_device_tx_pop(tp_device_t *d)
{
    ENCODE_HELD_REPLY(d);
    if (!d->tx_len)
        return 0;
    uint8_t b = d->tx[d->tx_head];
    d->tx_head = (uint16_t)(d->tx_head + 1u == TP_TX_QUEUE ? 0u : d->tx_head + 1u);
    d->tx_len--;
    return b;
}

size_t tp_device_tx_take(tp_device_t *d, uint8_t *out, size_t out_cap)
{
    size_t n = 0;
    while (n < out_cap && tp_device_tx_pending(d))
        out[n++] = tp_device_tx_pop(d);
    return n;
}

static uint8_t reply_error(tp_device_t *d, const tp_frame_t *f, uint8_t code, uint8_t detail)
{
    uint8_t *p = reply(d, f, TP_ERROR, TP_ERROR_LEN);
    TP_ERROR_CMD_PUT(p, f->type);
    TP_ERROR_CODE_PUT(p, code);
    TP_ERROR_DETAIL_PUT(p, detail);
    d->counters.rejected++;
    return 1;
}

static uint8_t dispatch(tp_device_t *d, const tp_frame_t *f, uint32_t now_ms)
{
    uint8_t *p;
    if (f->version != TP_PROTOCOL_VERSION)
        return reply_error(d, f, TP_E_BAD_VERSION, TP_PROTOCOL_VERSION);
    int want = tp_command_len(f->type);
    if (want < 0)
        return reply_error(d, f, TP_E_UNKNOWN_TYPE, 0);
    if (f->payload_len != (uint8_t)want)
        return reply_error(d, f, TP_E_BAD_LENGTH, (uint8_t)want);

    switch (f->type) {
    case TP_SET_VALVES: {
        uint8_t m = TP_SET_VALVES_MASK_GET(f->payload);
        if (TP_CHANNELS < 8u && (m >> TP_CHANNELS) != 0)
            return reply_error(d, f, TP_E_OUT_OF_RANGE, TP_CHANNELS);
        if (d->faults && m != 0)
            return reply_error(d, f, TP_E_FAULT_LATCHED, d->faults);
        d->mask = m;
        break;
    }
    case TP_CONFIG: {
        uint32_t ms = TP_CONFIG_DEADMAN_MS_GET(f->payload);
        if (ms < TP_DEADMAN_MIN_MS || ms > TP_DEADMAN_MAX_MS)
            return reply_error(d, f, TP_E_OUT_OF_RANGE, 0);
        d->deadman_ms = (uint16_t)ms;
        break;
    }
    case TP_WDT_TEST:
        if (TP_WDT_TEST_MAGIC_GET(f->payload) != TP_WDT_TEST_MAGIC)
            return reply_error(d, f, TP_E_BAD_MAGIC, 0);
        d->mask = 0;
        d->stall_requested = 1;
        break;
    case TP_ESTOP:
        vent_and_latch(d, TP_FAULT_ESTOP);
        break;
    case TP_CLEAR:
        d->faults = 0;
        d->mask = 0;
        break;
    default: /* HELLO, STATUS: no state change */
        break;
    }

    /* Accepted: feeds the deadman (armed unless a fault holds the valves vented). */
    d->last_valid_ms = now_ms;
    d->deadman_armed = d->faults == 0;

    if (f->type == TP_HELLO) {
        p = reply(d, f, TP_HELLO_INFO, TP_HELLO_INFO_LEN);
        TP_HELLO_INFO_PROTOCOL_PUT(p, TP_PROTOCOL_VERSION);
        TP_HELLO_INFO_FW_MAJOR_PUT(p, TP_FW_MAJOR);
        TP_HELLO_INFO_FW_MINOR_PUT(p, TP_FW_MINOR);
        TP_HELLO_INFO_BOARD_PUT(p, TP_BOARD_UNO);
        TP_HELLO_INFO_CHANNELS_PUT(p, TP_CHANNELS);
        TP_HELLO_INFO_DEADMAN_MS_PUT(p, d->deadman_ms);
        TP_HELLO_INFO_RESET_CAUSE_PUT(p, d->reset_cause);
        TP_HELLO_INFO_MCUSR_PUT(p, d->mcusr);
        TP_HELLO_INFO_DEFINITION_HASH_PUT(p, TP_DEFINITION_HASH);
        return 1;
    }
    if (f->type == TP_STATUS) {
        p = reply(d, f, TP_STATUS_INFO, TP_STATUS_INFO_LEN);
        TP_STATUS_INFO_MASK_PUT(p, d->mask);
        TP_STATUS_INFO_FAULTS_PUT(p, d->faults);
        TP_STATUS_INFO_UPTIME_MS_PUT(p, now_ms);
        TP_STATUS_INFO_DEADMAN_MS_PUT(p, d->deadman_ms);
        TP_STATUS_INFO_RX_FRAMES_PUT(p, d->counters.rx_frames);
        TP_STATUS_INFO_CRC_ERRORS_PUT(p, d->counters.crc_errors);
        TP_STATUS_INFO_FRAMING_ERRORS_PUT(p, d->counters.framing_errors);
        TP_STATUS_INFO_OVERRUNS_PUT(p, d->counters.overruns);
        TP_STATUS_INFO_REJECTED_PUT(p, d->counters.rejected);
        return 1;
    }
    p = reply(d, f, TP_ACK, TP_ACK_LEN);
    TP_ACK_CMD_PUT(p, f->type);
    TP_ACK_MASK_PUT(p, d->mask);
    TP_ACK_FAULTS_PUT(p, d->faults);
    return 1;
}

tp_feed_t tp_device_feed(tp_device_t *d, uint8_t byte, uint32_t now_ms)
{
    uint8_t raw[TP_MAX_RAW];
    tp_frame_t f;
    if (!tp_device_ready(d))
        return TP_FEED_BUSY;
    ENCODE_HELD_REPLY(d);
    tp_framer_event_t ev = tp_framer_push(&d->framer, byte);
    if (ev == TP_FRAMER_OVERSIZE) {
        d->counters.framing_errors++;
        return TP_FEED_TAKEN;
    }
    if (ev != TP_FRAMER_FRAME)
        return TP_FEED_TAKEN;
    switch (tp_frame_parse(d->framer.buf, d->framer.len, raw, &f)) {
    case TP_PARSE_OK:
        d->counters.rx_frames++;
        return dispatch(d, &f, now_ms) ? TP_FEED_REPLIED : TP_FEED_TAKEN;
    case TP_PARSE_CRC:
        d->counters.crc_errors++;
        return TP_FEED_TAKEN;
    default:
        d->counters.framing_errors++;
        return TP_FEED_TAKEN;
    }
}

size_t tp_device_rx_byte(tp_device_t *d, uint8_t byte, uint32_t now_ms, uint8_t *out,
                         size_t out_cap)
{
    if (tp_device_feed(d, byte, now_ms) == TP_FEED_BUSY)
        return 0;
    return tp_device_tx_take(d, out, out_cap);
}
