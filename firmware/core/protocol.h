/* Wire constants and message layouts of the truss valve-board protocol (prose:
 * firmware/PROTOCOL.md). Generated from host/protocol.json by
 * firmware/protocol/gen_header.py (make -C firmware generate); do not edit: make test
 * fails when this file differs from what the description gives. Portable C99. */
#ifndef TP_PROTOCOL_H
#define TP_PROTOCOL_H
#include <stdint.h>

#define TP_PROTOCOL_VERSION 1u

/* Frame sizes. raw = version, seq, type, payload, CRC (big-endian).
 * On the wire: COBS(raw) then one 0x00 delimiter, at most 64 bytes in all. */
#define TP_HEADER_LEN 3u
#define TP_CRC_LEN 2u
#define TP_MIN_RAW (TP_HEADER_LEN + TP_CRC_LEN)
#define TP_MAX_RAW 62u
#define TP_MAX_ENCODED (TP_MAX_RAW + 1u) /* COBS adds one byte per 254 */
#define TP_MAX_WIRE (TP_MAX_ENCODED + 1u) /* plus the delimiter: 64 */
#define TP_MAX_PAYLOAD (TP_MAX_RAW - TP_MIN_RAW)

/* Little-endian payload fields. */
static inline uint8_t tp_get_u8(const uint8_t *p) { return p[0]; }
static inline uint16_t tp_get_u16(const uint8_t *p)
{
    return (uint16_t)(p[0] | ((uint16_t)p[1] << 8));
}
static inline uint32_t tp_get_u32(const uint8_t *p)
{
    return (uint32_t)tp_get_u16(p) | ((uint32_t)tp_get_u16(p + 2) << 16);
}
static inline void tp_put_u8(uint8_t *p, uint8_t v) { p[0] = v; }
static inline void tp_put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static inline void tp_put_u32(uint8_t *p, uint32_t v)
{
    tp_put_u16(p, (uint16_t)v);
    tp_put_u16(p + 2, (uint16_t)(v >> 16));
}

/* Messages: type, payload length, and per field its offset, TP_<MSG>_<FIELD>_GET(p) and
 * TP_<MSG>_<FIELD>_PUT(p, v), where p points at the payload. */

/* Hello, h2d, no payload, answered by HelloInfo */
#define TP_HELLO 0x01u
#define TP_HELLO_LEN 0u

/* SetValves, h2d, 1 byte, answered by Ack */
#define TP_SET_VALVES 0x02u
#define TP_SET_VALVES_LEN 1u
#define TP_SET_VALVES_MASK_OFFSET 0u /* u8 */
#define TP_SET_VALVES_MASK_GET(p) tp_get_u8((p) + TP_SET_VALVES_MASK_OFFSET)
#define TP_SET_VALVES_MASK_PUT(p, v) tp_put_u8((p) + TP_SET_VALVES_MASK_OFFSET, (v))

/* Status, h2d, no payload, answered by StatusInfo */
#define TP_STATUS 0x03u
#define TP_STATUS_LEN 0u

/* Config, h2d, 2 bytes, answered by Ack */
#define TP_CONFIG 0x04u
#define TP_CONFIG_LEN 2u
#define TP_CONFIG_DEADMAN_MS_OFFSET 0u /* u16 */
#define TP_CONFIG_DEADMAN_MS_GET(p) tp_get_u16((p) + TP_CONFIG_DEADMAN_MS_OFFSET)
#define TP_CONFIG_DEADMAN_MS_PUT(p, v) tp_put_u16((p) + TP_CONFIG_DEADMAN_MS_OFFSET, (v))

/* Estop, h2d, no payload, answered by Ack */
#define TP_ESTOP 0x05u
#define TP_ESTOP_LEN 0u

/* Clear, h2d, no payload, answered by Ack */
#define TP_CLEAR 0x06u
#define TP_CLEAR_LEN 0u

