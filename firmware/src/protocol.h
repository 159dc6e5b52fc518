/* Wire format host <-> Arduino: mirrors led_tx/protocol.py (the one place of the format).
 * tests/led/test_protocol.py reads this file and checks every value against the Python side,
 * and the emulator tests exchange real packets with the firmware built from it. */
#ifndef LED_FW_PROTOCOL_H
#define LED_FW_PROTOCOL_H

#define PROTOCOL_VERSION 1
#define FW_VERSION_MAJOR 1
#define FW_VERSION_MINOR 1

#define LED_COUNT 144
/* type + seq + a full frame + CRC-16 */
#define MAX_PACKET_BYTES (2 + 3 * LED_COUNT + 2)

/* host -> Arduino */
#define PT_PING 0x01
#define PT_STATS_REQUEST 0x02
#define PT_FULL_FRAME 0x10
#define PT_COMPACT_FRAME 0x11
#define PT_BRIGHTNESS 0x12
#define PT_TIMEOUT 0x13
/* Arduino -> host */
#define PT_BANNER 0x80
#define PT_ACK 0x81
#define PT_NAK 0x82
#define PT_STATS 0x83

/* NAK reasons */
#define NAK_CRC 1
#define NAK_LENGTH 2
#define NAK_OVERFLOW 3
#define NAK_UNKNOWN_TYPE 4
#define NAK_FRAMING 5
#define NAK_BAD_VALUE 6
/* no delimiter before the line stayed quiet for PACKET_IDLE_MS (no byte lost: bytes lost
 * first are OVERFLOW or FRAMING) */
#define NAK_INCOMPLETE 7

/* A packet still open when the line has been quiet this long is answered (NAK) and dropped. */
#define PACKET_IDLE_MS 2

#define BANNER_PAYLOAD_BYTES 10
#define STATS_PAYLOAD_BYTES 10

#define TIMEOUT_MS_MIN 10
#define TIMEOUT_MS_MAX 60000

#endif
