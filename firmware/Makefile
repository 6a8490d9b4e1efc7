# Target build for the LPC2148 (ARM7TDMI-S) with Debian's arm-none-eabi-gcc + newlib.
#   make -C firmware            -> build/target/sonar_board.{elf,hex,bin}, prints flash/RAM use
#   make -C firmware flash PORT=/dev/ttyUSB0   (lpc21isp, see README)
# Options: PACKET_FORM=thesis  SEQ_MODE=constant  ACCEL=1
CROSS    ?= arm-none-eabi-
CC       := $(CROSS)gcc
OBJCOPY  := $(CROSS)objcopy
SIZE     := $(CROSS)size
CPP      := $(CROSS)cpp

BUILD    := build/target
TARGET   := $(BUILD)/sonar_board
FLASH_BUDGET := 16384
RAM_BUDGET   := 4096

SRCS_C := $(wildcard src/model/*.c) $(wildcard src/conductor/*.c) $(wildcard src/hardware/*.c) src/target/main.c
SRCS_S := src/target/startup.S
OBJS   := $(patsubst %.c,$(BUILD)/%.o,$(SRCS_C)) $(patsubst %.S,$(BUILD)/%.o,$(SRCS_S))
DEPS   := $(OBJS:.o=.d)

DEFS :=
ifeq ($(PACKET_FORM),thesis)
DEFS += -DBOARD_PACKET_FORM=PACKET_FORM_THESIS
endif
ifeq ($(SEQ_MODE),constant)
DEFS += -DBOARD_SEQ_MODE=SEQ_MODE_CONSTANT
endif
ifeq ($(ACCEL),1)
DEFS += -DBOARD_ACCEL_PERIOD_MS=5u
endif

ARCH    := -mcpu=arm7tdmi-s -marm -mfloat-abi=soft
CFLAGS  := $(ARCH) -std=c11 -Os -g -Wall -Wextra -Werror -Wshadow -Wstrict-prototypes \
           -ffunction-sections -fdata-sections -ffreestanding -Iinclude $(DEFS) -MMD -MP
ASFLAGS := $(ARCH) -g -MMD -MP
LDFLAGS := $(ARCH) -nostartfiles --specs=nano.specs -Wl,--gc-sections \
           -L$(BUILD) -T src/target/lpc2148.ld -Wl,-Map=$(TARGET).map
LDLIBS  := -lc -lgcc

.PHONY: all clean size flash
all: $(TARGET).elf $(TARGET).hex $(TARGET).bin size

$(BUILD)/lpc214x_regs.ld: include/lpc214x_regs.def
	@mkdir -p $(@D)
	printf '#define LPC_REG(name, addr) name = addr;\n#include "lpc214x_regs.def"\n' | \
	  $(CPP) -P -Iinclude - | sed 's/\([0-9A-Fa-fx]*\)u;/\1;/' > $@

$(BUILD)/%.o: %.c
	@mkdir -p $(@D)
	$(CC) $(CFLAGS) -c $< -o $@

$(BUILD)/%.o: %.S
	@mkdir -p $(@D)
	$(CC) $(ASFLAGS) -c $< -o $@

$(TARGET).elf: $(OBJS) $(BUILD)/lpc214x_regs.ld src/target/lpc2148.ld
	$(CC) $(LDFLAGS) $(OBJS) $(LDLIBS) -o $@

$(TARGET).hex: $(TARGET).elf
	$(OBJCOPY) -O ihex $< $@

$(TARGET).bin: $(TARGET).elf
	$(OBJCOPY) -O binary $< $@

# flash = .text + .ARM.exidx + .data (load image); RAM = .data + .bss + .stack
size: $(TARGET).elf
	@$(SIZE) -A $< | awk -v fb=$(FLASH_BUDGET) -v rb=$(RAM_BUDGET) ' \
	  $$1==".text"||$$1==".ARM.exidx" {f+=$$2} \
	  $$1==".data" {f+=$$2; r+=$$2} \
	  $$1==".bss"||$$1==".stack" {r+=$$2} \
	  $$1==".stack" {s=$$2} \
	  END { printf "flash: %d bytes of %d budget (%.1f%%)\n", f, fb, 100*f/fb; \
	        printf "RAM:   %d bytes of %d budget (%.1f%%), of which stacks %d\n", r, rb, 100*r/rb, s; \
	        if (f > fb || r > rb) { print "BUDGET EXCEEDED"; exit 1 } }'

PORT ?= /dev/ttyUSB0
flash: $(TARGET).hex
	lpc21isp -control $< $(PORT) 38400 12000

clean:
	rm -rf $(BUILD)

-include $(DEPS)