/* WdtTest, h2d, 2 bytes, answered by Ack */
#define TP_WDT_TEST 0x07u
#define TP_WDT_TEST_LEN 2u
#define TP_WDT_TEST_MAGIC_OFFSET 0u /* u16 */
#define TP_WDT_TEST_MAGIC_GET(p) tp_get_u16((p) + TP_WDT_TEST_MAGIC_OFFSET)
#define TP_WDT_TEST_MAGIC_PUT(p, v) tp_put_u16((p) + TP_WDT_TEST_MAGIC_OFFSET, (v))

/* Ack, d2h, 3 bytes */
#define TP_ACK 0x80u
#define TP_ACK_LEN 3u
#define TP_ACK_CMD_OFFSET 0u /* u8 */
#define TP_ACK_CMD_GET(p) tp_get_u8((p) + TP_ACK_CMD_OFFSET)
#define TP_ACK_CMD_PUT(p, v) tp_put_u8((p) + TP_ACK_CMD_OFFSET, (v))
#define TP_ACK_MASK_OFFSET 1u /* u8 */
#define TP_ACK_MASK_GET(p) tp_get_u8((p) + TP_ACK_MASK_OFFSET)
#define TP_ACK_MASK_PUT(p, v) tp_put_u8((p) + TP_ACK_MASK_OFFSET, (v))
#define TP_ACK_FAULTS_OFFSET 2u /* u8 */
#define TP_ACK_FAULTS_GET(p) tp_get_u8((p) + TP_ACK_FAULTS_OFFSET)
#define TP_ACK_FAULTS_PUT(p, v) tp_put_u8((p) + TP_ACK_FAULTS_OFFSET, (v))

/* HelloInfo, d2h, 13 bytes */
#define TP_HELLO_INFO 0x81u
#define TP_HELLO_INFO_LEN 13u
#define TP_HELLO_INFO_PROTOCOL_OFFSET 0u /* u8 */
#define TP_HELLO_INFO_PROTOCOL_GET(p) tp_get_u8((p) + TP_HELLO_INFO_PROTOCOL_OFFSET)
#define TP_HELLO_INFO_PROTOCOL_PUT(p, v) tp_put_u8((p) + TP_HELLO_INFO_PROTOCOL_OFFSET, (v))
#define TP_HELLO_INFO_FW_MAJOR_OFFSET 1u /* u8 */
#define TP_HELLO_INFO_FW_MAJOR_GET(p) tp_get_u8((p) + TP_HELLO_INFO_FW_MAJOR_OFFSET)
#define TP_HELLO_INFO_FW_MAJOR_PUT(p, v) tp_put_u8((p) + TP_HELLO_INFO_FW_MAJOR_OFFSET, (v))
#define TP_HELLO_INFO_FW_MINOR_OFFSET 2u /* u8 */
#define TP_HELLO_INFO_FW_MINOR_GET(p) tp_get_u8((p) + TP_HELLO_INFO_FW_MINOR_OFFSET)
#define TP_HELLO_INFO_FW_MINOR_PUT(p, v) tp_put_u8((p) + TP_HELLO_INFO_FW_MINOR_OFFSET, (v))
#define TP_HELLO_INFO_BOARD_OFFSET 3u /* u8 */
#define TP_HELLO_INFO_BOARD_GET(p) tp_get_u8((p) + TP_HELLO_INFO_BOARD_OFFSET)
#define TP_HELLO_INFO_BOARD_PUT(p, v) tp_put_u8((p) + TP_HELLO_INFO_BOARD_OFFSET, (v))
#define TP_HELLO_INFO_CHANNELS_OFFSET 4u /* u8 */
#define TP_HELLO_INFO_CHANNELS_GET(p) tp_get_u8((p) + TP_HELLO_INFO_CHANNELS_OFFSET)
#define TP_HELLO_INFO_CHANNELS_PUT(p, v) tp_put_u8((p) + TP_HELLO_INFO_CHANNELS_OFFSET, (v))
#define TP_HELLO_INFO_DEADMAN_MS_OFFSET 5u /* u16 */
#define TP_HELLO_INFO_DEADMAN_MS_GET(p) tp_get_u16((p) + TP_HELLO_INFO_DEADMAN_MS_OFFSET)
#define TP_HELLO_INFO_DEADMAN_MS_PUT(p, v) tp_put_u16((p) + TP_HELLO_INFO_DEADMAN_MS_OFFSET, (v))
#define TP_HELLO_INFO_RESET_CAUSE_OFFSET 7u /* u8 */
#define TP_HELLO_INFO_RESET_CAUSE_GET(p) tp_get_u8((p) + TP_HELLO_INFO_RESET_CAUSE_OFFSET)
#define TP_HELLO_INFO_RESET_CAUSE_PUT(p, v) tp_put_u8((p) + TP_HELLO_INFO_RESET_CAUSE_OFFSET, (v))
#define TP_HELLO_INFO_MCUSR_OFFSET 8u /* u8 */
#define TP_HELLO_INFO_MCUSR_GET(p) tp_get_u8((p) + TP_HELLO_INFO_MCUSR_OFFSET)
#define TP_HELLO_INFO_MCUSR_PUT(p, v) tp_put_u8((p) + TP_HELLO_INFO_MCUSR_OFFSET, (v))
#define TP_HELLO_INFO_DEFINITION_HASH_OFFSET 9u /* u32 */
#define TP_HELLO_INFO_DEFINITION_HASH_GET(p) tp_get_u32((p) + TP_HELLO_INFO_DEFINITION_HASH_OFFSET)
#define TP_HELLO_INFO_DEFINITION_HASH_PUT(p, v) tp_put_u32((p) + TP_HELLO_INFO_DEFINITION_HASH_OFFSET, (v))

