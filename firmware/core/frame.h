/* Frames: version, seq, type, payload, CRC-16 (big-endian) -> COBS -> 0x00 delimiter. */
#ifndef TP_FRAME_H
#define TP_FRAME_H
#include <stddef.h>
#include <stdint.h>

#include "protocol.h"

typedef struct {
    uint8_t version;
    uint8_t seq;
    uint8_t type;
    uint8_t payload_len;
    const uint8_t *payload; /* points into the caller's raw buffer */
} tp_frame_t;

typedef enum {
    TP_PARSE_OK = 0,
    TP_PARSE_FRAMING = 1, /* bad COBS, or shorter than header + CRC */
    TP_PARSE_OVERSIZE = 2, /* more than TP_MAX_ENCODED bytes before the delimiter */
    TP_PARSE_CRC = 3, /* CRC mismatch */
} tp_parse_result_t;

/* Parses one COBS block (delimiter already stripped) into f. raw must hold TP_MAX_RAW bytes. */
tp_parse_result_t tp_frame_parse(const uint8_t *enc, size_t enc_len, uint8_t raw[TP_MAX_RAW],
                                 tp_frame_t *f);

/* Builds a complete wire frame (COBS + delimiter) into out. Returns its length, or 0 when the
 * payload is too long or out_cap too small. */
size_t tp_frame_build(uint8_t seq, uint8_t type, const uint8_t *payload, size_t payload_len,
                      uint8_t *out, size_t out_cap);

/* Byte-at-a-time frame splitter: gathers bytes up to a 0x00, drops oversized frames and
 * resynchronises at the next delimiter. */
typedef struct {
    uint8_t buf[TP_MAX_ENCODED];
    uint8_t len;
    uint8_t discarding; /* an oversized frame is being skipped up to its delimiter */
    uint8_t complete; /* buf holds a finished frame, dropped at the next push */
} tp_framer_t;

typedef enum {
    TP_FRAMER_MORE = 0, /* nothing complete yet */
    TP_FRAMER_FRAME = 1, /* buf[0..len) holds one COBS block; read it before the next byte */
    TP_FRAMER_OVERSIZE = 2, /* a frame outgrew the buffer; counted once, skipped to delimiter */
} tp_framer_event_t;

void tp_framer_reset(tp_framer_t *fr);
tp_framer_event_t tp_framer_push(tp_framer_t *fr, uint8_t byte);

#endif
