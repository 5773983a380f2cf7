#include "frame.h"

#include "cobs.h"
#include "crc16.h"

tp_parse_result_t tp_frame_parse(const uint8_t *enc, size_t enc_len, uint8_t raw[TP_MAX_RAW],
                                 tp_frame_t *f)
{
    if (enc_len > TP_MAX_ENCODED)
        return TP_PARSE_OVERSIZE;
    int n = tp_cobs_decode(enc, enc_len, raw, TP_MAX_RAW);
    if (n < (int)TP_MIN_RAW)
        return TP_PARSE_FRAMING;
    size_t body = (size_t)n - TP_CRC_LEN;
    uint16_t want = (uint16_t)(((uint16_t)raw[body] << 8) | raw[body + 1]);
    if (tp_crc16(raw, body) != want)
        return TP_PARSE_CRC;
    f->version = raw[0];
    f->seq = raw[1];
    f->type = raw[2];
    f->payload = raw + TP_HEADER_LEN;
    f->payload_len = (uint8_t)(body - TP_HEADER_LEN);
    return TP_PARSE_OK;
}

size_t tp_frame_build(uint8_t seq, uint8_t type, const uint8_t *payload, size_t payload_len,
                      uint8_t *out, size_t out_cap)
{
    uint8_t raw[TP_MAX_RAW];
    if (payload_len > TP_MAX_PAYLOAD)
        return 0;
    raw[0] = TP_PROTOCOL_VERSION;
    raw[1] = seq;
    raw[2] = type;
    for (size_t i = 0; i < payload_len; i++)
        raw[TP_HEADER_LEN + i] = payload[i];
    size_t body = TP_HEADER_LEN + payload_len;
    uint16_t crc = tp_crc16(raw, body);
    raw[body] = (uint8_t)(crc >> 8);
    raw[body + 1] = (uint8_t)crc;
    if (out_cap < 2)
        return 0;
    size_t n = tp_cobs_encode(raw, body + TP_CRC_LEN, out, out_cap - 1);
    if (n == 0)
        return 0;
    out[n] = 0;
    return n + 1;
}

void tp_framer_reset(tp_framer_t *fr)
{
    fr->len = 0;
    fr->discarding = 0;
    fr->complete = 0;
}

tp_framer_event_t tp_framer_push(tp_framer_t *fr, uint8_t byte)
{
    if (fr->complete) {
        fr->complete = 0;
        fr->len = 0;
    }
    if (byte == 0) {
        uint8_t skipped = fr->discarding;
        fr->discarding = 0;
        if (skipped || fr->len == 0) {
            fr->len = 0;
            return TP_FRAMER_MORE; /* end of a skipped frame, or an idle delimiter */
        }
        fr->complete = 1;
        return TP_FRAMER_FRAME; /* buf[0..len) stays valid until the next push */
    }
    if (fr->discarding)
        return TP_FRAMER_MORE;
    if (fr->len >= TP_MAX_ENCODED) {
        fr->len = 0;
        fr->discarding = 1;
        return TP_FRAMER_OVERSIZE;
    }
    fr->buf[fr->len++] = byte;
    return TP_FRAMER_MORE;
}
