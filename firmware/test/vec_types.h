/* Row types of the generated vectors.h (see gen_vectors.py). */
#ifndef VEC_TYPES_H
#define VEC_TYPES_H
#include <stddef.h>
#include <stdint.h>

enum { VEC_ERR_CRC = 1, VEC_ERR_FRAMING = 2 };

typedef struct {
    const char *name;
    const uint8_t *decoded;
    size_t decoded_len;
    const uint8_t *encoded;
    size_t encoded_len;
} vec_cobs_t;

typedef struct {
    const char *name;
    const uint8_t *data;
    size_t len;
    uint16_t crc;
} vec_crc_t;

typedef struct {
    const char *name;
    const uint8_t *wire;
    size_t len;
    uint8_t seq, type;
    const uint8_t *payload;
    size_t payload_len;
    int host_to_device;
} vec_frame_t;

typedef struct {
    const char *name;
    const uint8_t *wire;
    size_t len;
    int error;
} vec_broken_t;

typedef struct {
    uint32_t t_ms;
    int tick;
    const uint8_t *send;
    size_t send_len;
    const uint8_t *reply;
    size_t reply_len;
    int mask, faults, stall; /* -1: not checked */
} vec_step_t;

typedef struct {
    const char *name;
    uint8_t reset_cause, mcusr;
    const vec_step_t *steps;
    size_t n_steps;
} vec_session_t;

#define VEC_N(a) (sizeof(a) / sizeof((a)[0]))
#endif
