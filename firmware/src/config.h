/* Build-time settings; each can be overridden from make, e.g. make BAUD=2000000. */
#ifndef LED_FW_CONFIG_H
#define LED_FW_CONFIG_H

#ifndef F_CPU
#define F_CPU 16000000UL
#endif

/* 1 Mbaud: UBRR0 = 1 with U2X, exact at 16 MHz (docs/led_tx.md: why not 2 Mbaud). */
#ifndef BAUD
#define BAUD 1000000UL
#endif

/* LEDs off after this long without a frame (ms); the host may change it at run time. */
#ifndef SILENCE_TIMEOUT_MS
#define SILENCE_TIMEOUT_MS 1000
#endif

/* Hard current cap of the firmware, a backstop behind the host's own cap (mA). */
#ifndef CURRENT_BUDGET_MA
#define CURRENT_BUDGET_MA 2000
#endif
/* Current model of led_tx/power.py: 20 mA per colour channel at 255, 1 mA quiescent per LED. */
#define MA_PER_CHANNEL 20
#define IDLE_MA_PER_LED 1

/* WS2812B data on PD6 (Arduino digital pin 6). */
#define LED_DDR DDRD
#define LED_PORT PORTD
#define LED_BIT 6

#endif
