/* Wire constants of the truss valve-board protocol (see firmware/PROTOCOL.md).
 * Shared by the firmware, the host-side C tests and the fuzz target. Portable C99. */
#ifndef TP_PROTOCOL_H
#define TP_PROTOCOL_H

#define TP_PROTOCOL_VERSION 1u
#define TP_FW_MAJOR 1u
#define TP_FW_MINOR 0u
#define TP_BOARD_UNO 1u /* ATmega328P, 16 MHz, valves on D2..D9 */

/* Frame sizes. raw = version, seq, type, payload, CRC (big-endian).
 * On the wire: COBS(raw) then one 0x00 delimiter, at most 64 bytes in all. */
#define TP_HEADER_LEN 3u
#define TP_CRC_LEN 2u
#define TP_MIN_RAW (TP_HEADER_LEN + TP_CRC_LEN)
#define TP_MAX_RAW 62u
#define TP_MAX_ENCODED (TP_MAX_RAW + 1u) /* COBS adds one byte per 254 */
#define TP_MAX_WIRE (TP_MAX_ENCODED + 1u) /* plus the delimiter: 64 */
#define TP_MAX_PAYLOAD (TP_MAX_RAW - TP_MIN_RAW)

/* Host -> device commands. */
#define TP_HELLO 0x01u
#define TP_SET_VALVES 0x02u
#define TP_STATUS 0x03u
#define TP_CONFIG 0x04u
#define TP_ESTOP 0x05u
#define TP_CLEAR 0x06u
#define TP_WDT_TEST 0x07u
/* Device -> host replies. */
#define TP_ACK 0x80u
#define TP_HELLO_INFO 0x81u
#define TP_STATUS_INFO 0x83u
#define TP_ERROR 0xFFu

/* Payload lengths. */
#define TP_SET_VALVES_LEN 1u
#define TP_CONFIG_LEN 2u
#define TP_WDT_TEST_LEN 2u
#define TP_ACK_LEN 3u
#define TP_HELLO_INFO_LEN 13u
#define TP_STATUS_INFO_LEN 18u
#define TP_ERROR_LEN 3u

#define TP_WDT_TEST_MAGIC 0xDEADu

/* ERROR codes. */
#define TP_E_BAD_VERSION 1u
#define TP_E_UNKNOWN_TYPE 2u
#define TP_E_BAD_LENGTH 3u
#define TP_E_OUT_OF_RANGE 4u
#define TP_E_FAULT_LATCHED 5u
#define TP_E_BAD_MAGIC 6u

/* Fault flags (latched until CLEAR). */
#define TP_FAULT_DEADMAN 0x01u
#define TP_FAULT_ESTOP 0x02u
#define TP_FAULT_WATCHDOG 0x04u

/* Reset causes reported by HELLO. */
#define TP_RESET_UNKNOWN 0u
#define TP_RESET_POWER_ON 1u
#define TP_RESET_EXTERNAL 2u
#define TP_RESET_BROWN_OUT 3u
#define TP_RESET_WATCHDOG 4u

/* Deadman timeout, milliseconds. */
#define TP_DEADMAN_DEFAULT_MS 500u
#define TP_DEADMAN_MIN_MS 50u
#define TP_DEADMAN_MAX_MS 2000u

#define TP_CHANNELS 8u

/* Hash of the message definitions (FNV-1a 32 of TP_DEFINITION_TEXT), sent by HELLO so a host
 * built against other definitions refuses to talk. host/protocol.py derives the same text. */
#define TP_DEFINITION_HASH 0x71566E60u
#define TP_DEFINITION_TEXT \
    "truss-protocol/1 max_wire=64\n" \
    "Hello 0x01 h2d -\n" \
    "SetValves 0x02 h2d u8:mask\n" \
    "Status 0x03 h2d -\n" \
    "Config 0x04 h2d u16:deadman_ms\n" \
    "Estop 0x05 h2d -\n" \
    "Clear 0x06 h2d -\n" \
    "WdtTest 0x07 h2d u16:magic\n" \
    "Ack 0x80 d2h u8:cmd,u8:mask,u8:faults\n" \
    "HelloInfo 0x81 d2h u8:protocol,u8:fw_major,u8:fw_minor,u8:board,u8:channels,u16:deadman_ms,u8:reset_cause,u8:mcusr,u32:definition_hash\n" \
    "StatusInfo 0x83 d2h u8:mask,u8:faults,u32:uptime_ms,u16:deadman_ms,u16:rx_frames,u16:crc_errors,u16:framing_errors,u16:overruns,u16:rejected\n" \
    "Error 0xFF d2h u8:cmd,u8:code,u8:detail\n"

#endif
