/* LED panel firmware for the Arduino UNO (ATmega328P, 16 MHz): frames from the companion
 * computer over USB serial, out to 144 WS2812B LEDs.
 *
 * Receive: the RX interrupt only moves bytes into a ring; the main loop COBS-decodes them into
 * the packet buffer while they arrive and keeps the CRC running, so a packet is ready to act on
 * as soon as its delimiter is in.
 * Flow control: exactly one reply per packet. A frame's ACK goes out only after the frame has
 * been clocked out (interrupts were off meanwhile), so the host never sends into the window in
 * which the single-byte UART would lose data. See led_tx/protocol.py.
 * Safe states: all LEDs off at power-up/reset (including watchdog resets), after the silence
 * timeout, and every frame limited to the current budget. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <stdint.h>
#include <string.h>
#include <avr/pgmspace.h>
#include <util/crc16.h>

#include "config.h"
#include "protocol.h"
#include "ws2812.h"

#if BAUD == 1000000UL
#define UBRR_VALUE 1
#elif BAUD == 2000000UL
#define UBRR_VALUE 0
#elif BAUD == 500000UL
#define UBRR_VALUE 3
#else
#error "BAUD must be 500000, 1000000 or 2000000 (exact at 16 MHz with U2X)"
#endif

/* Timer1 at clk/64: one tick is 4 us, it wraps after 262 ms (the main loop polls far faster). */
#define TICKS_PER_MS 250UL
/* Latch: line low >= 280 us. A difference of d ticks means more than (d - 1) * 4 us passed. */
#define LATCH_TICKS 72u

#define FRAME_BYTES (3 * LED_COUNT)
/* Line quiet for this long inside a packet: the packet is over (2 ms, 200 bytes at 1 Mbaud). */
#define RX_IDLE_TICKS (PACKET_IDLE_MS * TICKS_PER_MS)
/* Largest sum of all channel values (0..255) within the current budget, after the LEDs'
 * quiescent current: the same bound led_tx.power.cap_current keeps to. */
#define BUDGET_SUM \
    ((uint32_t)(CURRENT_BUDGET_MA - LED_COUNT * IDLE_MA_PER_LED) * 255UL / MA_PER_CHANNEL)
#if CURRENT_BUDGET_MA <= LED_COUNT * IDLE_MA_PER_LED
#error "CURRENT_BUDGET_MA must exceed the LEDs' quiescent current"
#endif

static uint8_t reset_flags __attribute__((section(".noinit")));

/* After a watchdog reset the watchdog stays on with its shortest period: turn it off before
 * the C runtime spends time initialising memory. */
