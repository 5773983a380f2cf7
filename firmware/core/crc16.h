/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor. */
#ifndef TP_CRC16_H
#define TP_CRC16_H
#include <stddef.h>
#include <stdint.h>

#define TP_CRC16_INIT 0xFFFFu

/* One byte into the running CRC; the AVR build replaces this with avr-libc's
 * _crc_xmodem_update (same polynomial, same bit order). */
uint16_t tp_crc16_update(uint16_t crc, uint8_t byte);
uint16_t tp_crc16(const uint8_t *data, size_t len);

#endif
