/* On the AVR the CRC step is avr-libc's _crc_xmodem_update: the same CRC-16 (poly 0x1021,
 * MSB first) as core/crc16.c, in a few cycles of hand-written assembly. */
#include <util/crc16.h>

#include "../core/crc16.h"

uint16_t tp_crc16_update(uint16_t crc, uint8_t byte)
{
    return _crc_xmodem_update(crc, byte);
}
