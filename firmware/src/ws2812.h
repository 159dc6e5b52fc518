#ifndef LED_FW_WS2812_H
#define LED_FW_WS2812_H
#include <stdint.h>

/* Clock out nbytes (> 0) of GRB data on the LED pin, most significant bit first.
 * Interrupts are off for the whole transfer (about 4.3 ms for 144 LEDs): any UART byte that
 * arrives meanwhile would be lost, which the protocol's flow control rules out.
 * Reads one byte past the end of data (discarded). */
void ws2812_send(const uint8_t *data, uint16_t nbytes);

#endif
