#include "board_ports_lpc.h"

#include "adc_hardware.h"
#include "gpio_hardware.h"
#include "uart_hardware.h"

static int lpc_adc_read(void *ctx, uint8_t adc, uint8_t channel, uint16_t *counts)
{
    (void)ctx;
    return AdcHardware_Read(adc, channel, counts) == ADC_OK ? 0 : 1;
}

static void lpc_set_strobe(void *ctx, StrobeLevel level)
{
    (void)ctx;
    GpioHardware_SetStrobe(level);
}

static void lpc_set_supplies(void *ctx, uint8_t mask)
{
    (void)ctx;
    GpioHardware_SetSupplies(mask);
}

static bool lpc_robot_write(void *ctx, const uint8_t *data, size_t len)
{
    (void)ctx;
    return UartHardware_Write(0u, data, len);
}

static int lpc_gps_read_byte(void *ctx)
{
    (void)ctx;
    return UartHardware_ReadByte(1u);
}

const BoardPorts g_board_ports_lpc = {
    lpc_adc_read, lpc_set_strobe, lpc_set_supplies, lpc_robot_write, lpc_gps_read_byte, 0,
};
