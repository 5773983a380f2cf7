#include "cobs.h"

size_t tp_cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t out_cap)
{
    size_t code_at = 0, o = 1;
    uint8_t code = 1;
    if (out_cap == 0)
        return 0;
    for (size_t i = 0; i < len; i++) {
        if (in[i] != 0) {
            if (o >= out_cap)
                return 0;
            out[o++] = in[i];
            code++;
        }
        if (in[i] == 0 || code == 0xFF) {
            /* close the block: its code byte says how far the next zero (or block) is */
            out[code_at] = code;
            if (in[i] != 0 && i + 1 == len)
                return o; /* a full block that ends the input needs no closing code */
            code = 1;
            code_at = o++;
            if (code_at >= out_cap)
                return 0;
        }
    }
    out[code_at] = code;
    return o;
}

int tp_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t out_cap)
{
    size_t i = 0, o = 0;
    if (len == 0)
        return -1;
    while (i < len) {
        uint8_t code = in[i++];
        if (code == 0)
            return -1;
        for (uint8_t k = 1; k < code; k++) {
            if (i >= len || in[i] == 0 || o >= out_cap)
                return -1;
            out[o++] = in[i++];
        }
        if (code != 0xFF && i < len) {
            if (o >= out_cap)
                return -1;
            out[o++] = 0;
        }
    }
    return (int)o;
}
