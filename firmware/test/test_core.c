/* cmocka tests of the portable core against protocol/vectors.json (via the generated
 * vectors.h) and of every error path the vectors do not reach. Built with ASan + UBSan. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include <cmocka.h>

#include "../core/cobs.h"
#include "../core/crc16.h"
#include "../core/device.h"
#include "../core/frame.h"
#include "vectors.h"

static size_t feed(tp_device_t *d, const uint8_t *p, size_t n, uint32_t now, uint8_t *reply,
                   size_t *reply_len)
{
    size_t replies = 0;
    *reply_len = 0;
    for (size_t i = 0; i < n; i++) {
        size_t r = tp_device_rx_byte(d, p[i], now, reply, TP_MAX_WIRE);
        if (r) {
            replies++;
            *reply_len = r;
        }
    }
    return replies;
}

static void send_msg(tp_device_t *d, uint8_t type, const uint8_t *payload, size_t len,
                     uint32_t now, uint8_t *reply, size_t *reply_len)
{
    uint8_t wire[TP_MAX_WIRE];
    size_t n = tp_frame_build(0x42, type, payload, len, wire, sizeof wire);
    assert_true(n > 0);
    assert_int_equal(feed(d, wire, n, now, reply, reply_len), 1);
}

static tp_frame_t parse_reply(const uint8_t *wire, size_t len, uint8_t raw[TP_MAX_RAW])
{
    tp_frame_t f;
    assert_true(len >= 2 && wire[len - 1] == 0);
    assert_int_equal(tp_frame_parse(wire, len - 1, raw, &f), TP_PARSE_OK);
    return f;
}

static void test_crc_vectors(void **state)
{
    (void)state;
    for (size_t i = 0; i < VEC_N(vec_crc); i++) {
        uint16_t got = tp_crc16(vec_crc[i].data, vec_crc[i].len);
        if (got != vec_crc[i].crc)
            fail_msg("crc vector %s: got 0x%04x want 0x%04x", vec_crc[i].name, got,
                     vec_crc[i].crc);
    }
}

static void test_cobs_vectors(void **state)
{
    (void)state;
    uint8_t buf[300];
    for (size_t i = 0; i < VEC_N(vec_cobs); i++) {
        const vec_cobs_t *v = &vec_cobs[i];
        size_t n = tp_cobs_encode(v->decoded, v->decoded_len, buf, sizeof buf);
        assert_int_equal(n, v->encoded_len);
        assert_memory_equal(buf, v->encoded, n);
        int m = tp_cobs_decode(v->encoded, v->encoded_len, buf, sizeof buf);
        assert_int_equal(m, (int)v->decoded_len);
        if (m)
            assert_memory_equal(buf, v->decoded, (size_t)m);
    }
}

static void test_cobs_errors(void **state)
{
    (void)state;
    uint8_t out[8];
    const uint8_t zero_inside[] = {0x03, 0x11, 0x00};
    const uint8_t overrun[] = {0x05, 0x11, 0x22};
    const uint8_t code_zero[] = {0x00};
    const uint8_t fits_not[] = {0x09, 1, 2, 3, 4, 5, 6, 7, 8};
    assert_int_equal(tp_cobs_decode(zero_inside, sizeof zero_inside, out, sizeof out), -1);
    assert_int_equal(tp_cobs_decode(overrun, sizeof overrun, out, sizeof out), -1);
    assert_int_equal(tp_cobs_decode(code_zero, sizeof code_zero, out, sizeof out), -1);
    assert_int_equal(tp_cobs_decode(out, 0, out, sizeof out), -1);
    assert_int_equal(tp_cobs_decode(fits_not, sizeof fits_not, out, 7), -1);
    assert_int_equal(tp_cobs_decode(fits_not, sizeof fits_not, out, 8), 8);
    /* encode refuses an output buffer that is too small, byte for byte */
    const uint8_t data[] = {1, 2, 0, 3};
    assert_int_equal(tp_cobs_encode(data, sizeof data, out, 4), 0);
    assert_int_equal(tp_cobs_encode(data, sizeof data, out, 5), 5);
    assert_int_equal(tp_cobs_encode(data, 0, out, 0), 0);
}

