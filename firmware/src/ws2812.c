/* Cycle-exact WS2812B output for a 16 MHz AVR.
 *
 * Every bit takes exactly 20 cycles (1.25 us). A bit starts with the line high; a 0 drops it
 * after 6 cycles (T0H 375 ns, datasheet 400 +-150 ns), a 1 after 13 cycles (T1H 812 ns,
 * datasheet 800 +-150 ns). The eight bits of a byte are unrolled so that the next byte is
 * fetched inside the last bit's idle cycles: byte boundaries do not stretch the bit period.
 * Cycle counts are given per instruction as (start cycle within the bit). */
#include <avr/io.h>
#include "config.h"
#include "ws2812.h"

#define NOP2 "rjmp .+0\n\t" /* two cycles in one word */

#define BIT(k)                                                  \
    "out %[port], %[hi]\n\t" /* 0: rise */                      \
    NOP2                     /* 1-2 */                          \
    NOP2                     /* 3-4 */                          \
    "sbrs %[b], " #k "\n\t"  /* 5: skips the next out if 1 */   \
    "out %[port], %[lo]\n\t" /* 6: fall of a 0 */               \
    NOP2 NOP2 NOP2           /* 7-12 */                         \
    "out %[port], %[lo]\n\t" /* 13: fall of a 1 */              \
    NOP2 NOP2 NOP2           /* 14-19 */

void ws2812_send(const uint8_t *data, uint16_t nbytes)
{
    uint8_t sreg = SREG;
    uint8_t hi, lo, b, nb;
    __asm__ __volatile__("cli" ::: "memory");
    hi = LED_PORT | (uint8_t)(1u << LED_BIT);
    lo = LED_PORT & (uint8_t)~(1u << LED_BIT);
    b = *data++;
    __asm__ __volatile__(
        "1:\n\t"
        BIT(7) BIT(6) BIT(5) BIT(4) BIT(3) BIT(2) BIT(1)
        "out %[port], %[hi]\n\t"   /* 0: rise of bit 0 */
        "ld %[nb], %a[ptr]+\n\t"   /* 1-2: next byte */
        NOP2                       /* 3-4 */
        "sbrs %[b], 0\n\t"         /* 5 */
        "out %[port], %[lo]\n\t"   /* 6 */
        "sbiw %[cnt], 1\n\t"       /* 7-8: Z flag for the brne below */
        "mov %[b], %[nb]\n\t"      /* 9 */
        "nop\n\t" NOP2             /* 10-12 */
        "out %[port], %[lo]\n\t"   /* 13 */
        NOP2 "nop\n\t"             /* 14-16 */
        "breq 2f\n\t"              /* 17: brne cannot reach back over 8 unrolled bits */
        "rjmp 1b\n\t"              /* 18-19 */
        "2:\n\t"
        : [b] "+r"(b), [nb] "=&r"(nb), [ptr] "+e"(data), [cnt] "+w"(nbytes)
        : [port] "I"(_SFR_IO_ADDR(LED_PORT)), [hi] "r"(hi), [lo] "r"(lo)
        : "memory");
    SREG = sreg;
}
