/*
 * lh_wire.h - the one declaration of what the boards send to the host.
 *
 * Read by the firmware (C), by the host decoder binding, and by the twin, which writes exactly
 * these bytes.  The byte-level table lives in firmware/WIRE.md; keep the two in step.
 *
 * Everything on the wire is little-endian (the Cortex-M4 is little-endian, so the records
 * are written straight from memory on the board; the host packs them explicitly).
 */
#ifndef LH_WIRE_H
#define LH_WIRE_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* ---- capture timer of both boards ------------------------------------------------------
 * STM32F407 at SYSCLK 168 MHz, APB1 at 42 MHz; timers on APB1 run at 2 x PCLK1 = 84 MHz
 * (RM0090 section 7.2, "timer clock frequencies").  TIM2 and TIM5 are the 32-bit timers
 * (RM0090 section 18).  The counter wraps every 2^32 / 84 MHz = 51.1 s; every difference of
 * two timestamps is taken modulo 2^LH_BOARD_COUNTER_BITS. */
#define LH_BOARD_TICK_HZ 84000000u
#define LH_BOARD_COUNTER_BITS 32u

/* Channels on the wire: the expanded core board has 5 nodes x 3 photodiodes = 15 (paper,
 * section III); the hardware stack uses channels 0..2.  A channel number is a photodiode
 * input of the board, never a node or photodiode name: the rig file maps them. */
#define LH_BOARD_MAX_CHANNELS 16u

/* Serial link of the hardware stack (USART1 -> FT232H -> USB), 8N1: the board sends at this
 * rate and the host's serial reader opens the port at it.  USART1 runs on APB2 = 84 MHz and
 * with OVER8 = 0 BRR = f_PCLK2 / baud (RM0090 section 30.3.4): 2 Mbaud is BRR = 42 exactly
 * (no rate error); the FT232H takes up to 12 Mbaud (FT232H datasheet, section 4.2). */
#define LH_UART_BAUD 2000000u

/* ---- pulse record -----------------------------------------------------------------------
 * One photodiode pulse: the rising edge and the width, as the capture ISR records them when
 * the falling edge arrives (so records are in falling-edge order, not rising-edge order). */
typedef struct {
    uint32_t rise;    /* timer ticks at the rising edge (wrapping counter) */
    uint16_t width;   /* ticks from rising to falling edge; LH_PULSE_WIDTH_MAX if longer */
    uint8_t channel;  /* photodiode input, 0 .. LH_BOARD_MAX_CHANNELS-1 */
    uint8_t flags;    /* LH_PULSE_F_* */
} lh_pulse_t;

#define LH_PULSE_RECORD_SIZE 8u
#define LH_PULSE_WIDTH_MAX 0xFFFFu      /* 780 us at 84 MHz: far longer than any sync (< 140 us) */
#define LH_PULSE_F_WIDTH_SATURATED 0x01u /* the pulse was longer than LH_PULSE_WIDTH_MAX ticks */

/* ---- frames -----------------------------------------------------------------------------
 * A frame on the wire is 0x00, COBS(header | payload | crc32), 0x00.
 * COBS (Cheshire & Baker, IEEE/ACM ToN 1999) removes every zero from the body, so a reader
 * resynchronises on the next 0x00 after any corruption.
 *
 *   header:  u8 version (LH_WIRE_VERSION), u8 type (LH_FRAME_*), u16 seq, u16 payload_len
 *   payload: payload_len bytes, layout by type (see WIRE.md)
 *   crc32:   IEEE 802.3 / zlib CRC-32 (reflected 0xEDB88320, init and xor-out 0xFFFFFFFF)
 *            over header and payload
 *
 * seq counts frames of one sender (board or host tool), wrapping at 2^16: the reader counts
 * the frames lost between two it received. */
#define LH_WIRE_VERSION 1u
#define LH_WIRE_HEADER_SIZE 6u
#define LH_WIRE_CRC_SIZE 4u
#define LH_WIRE_MAX_PAYLOAD 1024u
#define LH_WIRE_MAX_BODY (LH_WIRE_HEADER_SIZE + LH_WIRE_MAX_PAYLOAD + LH_WIRE_CRC_SIZE)
/* COBS adds one byte per 254 and one overhead byte; plus the two delimiters. */
#define LH_WIRE_MAX_ENCODED (LH_WIRE_MAX_BODY + LH_WIRE_MAX_BODY / 254u + 3u)

enum {
    LH_FRAME_PULSES = 0x01,  /* payload: n x lh_pulse_t (8 bytes each), n = payload_len / 8 */
    LH_FRAME_ANGLES = 0x02,  /* payload: one decoded measurement frame (lh_frame_t, WIRE.md) */
    LH_FRAME_STATUS = 0x03,  /* payload: board counters (lh_board_status_t) */
    LH_FRAME_OOTX = 0x04,    /* payload: u8 station, then the raw OOTX payload bytes */
    LH_FRAME_META = 0x10,    /* payload: UTF-8 JSON written by a host tool (never a board):
                              * rig, stations, source; one per capture, first */
};

/* Board counters, sent in a LH_FRAME_STATUS frame about once a second and at stop. */
typedef struct {
    uint32_t uptime_ticks;     /* capture timer at the time of sending */
    uint32_t pulses_captured;  /* edges paired into pulse records */
    uint32_t ring_overflows;   /* pulse records dropped because the ring was full */
    uint32_t frames_sent;      /* frames handed to the output path */
    uint32_t output_drops;     /* frames dropped because the output path was busy */
} lh_board_status_t;

#define LH_BOARD_STATUS_SIZE 20u

#ifdef __cplusplus
}
#endif

#endif /* LH_WIRE_H */