static void test_frame_vectors(void **state)
{
    (void)state;
    uint8_t raw[TP_MAX_RAW], wire[TP_MAX_WIRE];
    for (size_t i = 0; i < VEC_N(vec_frames); i++) {
        const vec_frame_t *v = &vec_frames[i];
        tp_frame_t f;
        assert_int_equal(v->wire[v->len - 1], 0);
        if (tp_frame_parse(v->wire, v->len - 1, raw, &f) != TP_PARSE_OK)
            fail_msg("frame vector %s does not parse", v->name);
        assert_int_equal(f.version, TP_PROTOCOL_VERSION);
        assert_int_equal(f.seq, v->seq);
        assert_int_equal(f.type, v->type);
        assert_int_equal(f.payload_len, v->payload_len);
        if (v->payload_len)
            assert_memory_equal(f.payload, v->payload, v->payload_len);
        size_t n = tp_frame_build(v->seq, v->type, v->payload, v->payload_len, wire, sizeof wire);
        assert_int_equal(n, v->len);
        assert_memory_equal(wire, v->wire, n);
        assert_true(n <= TP_MAX_WIRE);
    }
}

static void test_frame_build_limits(void **state)
{
    (void)state;
    uint8_t payload[TP_MAX_PAYLOAD + 1], wire[TP_MAX_WIRE];
    memset(payload, 0xAB, sizeof payload);
    assert_int_equal(tp_frame_build(1, 2, payload, TP_MAX_PAYLOAD + 1, wire, sizeof wire), 0);
    size_t n = tp_frame_build(1, 2, payload, TP_MAX_PAYLOAD, wire, sizeof wire);
    assert_int_equal(n, TP_MAX_WIRE); /* the largest frame fills exactly 64 bytes */
    assert_int_equal(tp_frame_build(1, 2, payload, TP_MAX_PAYLOAD, wire, TP_MAX_WIRE - 1), 0);
    /* and the device accepts a maximum-size frame as a frame (rejected for its length) */
    tp_device_t d;
    uint8_t reply[TP_MAX_WIRE], raw[TP_MAX_RAW];
    size_t rl;
    tp_device_init(&d, TP_RESET_POWER_ON, 1);
    assert_int_equal(feed(&d, wire, n, 0, reply, &rl), 1);
    tp_frame_t f = parse_reply(reply, rl, raw);
    assert_int_equal(f.type, TP_ERROR);
    assert_int_equal(f.payload[1], TP_E_BAD_LENGTH);
    assert_int_equal(d.counters.framing_errors, 0);
}

static void test_broken_vectors(void **state)
{
    (void)state;
    uint8_t reply[TP_MAX_WIRE], raw[TP_MAX_RAW];
    size_t rl;
    const uint8_t on[] = {0x0F};
    for (size_t i = 0; i < VEC_N(vec_broken); i++) {
        const vec_broken_t *v = &vec_broken[i];
        tp_device_t d;
        tp_device_init(&d, TP_RESET_POWER_ON, 1);
        send_msg(&d, TP_SET_VALVES, on, 1, 0, reply, &rl);
        tp_counters_t before = d.counters;
        if (feed(&d, v->wire, v->len, 1, reply, &rl) != 0)
            fail_msg("broken vector %s got a reply", v->name);
        assert_int_equal(d.mask, 0x0F);
        assert_int_equal(d.faults, 0);
        assert_int_equal(d.counters.rx_frames, before.rx_frames);
        assert_int_equal(d.counters.crc_errors, before.crc_errors + (v->error == VEC_ERR_CRC));
        if (d.counters.framing_errors != before.framing_errors + (v->error == VEC_ERR_FRAMING))
            fail_msg("broken vector %s: framing_errors %u", v->name, d.counters.framing_errors);
        /* resynchronised: the next good frame is understood */
        send_msg(&d, TP_STATUS, NULL, 0, 2, reply, &rl);
        assert_int_equal(parse_reply(reply, rl, raw).type, TP_STATUS_INFO);
    }
}

