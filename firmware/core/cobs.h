/* Consistent Overhead Byte Stuffing: removes every 0x00 from a block so 0x00 can delimit frames. */
#ifndef TP_COBS_H
#define TP_COBS_H
#include <stddef.h>
#include <stdint.h>

/* Encodes len bytes of in into out (no delimiter). Returns the encoded length,
 * or 0 when out_cap is too small (an encoding is never empty). */
size_t tp_cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t out_cap);

/* Decodes len encoded bytes (no delimiter). Returns the decoded length, or -1 when the
 * block is malformed (a 0x00 inside, a code running past the end, empty input) or does not
 * fit in out_cap. */
int tp_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t out_cap);

#endif
