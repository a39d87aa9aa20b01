/* FSP/1 frame layer (docs/PROTOCOL.md): COBS framing with a 0x00 delimiter,
 * CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR)
 * over type, seq and body, appended little-endian.
 *
 * Pure C, no AVR dependencies, so it can also be compiled on the host. */
#ifndef FSP_H
#define FSP_H

#include <stdint.h>
#include <stddef.h>

#define FSP_PROTO 1

/* host -> device */
#define FSP_HELLO 0x01
#define FSP_ARM   0x02
#define FSP_SET   0x03
#define FSP_STOP  0x04
#define FSP_PING  0x05
/* device -> host */
#define FSP_INFO  0x81
#define FSP_ACK   0x82
#define FSP_FAULT 0x83
#define FSP_ANGLE 0x84

/* FAULT codes */
#define FSP_FAULT_WATCHDOG 1
#define FSP_FAULT_BAD_FRAMES 2
#define FSP_FAULT_STOP_BUTTON 3
#define FSP_FAULT_OVER_LIMIT 4

/* ACK states */
#define FSP_STATE_IDLE 0
#define FSP_STATE_ARMED 1
#define FSP_STATE_FAULT 2

/* Largest decoded frame we handle: type + seq + 30 body bytes + crc. */
#define FSP_MAX_DECODED 34
/* COBS worst case adds one byte per 254, plus the leading code byte. */
#define FSP_MAX_ENCODED (FSP_MAX_DECODED + 2)

uint16_t fsp_crc16(const uint8_t *data, size_t len);

/* COBS-decode `len` bytes (without the 0x00 delimiter) into `out` (capacity
 * `cap`). Returns the decoded length, or -1 if the input is malformed. */
int fsp_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap);

/* COBS-encode `len` bytes into `out` and append the 0x00 delimiter.
 * `out` must hold len + len/254 + 2 bytes. Returns the number of bytes written. */
size_t fsp_cobs_encode(const uint8_t *in, size_t len, uint8_t *out);

/* Build a complete wire frame (type, seq, body, crc, COBS, 0x00) in `out`
 * (capacity FSP_MAX_ENCODED). Returns its length, or 0 if the body is too long. */
size_t fsp_build(uint8_t type, uint8_t seq, const uint8_t *body, size_t body_len,
                 uint8_t *out);

#endif