static void test_sessions(void **state)
{
    (void)state;
    uint8_t reply[TP_MAX_WIRE];
    for (size_t s = 0; s < VEC_N(vec_sessions); s++) {
        const vec_session_t *vs = &vec_sessions[s];
        tp_device_t d;
        tp_device_init(&d, vs->reset_cause, vs->mcusr);
        for (size_t k = 0; k < vs->n_steps; k++) {
            const vec_step_t *st = &vs->steps[k];
            if (st->send_len) {
                size_t rl = 0;
                size_t replies = feed(&d, st->send, st->send_len, st->t_ms, reply, &rl);
                if (replies != (st->reply_len ? 1u : 0u))
                    fail_msg("session %s step %zu: %zu replies", vs->name, k, replies);
                if (st->reply_len) {
                    if (rl != st->reply_len || memcmp(reply, st->reply, rl) != 0) {
                        char got[3 * TP_MAX_WIRE + 1] = "";
                        for (size_t i = 0; i < rl; i++)
                            sprintf(got + 2 * i, "%02x", reply[i]);
                        fail_msg("session %s step %zu: reply %s differs from the vector",
                                 vs->name, k, got);
                    }
                }
            }
            if (st->tick)
                tp_device_tick(&d, st->t_ms);
            if (st->mask >= 0 && d.mask != st->mask)
                fail_msg("session %s step %zu: mask 0x%02x want 0x%02x", vs->name, k, d.mask,
                         st->mask);
            if (st->faults >= 0 && d.faults != st->faults)
                fail_msg("session %s step %zu: faults 0x%02x want 0x%02x", vs->name, k,
                         d.faults, st->faults);
            if (st->stall >= 0 && d.stall_requested != st->stall)
                fail_msg("session %s step %zu: stall %d", vs->name, k, d.stall_requested);
        }
    }
}

static uint32_t fnv1a32(const char *s)
{
    uint32_t h = 0x811C9DC5u;
    for (; *s; s++)
        h = (h ^ (uint8_t)*s) * 0x01000193u;
    return h;
}

static void test_definition_hash(void **state)
{
    (void)state;
    assert_string_equal(TP_DEFINITION_TEXT, vec_definition_text);
    assert_int_equal(fnv1a32(TP_DEFINITION_TEXT), TP_DEFINITION_HASH);
    assert_int_equal(TP_DEFINITION_HASH, VEC_DEFINITION_HASH);
}

static void test_resync_after_garbage(void **state)
{
    (void)state;
    tp_device_t d;
    uint8_t reply[TP_MAX_WIRE], raw[TP_MAX_RAW], wire[TP_MAX_WIRE];
    size_t rl;
    tp_device_init(&d, TP_RESET_POWER_ON, 1);
    /* 1000 bytes of noise with no delimiter, then a delimiter and a good frame */
    for (int i = 0; i < 1000; i++)
        assert_int_equal(tp_device_rx_byte(&d, (uint8_t)(i * 37 % 255 + 1), 0, reply,
                                           sizeof reply), 0);
    assert_int_equal(d.counters.framing_errors, 1); /* one oversized frame, counted once */
    assert_int_equal(tp_device_rx_byte(&d, 0, 0, reply, sizeof reply), 0);
    const uint8_t m = 0x3C;
    size_t n = tp_frame_build(9, TP_SET_VALVES, &m, 1, wire, sizeof wire);
    assert_int_equal(feed(&d, wire, n, 1, reply, &rl), 1);
    tp_frame_t f = parse_reply(reply, rl, raw);
    assert_int_equal(f.type, TP_ACK);
    assert_int_equal(f.seq, 9);
    assert_int_equal(d.mask, 0x3C);
}

static void test_frame_split_by_noise_is_dropped(void **state)
{
    (void)state;
    /* a good frame with a stray 0x00 in the middle: both halves fail, nothing acts */
    tp_device_t d;
    uint8_t reply[TP_MAX_WIRE], wire[TP_MAX_WIRE];
    size_t rl;
    tp_device_init(&d, TP_RESET_POWER_ON, 1);
    const uint8_t m = 0xFF;
    size_t n = tp_frame_build(1, TP_SET_VALVES, &m, 1, wire, sizeof wire);
    assert_int_equal(feed(&d, wire, 3, 0, reply, &rl), 0);
    assert_int_equal(tp_device_rx_byte(&d, 0, 0, reply, sizeof reply), 0);
    assert_int_equal(feed(&d, wire + 3, n - 3, 0, reply, &rl), 0);
    assert_int_equal(d.mask, 0);
    assert_int_equal(d.counters.rx_frames, 0);
    assert_int_equal(d.counters.framing_errors + d.counters.crc_errors, 2);
}