/* StatusInfo, d2h, 18 bytes */
#define TP_STATUS_INFO 0x83u
#define TP_STATUS_INFO_LEN 18u
#define TP_STATUS_INFO_MASK_OFFSET 0u /* u8 */
#define TP_STATUS_INFO_MASK_GET(p) tp_get_u8((p) + TP_STATUS_INFO_MASK_OFFSET)
#define TP_STATUS_INFO_MASK_PUT(p, v) tp_put_u8((p) + TP_STATUS_INFO_MASK_OFFSET, (v))
#define TP_STATUS_INFO_FAULTS_OFFSET 1u /* u8 */
#define TP_STATUS_INFO_FAULTS_GET(p) tp_get_u8((p) + TP_STATUS_INFO_FAULTS_OFFSET)
#define TP_STATUS_INFO_FAULTS_PUT(p, v) tp_put_u8((p) + TP_STATUS_INFO_FAULTS_OFFSET, (v))
#define TP_STATUS_INFO_UPTIME_MS_OFFSET 2u /* u32 */
#define TP_STATUS_INFO_UPTIME_MS_GET(p) tp_get_u32((p) + TP_STATUS_INFO_UPTIME_MS_OFFSET)
#define TP_STATUS_INFO_UPTIME_MS_PUT(p, v) tp_put_u32((p) + TP_STATUS_INFO_UPTIME_MS_OFFSET, (v))
#define TP_STATUS_INFO_DEADMAN_MS_OFFSET 6u /* u16 */
#define TP_STATUS_INFO_DEADMAN_MS_GET(p) tp_get_u16((p) + TP_STATUS_INFO_DEADMAN_MS_OFFSET)
#define TP_STATUS_INFO_DEADMAN_MS_PUT(p, v) tp_put_u16((p) + TP_STATUS_INFO_DEADMAN_MS_OFFSET, (v))
#define TP_STATUS_INFO_RX_FRAMES_OFFSET 8u /* u16 */
#define TP_STATUS_INFO_RX_FRAMES_GET(p) tp_get_u16((p) + TP_STATUS_INFO_RX_FRAMES_OFFSET)
#define TP_STATUS_INFO_RX_FRAMES_PUT(p, v) tp_put_u16((p) + TP_STATUS_INFO_RX_FRAMES_OFFSET, (v))
#define TP_STATUS_INFO_CRC_ERRORS_OFFSET 10u /* u16 */
#define TP_STATUS_INFO_CRC_ERRORS_GET(p) tp_get_u16((p) + TP_STATUS_INFO_CRC_ERRORS_OFFSET)
#define TP_STATUS_INFO_CRC_ERRORS_PUT(p, v) tp_put_u16((p) + TP_STATUS_INFO_CRC_ERRORS_OFFSET, (v))
#define TP_STATUS_INFO_FRAMING_ERRORS_OFFSET 12u /* u16 */
#define TP_STATUS_INFO_FRAMING_ERRORS_GET(p) tp_get_u16((p) + TP_STATUS_INFO_FRAMING_ERRORS_OFFSET)
#define TP_STATUS_INFO_FRAMING_ERRORS_PUT(p, v) tp_put_u16((p) + TP_STATUS_INFO_FRAMING_ERRORS_OFFSET, (v))
#define TP_STATUS_INFO_OVERRUNS_OFFSET 14u /* u16 */
#define TP_STATUS_INFO_OVERRUNS_GET(p) tp_get_u16((p) + TP_STATUS_INFO_OVERRUNS_OFFSET)
#define TP_STATUS_INFO_OVERRUNS_PUT(p, v) tp_put_u16((p) + TP_STATUS_INFO_OVERRUNS_OFFSET, (v))
#define TP_STATUS_INFO_REJECTED_OFFSET 16u /* u16 */
#define TP_STATUS_INFO_REJECTED_GET(p) tp_get_u16((p) + TP_STATUS_INFO_REJECTED_OFFSET)
#define TP_STATUS_INFO_REJECTED_PUT(p, v) tp_put_u16((p) + TP_STATUS_INFO_REJECTED_OFFSET, (v))

