/* FSP/1 frame layer, see fsp.h. */
#include "fsp.h"

uint16_t fsp_crc16(const uint8_t *data, size_t len)
{
    uint16_t crc = 0xFFFF;
    while (len--) {
        crc ^= (uint16_t)(*data++) << 8;
        for (uint8_t i = 0; i < 8; i++)
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

int fsp_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap)
{
    size_t i = 0, o = 0;
    while (i < len) {
        uint8_t code = in[i++];
        if (code == 0)
            return -1;
        for (uint8_t k = 1; k < code; k++) {
            if (i >= len || in[i] == 0 || o >= cap)
                return -1;
            out[o++] = in[i++];
        }
        if (code != 0xFF && i < len) {
            if (o >= cap)
                return -1;
            out[o++] = 0;
        }
    }
    return (int)o;
}

size_t fsp_cobs_encode(const uint8_t *in, size_t len, uint8_t *out)
{
    size_t code_pos = 0, o = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < len; i++) {
        if (in[i] == 0) {
            out[code_pos] = code;
            code_pos = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 0xFF) {
                out[code_pos] = code;
                code_pos = o++;
                code = 1;
            }
        }
    }
    out[code_pos] = code;
    out[o++] = 0;
    return o;
}

size_t fsp_build(uint8_t type, uint8_t seq, const uint8_t *body, size_t body_len,
                 uint8_t *out)
{
    uint8_t raw[FSP_MAX_DECODED];
    if (body_len + 4 > sizeof raw)
        return 0;
    raw[0] = type;
    raw[1] = seq;
    for (size_t i = 0; i < body_len; i++)
        raw[2 + i] = body[i];
    uint16_t crc = fsp_crc16(raw, body_len + 2);
    raw[2 + body_len] = (uint8_t)(crc & 0xFF);
    raw[3 + body_len] = (uint8_t)(crc >> 8);
    return fsp_cobs_encode(raw, body_len + 4, out);
}