static void test_small_reply_buffer_gets_the_reply_in_pieces(void **state)
{
    (void)state;
    tp_device_t d;
    uint8_t wire[TP_MAX_WIRE], got[TP_MAX_WIRE], raw[TP_MAX_RAW];
    tp_device_init(&d, TP_RESET_POWER_ON, 1);
    size_t n = tp_frame_build(1, TP_STATUS, NULL, 0, wire, sizeof wire);
    size_t r = 0;
    for (size_t i = 0; i < n; i++)
        r += tp_device_rx_byte(&d, wire[i], 0, got, 10);
    assert_int_equal(r, 10);
    assert_int_equal(tp_device_tx_pending(&d), TP_MAX_REPLY_WIRE - 10);
    r += tp_device_tx_take(&d, got + r, sizeof got - r);
    assert_int_equal(r, TP_MAX_REPLY_WIRE); /* nothing lost */
    assert_int_equal(tp_device_tx_pending(&d), 0);
    assert_int_equal(parse_reply(got, r, raw).type, TP_STATUS_INFO);
}

/* Frames back to back with nobody taking the replies: every frame the device took is
 * answered, in order; it refuses input (rather than dropping a reply) while the queue is full,
 * and takes it again once replies have left. */
static void test_burst_replies_are_held_not_dropped(void **state)
{
    (void)state;
    tp_device_t d;
    uint8_t wire[TP_MAX_WIRE], raw[TP_MAX_RAW];
    static uint8_t out[TP_TX_QUEUE + TP_MAX_WIRE];
    const uint8_t on = 0x21;
    tp_device_init(&d, TP_RESET_POWER_ON, 1);
    unsigned seq = 0, busy = 0, taken_frames = 0;
    while (!busy) {
        /* STATUS, the longest reply, with a SET_VALVES now and then */
        uint8_t type = seq % 5 == 4 ? TP_SET_VALVES : TP_STATUS;
        size_t n = tp_frame_build((uint8_t)seq, type, &on, type == TP_STATUS ? 0 : 1, wire,
                                  sizeof wire);
        for (size_t i = 0; i < n; i++) {
            tp_feed_t r = tp_device_feed(&d, wire[i], 5);
            if (r == TP_FEED_BUSY) {
                assert_false(tp_device_ready(&d));
                assert_int_equal(i, 0); /* the first byte after the reply that filled it */
                busy = 1;
                break;
            }
            assert_int_equal(r, i + 1 == n ? TP_FEED_REPLIED : TP_FEED_TAKEN);
        }
        if (!busy) {
            taken_frames++;
            seq++;
        }
    }
    assert_int_equal(d.counters.rx_frames, taken_frames);
    assert_true(taken_frames >= TP_TX_QUEUE / TP_MAX_REPLY_WIRE);
    assert_int_equal(d.mask, on); /* commands act when read, not when their reply leaves */
    size_t len = tp_device_tx_take(&d, out, sizeof out);
    assert_int_equal(tp_device_tx_pending(&d), 0);
    size_t start = 0;
    unsigned replies = 0;
    for (size_t i = 0; i < len; i++) {
        if (out[i] != 0)
            continue;
        tp_frame_t f = parse_reply(out + start, i + 1 - start, raw);
        assert_int_equal(f.seq, replies);
        assert_int_equal(f.type, replies % 5 == 4 ? TP_ACK : TP_STATUS_INFO);
        replies++;
        start = i + 1;
    }
    assert_int_equal(start, len);
    assert_int_equal(replies, taken_frames);
    /* the replies left: the refused frame is taken now */
    assert_true(tp_device_ready(&d));
    size_t n = tp_frame_build((uint8_t)seq, TP_STATUS, NULL, 0, wire, sizeof wire);
    for (size_t i = 0; i < n; i++)
        assert_int_not_equal(tp_device_feed(&d, wire[i], 6), TP_FEED_BUSY);
    assert_int_equal(d.counters.rx_frames, taken_frames + 1);
}

