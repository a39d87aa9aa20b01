# fes-ilc stimulator firmware (ATmega328P @ 16 MHz, Arduino Nano) and its
# simavr-based simulator harness.
#
#   make                 firmware: build/fes_stim.elf, build/fes_stim.hex (+ size report)
#   make sim             simulator harness: build/fes_sim
#   make flash PORT=/dev/ttyUSB0   flash through the Nano's bootloader
#   make clean

MCU      ?= atmega328p
F_CPU    ?= 16000000UL
CC       := avr-gcc
OBJCOPY  := avr-objcopy
SIZE     := avr-size
AVRDUDE  ?= avrdude
PORT     ?= /dev/ttyUSB0
BUILD    := build

CFLAGS  := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -std=gnu99 -Wall -Wextra -Werror \
           -ffunction-sections -fdata-sections -fshort-enums $(CFLAGS_EXTRA)
LDFLAGS := -mmcu=$(MCU) -Wl,--gc-sections

SRCS    := main.c fsp.c
HDRS    := config.h fsp.h

HOSTCC      ?= cc
SIM_CFLAGS  := -O2 -Wall -Wextra -std=gnu99 $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIM_LIBS    := $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr) -lutil -lm

.PHONY: all sim size flash clean

all: $(BUILD)/fes_stim.hex size

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/fes_stim.elf: $(SRCS) $(HDRS) Makefile | $(BUILD)
	$(CC) $(CFLAGS) $(LDFLAGS) -o $@ $(SRCS)

$(BUILD)/fes_stim.hex: $(BUILD)/fes_stim.elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

size: $(BUILD)/fes_stim.elf
	@$(SIZE) $<
	@$(SIZE) -C --mcu=$(MCU) $< 2>/dev/null | grep -E 'Program|Data' || true

sim: $(BUILD)/fes_sim $(BUILD)/fes_stim.elf

$(BUILD)/fes_sim: sim/fes_sim.c Makefile | $(BUILD)
	$(HOSTCC) $(SIM_CFLAGS) -o $@ sim/fes_sim.c $(SIM_LIBS)

flash: $(BUILD)/fes_stim.hex
	$(AVRDUDE) -p m328p -c arduino -P $(PORT) -b 115200 -U flash:w:$(BUILD)/fes_stim.hex

clean:
	rm -rf $(BUILD)