void early_init(void) __attribute__((naked, used, section(".init3")));
void early_init(void)
{
    reset_flags = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

/* Not static: the assembler interrupt below refers to them by name. */
volatile uint8_t rx_ring[256] __attribute__((used));
volatile uint8_t rx_head __attribute__((used));
volatile uint8_t rx_tail __attribute__((used));
/* UART status bits (DOR0, FE0) seen, or 0x80 when the ring overflowed; cleared per packet. */
volatile uint8_t rx_errors __attribute__((used));

/* Store one received byte in the ring. In assembler because it runs for every byte: about 55
 * cycles with the interrupt response, where gcc's C saves ten registers and takes 72; at
 * 2 Mbaud a byte lasts 80 cycles and the main loop needs the rest. The slot at rx_head is
 * always free (the ring is full at head + 1 == tail), so the byte is stored before the check. */
ISR(USART_RX_vect, ISR_NAKED)
{
    __asm__ __volatile__(
        "push r24\n\t"
        "in r24, __SREG__\n\t"
        "push r24\n\t"
        "push r25\n\t"
        "push r30\n\t"
        "push r31\n\t"
        "lds r25, %[ucsra]\n\t"
        "andi r25, %[errmask]\n\t"
        "breq 1f\n\t"
        "lds r24, rx_errors\n\t"
        "or r24, r25\n\t"
        "sts rx_errors, r24\n\t"
        "1:\n\t"
        "lds r24, %[udr]\n\t"
        "lds r30, rx_head\n\t"
        "mov r25, r30\n\t"
        "ldi r31, 0\n\t"
        "subi r30, lo8(-(rx_ring))\n\t"
        "sbci r31, hi8(-(rx_ring))\n\t"
        "st Z, r24\n\t"
        "inc r25\n\t"
        "lds r24, rx_tail\n\t"
        "cp r25, r24\n\t"
        "breq 3f\n\t"
        "sts rx_head, r25\n\t"
        "2:\n\t"
        "pop r31\n\t"
        "pop r30\n\t"
        "pop r25\n\t"
        "pop r24\n\t"
        "out __SREG__, r24\n\t"
        "pop r24\n\t"
        "reti\n\t"
        "3:\n\t"
        "lds r24, rx_errors\n\t"
        "ori r24, 0x80\n\t"
        "sts rx_errors, r24\n\t"
        "rjmp 2b\n\t"
        :
        : [ucsra] "n"(_SFR_MEM_ADDR(UCSR0A)), [udr] "n"(_SFR_MEM_ADDR(UDR0)),
          [errmask] "M"((1 << DOR0) | (1 << FE0)));
}

static uint8_t pkt[MAX_PACKET_BYTES];
static uint16_t pkt_len;
static uint16_t pkt_crc;
/* COBS decoder state between rx_drain calls */
static uint8_t cobs_code;      /* code byte of the current block, 0 before the first */
static uint8_t cobs_left;      /* data bytes left in the current block */
static uint8_t pkt_overflow;   /* more decoded bytes than pkt holds */

static uint8_t frame[FRAME_BYTES + 1]; /* GRB as sent to the LEDs; +1: ws2812_send reads ahead */

static uint8_t brightness = 255;
static uint32_t timeout_ticks = SILENCE_TIMEOUT_MS * TICKS_PER_MS;
static uint16_t timeout_ms = SILENCE_TIMEOUT_MS;

static uint32_t ticks;          /* Timer1 ticks since boot, extended to 32 bits */
static uint16_t ticks_last;
static uint32_t last_frame_ticks;
static uint16_t latch_start;
static uint8_t dark = 1;

static uint32_t stat_frames;
static uint16_t stat_naks;
static uint16_t stat_uart_errors;
static uint16_t stat_timeouts;

static void tick_update(void)
{
    uint16_t now = TCNT1;
    ticks += (uint16_t)(now - ticks_last);
    ticks_last = now;
}

static void uart_put(uint8_t c)
{
    while (!(UCSR0A & (1 << UDRE0)))
        ;
    UDR0 = c;
}

/* COBS-encode and send one reply (replies are far shorter than a 254-byte block). */
static void send_packet(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t n)
{
    uint8_t raw[2 + 10 + 2];
    uint8_t len = 0, i;
    uint16_t crc = 0;
    raw[len++] = type;
    raw[len++] = seq;
    for (i = 0; i < n; i++)
        raw[len++] = payload[i];
    for (i = 0; i < len; i++)
        crc = _crc_xmodem_update(crc, raw[i]);
    raw[len++] = (uint8_t)(crc >> 8);
    raw[len++] = (uint8_t)crc;

    uint8_t start = 0;
    while (start <= len) {
        uint8_t end = start;
        while (end < len && raw[end] != 0)
            end++;
        uart_put((uint8_t)(end - start + 1));
        for (i = start; i < end; i++)
            uart_put(raw[i]);
        start = (uint8_t)(end + 1);
    }
    uart_put(0);
}

static void send_ack(uint8_t seq, uint8_t applied)
{
    send_packet(PT_ACK, seq, &applied, 1);
}

static void send_nak(uint8_t seq, uint8_t reason)
{
    stat_naks++;
    send_packet(PT_NAK, seq, &reason, 1);
}

static void send_banner(void)
{
    uint8_t p[BANNER_PAYLOAD_BYTES];
    p[0] = PROTOCOL_VERSION;
    p[1] = FW_VERSION_MAJOR;
    p[2] = FW_VERSION_MINOR;
    p[3] = (uint8_t)(LED_COUNT >> 8);
    p[4] = (uint8_t)LED_COUNT;
    p[5] = reset_flags & 0x0F;
    p[6] = (uint8_t)(timeout_ms >> 8);
    p[7] = (uint8_t)timeout_ms;
    p[8] = (uint8_t)(CURRENT_BUDGET_MA >> 8);
    p[9] = (uint8_t)CURRENT_BUDGET_MA;
    send_packet(PT_BANNER, 0, p, sizeof p);
}

static void send_stats(uint8_t seq)
{
    uint8_t p[STATS_PAYLOAD_BYTES];
    p[0] = (uint8_t)(stat_frames >> 24);
    p[1] = (uint8_t)(stat_frames >> 16);
    p[2] = (uint8_t)(stat_frames >> 8);
    p[3] = (uint8_t)stat_frames;
    p[4] = (uint8_t)(stat_naks >> 8);
    p[5] = (uint8_t)stat_naks;
    p[6] = (uint8_t)(stat_uart_errors >> 8);
    p[7] = (uint8_t)stat_uart_errors;
    p[8] = (uint8_t)(stat_timeouts >> 8);
    p[9] = (uint8_t)stat_timeouts;
    send_packet(PT_STATS, seq, p, sizeof p);
}

/* Clock the frame buffer out, once the previous latch has passed. */
static void show(void)
{
    while ((uint16_t)(TCNT1 - latch_start) < LATCH_TICKS)
        ;
    ws2812_send(frame, FRAME_BYTES);
    latch_start = TCNT1;
    tick_update();
    last_frame_ticks = ticks;
}

static void show_off(void)
{
    memset(frame, 0, sizeof frame);
    show();
    dark = 1;
}

/* Scale n (0..255) of a frame whose channel values add up to sum: every channel v is shown as
 * (v * (n + 1)) >> 8, so 255 and only 255 leaves the frame as sent. n is the brightness
 * setting, or lower when that would exceed the current budget: the ACK reports it. The
 * shown sum is at most (sum * (n + 1)) >> 8 (a sum of floors), which is kept to BUDGET_SUM. */
static uint8_t frame_scale(uint32_t sum)
{
    uint8_t n = brightness;
    if (((sum * (n + 1u)) >> 8) > BUDGET_SUM) {
        /* s < n + 1 <= 256 here, and (sum * s) >> 8 <= BUDGET_SUM */
        uint16_t s = (uint16_t)((BUDGET_SUM << 8) / sum);
        n = s ? (uint8_t)(s - 1) : 0; /* n = 0 shows every channel as 0 */
    }
    return n;
}

/* Scale the frame buffer in place (n < 255: n + 1 fits a byte, one 8x8 multiply per byte). */
static void scale_frame(uint8_t n)
{
    uint8_t s = (uint8_t)(n + 1);
    uint8_t *p = frame;
    for (uint16_t k = FRAME_BYTES; k; k--, p++)
        *p = (uint8_t)(((uint16_t)*p * s) >> 8);
}

static void frame_done(uint8_t seq, uint32_t sum)
{
    uint8_t n = frame_scale(sum);
    if (n != 255)
        scale_frame(n);
    show();
    dark = 0;
    stat_frames++;
    send_ack(seq, n);
}

static void frame_full(uint8_t seq, const uint8_t *p, uint16_t n)
{
    if (n != FRAME_BYTES) {
        send_nak(seq, NAK_LENGTH);
        return;
    }
    uint32_t sum = 0;
    uint8_t *dst = frame;
    for (uint8_t led = LED_COUNT; led; led--) {
        uint8_t r = *p++, g = *p++, b = *p++;
        *dst++ = g;
        *dst++ = r;
        *dst++ = b;
        sum += (uint16_t)r + g + b;
    }
    frame_done(seq, sum);
}

/* One bit per LED, the OOK case: both colours live in registers, so a LED costs a test and
 * three stores (about 15 cycles; a table lookup per LED costs four times that on the AVR). */
static uint8_t expand1(const uint8_t *idx, const uint8_t *grb)
{
    uint8_t g0 = grb[0], r0 = grb[1], b0 = grb[2], g1 = grb[3], r1 = grb[4], b1 = grb[5];
    uint8_t *dst = frame;
    uint8_t ones = 0;
    for (uint8_t k = LED_COUNT / 8; k; k--) {
        uint8_t b = *idx++;
        for (uint8_t j = 8; j; j--) {
            if (b & 0x80) {
                *dst++ = g1;
                *dst++ = r1;
                *dst++ = b1;
                ones++;
            } else {
                *dst++ = g0;
                *dst++ = r0;
                *dst++ = b0;
            }
            b <<= 1;
        }
    }
    return ones;
}

/* 2 or 4 bits per LED: palette lookup per LED. */
static uint32_t expand_n(const uint8_t *idx, const uint8_t *grb, const uint16_t *weight,
                         uint8_t bpl)
{
    uint32_t sum = 0;
    uint8_t *dst = frame;
    uint8_t left = 0, b = 0, v;
    for (uint8_t led = LED_COUNT; led; led--) {
        if (!left) {
            b = *idx++;
            left = 8;
        }
        if (bpl == 2) {
            v = b >> 6;
            b <<= 2;
            left -= 2;
        } else {
            v = b >> 4;
            b <<= 4;
            left -= 4;
        }
        const uint8_t *c = grb + 3 * v;
        *dst++ = c[0];
        *dst++ = c[1];
        *dst++ = c[2];
        sum += weight[v];
    }
    return sum;
}

/* One pass: palette index of each LED (constant shifts only: the AVR shifts one bit per
 * cycle), its GRB colour into the frame, and the channel sum for the current cap.
 * LED_COUNT is a multiple of 8, so index bytes hold whole LEDs for every bpl. */
static void frame_compact(uint8_t seq, const uint8_t *p, uint16_t n)
{
    uint8_t grb[16 * 3];
    uint16_t weight[16];
    uint8_t bpl, colours, i;
    if (n < 1) {
        send_nak(seq, NAK_LENGTH);
        return;
    }
    bpl = p[0];
    if (bpl != 1 && bpl != 2 && bpl != 4) {
        send_nak(seq, NAK_BAD_VALUE);
        return;
    }
    colours = (uint8_t)(1u << bpl);
    const uint8_t *pal = p + 1;
    const uint8_t *idx = pal + 3u * colours;
    if (n != 1u + 3u * colours + (LED_COUNT * (uint16_t)bpl + 7u) / 8u) {
        send_nak(seq, NAK_LENGTH);
        return;
    }
    for (i = 0; i < colours; i++) {
        grb[3 * i] = pal[3 * i + 1];
        grb[3 * i + 1] = pal[3 * i];
        grb[3 * i + 2] = pal[3 * i + 2];
        weight[i] = (uint16_t)pal[3 * i] + pal[3 * i + 1] + pal[3 * i + 2];
    }
    uint32_t sum;
    if (bpl == 1) {
        uint8_t ones = expand1(idx, grb);
        sum = (uint32_t)ones * weight[1] + (uint32_t)(LED_COUNT - ones) * weight[0];
    } else {
        sum = expand_n(idx, grb, weight, bpl);
    }
    frame_done(seq, sum);
}

/* Answer the packet received so far: at its delimiter (delimited = 1), or once the line has
 * been quiet for RX_IDLE_TICKS inside it (0). */
static void handle_packet(uint8_t delimited)
{
    uint8_t errors;
    cli();
    errors = rx_errors;
    rx_errors = 0;
    sei();
    uint8_t seq = pkt_len >= 2 ? pkt[1] : 0;
    uint8_t bad_cobs = cobs_left != 0;
    uint8_t overflow = pkt_overflow;
    uint16_t len = pkt_len;
    uint16_t crc = pkt_crc;

    pkt_len = 0;
    pkt_crc = 0;
    cobs_code = 0;
    cobs_left = 0;
    pkt_overflow = 0;

    if (errors) {
        stat_uart_errors++;
        send_nak(seq, (errors & (1 << FE0)) ? NAK_FRAMING : NAK_OVERFLOW);
        return;
    }
    if (overflow) {
        send_nak(seq, NAK_OVERFLOW);
        return;
    }
    if (!delimited) {
        send_nak(seq, NAK_INCOMPLETE);
        return;
    }
    if (bad_cobs) {
        send_nak(seq, NAK_FRAMING);
        return;
    }
    if (len < 4) {
        send_nak(seq, NAK_LENGTH);
        return;
    }
    /* the running CRC also covered the two CRC bytes: XMODEM then leaves 0 */
    if (crc != 0) {
        send_nak(seq, NAK_CRC);
        return;
    }
    const uint8_t *payload = pkt + 2;
    uint16_t n = len - 4;
    switch (pkt[0]) {
    case PT_FULL_FRAME:
        frame_full(seq, payload, n);
        break;
    case PT_COMPACT_FRAME:
        frame_compact(seq, payload, n);
        break;
    case PT_BRIGHTNESS:
        if (n != 1) {
            send_nak(seq, NAK_LENGTH);
            break;
        }
        brightness = payload[0];
        send_ack(seq, brightness);
        break;
    case PT_TIMEOUT: {
        if (n != 2) {
            send_nak(seq, NAK_LENGTH);
            break;
        }
        uint16_t ms = (uint16_t)((payload[0] << 8) | payload[1]);
        if (ms < TIMEOUT_MS_MIN || ms > TIMEOUT_MS_MAX) {
            send_nak(seq, NAK_BAD_VALUE);
            break;
        }
        timeout_ms = ms;
        timeout_ticks = (uint32_t)ms * TICKS_PER_MS;
        send_ack(seq, 255);
        break;
    }
    case PT_PING:
        if (n != 0) {
            send_nak(seq, NAK_LENGTH);
            break;
        }
        send_ack(seq, brightness);
        break;
    case PT_STATS_REQUEST:
        if (n != 0) {
            send_nak(seq, NAK_LENGTH);
            break;
        }
        send_stats(seq);
        break;
#ifdef TEST_HOOKS
    case 0x7E: /* test builds only: stop kicking the watchdog */
        for (;;)
            ;
#endif
    default:
        send_nak(seq, NAK_UNKNOWN_TYPE);
        break;
    }
}

/* CRC-16/XMODEM by table (512 bytes of flash): a third fewer cycles per received byte than
 * the bitwise _crc_xmodem_update, which the receive path at 2 Mbaud needs. */
static const uint16_t crc_table[256] PROGMEM = {
#define C1(x) (uint16_t)(((x) & 0x8000) ? (((x) << 1) ^ 0x1021) : ((x) << 1))
#define C8(x) C1(C1(C1(C1(C1(C1(C1(C1((uint16_t)(x) << 8))))))))
#define R4(b) C8(b), C8(b + 1), C8(b + 2), C8(b + 3)
#define R16(b) R4(b), R4(b + 4), R4(b + 8), R4(b + 12)
    R16(0), R16(16), R16(32), R16(48), R16(64), R16(80), R16(96), R16(112),
    R16(128), R16(144), R16(160), R16(176), R16(192), R16(208), R16(224), R16(240),
};

static inline uint16_t crc_update(uint16_t crc, uint8_t c)
{
    return (uint16_t)(crc << 8) ^ pgm_read_word(&crc_table[(uint8_t)(crc >> 8) ^ c]);
}

/* Take every byte the ring holds: COBS-decode it into pkt with the CRC running, and answer a
 * packet at its delimiter. The decoder state is kept in locals (registers) while the loop runs:
 * at 2 Mbaud a byte lasts 80 cycles and the RX interrupt takes 55 of them. A delimiter outside
 * a packet is not a packet: no reply, and a few cycles, so a line full of them cannot fill the
 * ring at any baud rate. Returns 1 if any byte was taken. */
static uint8_t rx_drain(void)
{
    uint8_t t = rx_tail;
    if (t == rx_head)
        return 0;
    uint8_t code = cobs_code; /* code byte of the current block, 0 before the first */
    uint8_t left = cobs_left; /* data bytes left in the current block */
    uint8_t overflow = pkt_overflow;
    uint16_t len = pkt_len;
    uint16_t crc = pkt_crc;
#define EMIT(x)                                                                                \
    do {                                                                                       \
        if (len < MAX_PACKET_BYTES) {                                                          \
            pkt[len++] = (x);                                                                  \
            crc = crc_update(crc, (x));                                                        \
        } else                                                                                 \
            overflow = 1;                                                                      \
    } while (0)
    do {
        uint8_t c = rx_ring[t];
        rx_tail = ++t;
        if (c == 0) {
            if (code == 0)
                continue; /* a bare delimiter */
            cobs_code = code;
            cobs_left = left;
            pkt_overflow = overflow;
            pkt_len = len;
            pkt_crc = crc;
            handle_packet(1);
            code = left = overflow = 0;
            len = crc = 0;
        } else if (left == 0) {
            /* a new block: the previous one ended in an implied zero unless it was a full one */
            if (code != 0 && code != 0xFF)
                EMIT(0);
            code = c;
            left = (uint8_t)(c - 1);
        } else {
            EMIT(c);
            left--;
        }
    } while (t != rx_head);
#undef EMIT
    cobs_code = code;
    cobs_left = left;
    pkt_overflow = overflow;
    pkt_len = len;
    pkt_crc = crc;
    return 1;
}

int main(void)
{
    LED_PORT &= (uint8_t)~(1u << LED_BIT);
    LED_DDR |= (uint8_t)(1u << LED_BIT);

    TCCR1A = 0;
    TCCR1B = (1 << CS11) | (1 << CS10);
    latch_start = TCNT1;
    show_off();

    /* U2X must be set before UBRR0L is written (simavr derives the bit time on that write) */
    UCSR0A = (1 << U2X0);
    UBRR0H = 0;
    UBRR0L = UBRR_VALUE;
    UCSR0C = (1 << UCSZ01) | (1 << UCSZ00);
    UCSR0B = (1 << RXEN0) | (1 << TXEN0) | (1 << RXCIE0);

    wdt_enable(WDTO_250MS);
    sei();
    send_banner();

    uint32_t last_rx_ticks = 0;
    for (;;) {
        wdt_reset();
        uint8_t got = rx_drain();
        tick_update();
        if (got)
            last_rx_ticks = ticks;
        /* The line has gone quiet inside a packet (cut off, or its delimiter was among lost
         * bytes), or bytes were lost between packets: answer now, so the host learns of it
         * before it sends again, instead of waiting for a delimiter that may never come. */
        else if ((cobs_code != 0 || rx_errors) &&
                 (uint32_t)(ticks - last_rx_ticks) >= RX_IDLE_TICKS)
            handle_packet(0);
        if (!dark && (uint32_t)(ticks - last_frame_ticks) >= timeout_ticks) {
            show_off();
            stat_timeouts++;
        }
    }
}