static void test_deadman_wraps_and_estop_latches(void **state)
{
    (void)state;
    tp_device_t d;
    uint8_t reply[TP_MAX_WIRE];
    size_t rl;
    const uint8_t on = 0x01;
    const uint32_t t0 = 0xFFFFFF00u; /* the millisecond counter wraps during the timeout */
    tp_device_init(&d, TP_RESET_POWER_ON, 1);
    send_msg(&d, TP_SET_VALVES, &on, 1, t0, reply, &rl);
    assert_int_equal(tp_device_tick(&d, t0 + 500u), 0);
    assert_int_equal(d.mask, 1);
    assert_int_equal(tp_device_tick(&d, t0 + 501u), 1);
    assert_int_equal(d.mask, 0);
    assert_int_equal(d.faults, TP_FAULT_DEADMAN);
    assert_int_equal(tp_device_tick(&d, t0 + 5000u), 0); /* trips once */
    /* ESTOP on top of the deadman fault: both latched, CLEAR removes both */
    send_msg(&d, TP_ESTOP, NULL, 0, t0 + 5001u, reply, &rl);
    assert_int_equal(d.faults, TP_FAULT_DEADMAN | TP_FAULT_ESTOP);
    for (unsigned m = 1; m < 256; m++) {
        uint8_t mm = (uint8_t)m;
        send_msg(&d, TP_SET_VALVES, &mm, 1, t0 + 5002u, reply, &rl);
        assert_int_equal(d.mask, 0);
    }
    send_msg(&d, TP_CLEAR, NULL, 0, t0 + 5003u, reply, &rl);
    assert_int_equal(d.faults, 0);
    assert_int_equal(d.mask, 0);
    send_msg(&d, TP_SET_VALVES, &on, 1, t0 + 5004u, reply, &rl);
    assert_int_equal(d.mask, 1);
}

static void test_config_sets_deadman(void **state)
{
    (void)state;
    tp_device_t d;
    uint8_t reply[TP_MAX_WIRE];
    size_t rl;
    const uint8_t ms50[] = {50, 0}, on = 0x80;
    tp_device_init(&d, TP_RESET_POWER_ON, 1);
    send_msg(&d, TP_CONFIG, ms50, 2, 0, reply, &rl);
    assert_int_equal(d.deadman_ms, 50);
    send_msg(&d, TP_SET_VALVES, &on, 1, 10, reply, &rl);
    assert_int_equal(tp_device_tick(&d, 60), 0);
    assert_int_equal(tp_device_tick(&d, 61), 1);
    assert_int_equal(d.mask, 0);
}

static void test_overruns_and_reset_causes(void **state)
{
    (void)state;
    tp_device_t d;
    tp_device_init(&d, TP_RESET_POWER_ON, 1);
    tp_device_note_overrun(&d, 3);
    tp_device_note_overrun(&d, 2);
    assert_int_equal(d.counters.overruns, 5);
    assert_int_equal(tp_reset_cause_from_mcusr(0x00), TP_RESET_UNKNOWN);
    assert_int_equal(tp_reset_cause_from_mcusr(0x01), TP_RESET_POWER_ON);
    assert_int_equal(tp_reset_cause_from_mcusr(0x02), TP_RESET_EXTERNAL);
    assert_int_equal(tp_reset_cause_from_mcusr(0x05), TP_RESET_BROWN_OUT);
    assert_int_equal(tp_reset_cause_from_mcusr(0x0F), TP_RESET_WATCHDOG);
    tp_device_init(&d, TP_RESET_WATCHDOG, 0x08);
    assert_int_equal(d.faults, TP_FAULT_WATCHDOG);
    assert_int_equal(d.mask, 0);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_crc_vectors),
        cmocka_unit_test(test_cobs_vectors),
        cmocka_unit_test(test_cobs_errors),
        cmocka_unit_test(test_frame_vectors),
        cmocka_unit_test(test_frame_build_limits),
        cmocka_unit_test(test_broken_vectors),
        cmocka_unit_test(test_sessions),
        cmocka_unit_test(test_definition_hash),
        cmocka_unit_test(test_resync_after_garbage),
        cmocka_unit_test(test_frame_split_by_noise_is_dropped),
        cmocka_unit_test(test_small_reply_buffer_gets_the_reply_in_pieces),
        cmocka_unit_test(test_burst_replies_are_held_not_dropped),
        cmocka_unit_test(test_deadman_wraps_and_estop_latches),
        cmocka_unit_test(test_config_sets_deadman),
        cmocka_unit_test(test_overruns_and_reset_causes),
    };
    return cmocka_run_group_tests_name("firmware core", tests, NULL, NULL);
}
