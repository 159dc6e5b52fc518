# Arduino UNO LED firmware (ATmega328P, 16 MHz) and its simavr test harness.
#   make -C firmware            ELF + HEX in firmware/build/, flash/SRAM use printed; harness too
#   make -C firmware flash PORT=/dev/ttyACM0
# Settings (see src/config.h): BAUD, SILENCE_TIMEOUT_MS, CURRENT_BUDGET_MA.
MCU      := atmega328p
F_CPU    := 16000000UL
BAUD     ?= 1000000UL
SILENCE_TIMEOUT_MS ?= 1000
CURRENT_BUDGET_MA  ?= 2000
PORT     ?= /dev/ttyACM0
BUILD    ?= build

CC       := avr-gcc
OBJCOPY  := avr-objcopy
SIZE     := avr-size
CFLAGS   := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DBAUD=$(BAUD) \
            -DSILENCE_TIMEOUT_MS=$(SILENCE_TIMEOUT_MS) -DCURRENT_BUDGET_MA=$(CURRENT_BUDGET_MA) \
            -O2 -std=gnu99 -Wall -Wextra -Werror -ffunction-sections -fdata-sections
# TEST_HOOKS=1 adds a packet that hangs the firmware, for the watchdog test; never flash it.
ifeq ($(TEST_HOOKS),1)
CFLAGS   += -DTEST_HOOKS
endif
LDFLAGS  := -mmcu=$(MCU) -Wl,--gc-sections

SRCS     := src/main.c src/ws2812.c
OBJS     := $(SRCS:src/%.c=$(BUILD)/%.o)
ELF      := $(BUILD)/led_fw.elf
HEX      := $(BUILD)/led_fw.hex

SIM_CC     := gcc
SIM_CFLAGS := -O2 -Wall -Wextra $(shell pkg-config --cflags simavr)
SIM_LIBS   := $(shell pkg-config --libs simavr) -lelf -lutil
SIM        := $(BUILD)/led_sim

.PHONY: all firmware sim size flash clean
all: firmware sim
firmware: $(HEX) size
sim: $(SIM)

$(BUILD):
	mkdir -p $@

$(BUILD)/%.o: src/%.c src/*.h Makefile | $(BUILD)
	$(CC) $(CFLAGS) -c -o $@ $<

$(ELF): $(OBJS)
	$(CC) $(LDFLAGS) -o $@ $^

$(HEX): $(ELF)
	$(OBJCOPY) -O ihex -R .eeprom $< $@

# Flash out of 32 KB (the Optiboot bootloader keeps 0.5 KB), SRAM out of 2 KB.
size: $(ELF)
	@$(SIZE) -A $(ELF) | awk '/^\.text|^\.data|^\.bss|^\.noinit/ {s[$$1]=$$2} END { \
	  flash = s[".text"] + s[".data"]; ram = s[".data"] + s[".bss"] + s[".noinit"]; \
	  printf "led_fw: flash %d of 32256 bytes (%.1f%%), SRAM %d of 2048 bytes (%.1f%%) before stack\n", \
	    flash, 100*flash/32256, ram, 100*ram/2048 }'

$(SIM): sim/led_sim.c Makefile | $(BUILD)
	$(SIM_CC) $(SIM_CFLAGS) -o $@ $< $(SIM_LIBS)

flash: $(HEX)
	avrdude -p m328p -c arduino -P $(PORT) -b 115200 -D -U flash:w:$(HEX):i

clean:
	rm -rf $(BUILD)