/* Error, d2h, 3 bytes */
#define TP_ERROR 0xFFu
#define TP_ERROR_LEN 3u
#define TP_ERROR_CMD_OFFSET 0u /* u8 */
#define TP_ERROR_CMD_GET(p) tp_get_u8((p) + TP_ERROR_CMD_OFFSET)
#define TP_ERROR_CMD_PUT(p, v) tp_put_u8((p) + TP_ERROR_CMD_OFFSET, (v))
#define TP_ERROR_CODE_OFFSET 1u /* u8 */
#define TP_ERROR_CODE_GET(p) tp_get_u8((p) + TP_ERROR_CODE_OFFSET)
#define TP_ERROR_CODE_PUT(p, v) tp_put_u8((p) + TP_ERROR_CODE_OFFSET, (v))
#define TP_ERROR_DETAIL_OFFSET 2u /* u8 */
#define TP_ERROR_DETAIL_GET(p) tp_get_u8((p) + TP_ERROR_DETAIL_OFFSET)
#define TP_ERROR_DETAIL_PUT(p, v) tp_put_u8((p) + TP_ERROR_DETAIL_OFFSET, (v))

#define TP_MAX_REPLY_LEN 18u /* the longest reply, StatusInfo */

/* The payload length of command type t, or -1 when t is no command. */
static inline int tp_command_len(uint8_t t)
{
    switch (t) {
    case TP_HELLO:
        return TP_HELLO_LEN;
    case TP_SET_VALVES:
        return TP_SET_VALVES_LEN;
    case TP_STATUS:
        return TP_STATUS_LEN;
    case TP_CONFIG:
        return TP_CONFIG_LEN;
    case TP_ESTOP:
        return TP_ESTOP_LEN;
    case TP_CLEAR:
        return TP_CLEAR_LEN;
    case TP_WDT_TEST:
        return TP_WDT_TEST_LEN;
    default:
        return -1;
    }
}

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

/* Board ids reported by HELLO. */
#define TP_BOARD_UNO 1u

/* Shared constants. */
#define TP_CHANNELS 8u
#define TP_DEADMAN_DEFAULT_MS 500u
#define TP_DEADMAN_MIN_MS 50u
#define TP_DEADMAN_MAX_MS 2000u
#define TP_WDT_TEST_MAGIC 0xDEADu

/* Hash of the message definitions (FNV-1a 32 of TP_DEFINITION_TEXT), sent by HELLO so a
 * host built against other definitions refuses to talk. */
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
