/* hal_clockless.c - the HAL without hardware and without a clock: no ticks, step durations
 * read 0, no link bytes, a power-on reset unless the caller sets hal_clockless_reset.  The in-process firmware (hal_sil.c adds its motors and sensors) and
 * the runtime's fuzz harnesses (tests/fuzz/, which add theirs) are driven by their caller,
 * the only source of time. */
#include "twsbr_hal.h"
#include "twsbr_proto.h"

void hal_init(int argc, char **argv)
{
    (void)argc;
    (void)argv;
}

uint8_t hal_tick(void)
{
    return 0;
}

void hal_idle(void)
{
}

void hal_watchdog_kick(void)
{
}

uint8_t hal_clockless_reset = TWSBR_RESET_POWER_ON; /* the caller says why "the chip" last reset */

uint8_t hal_reset_cause(void)
{
    return hal_clockless_reset;
}

uint16_t hal_entropy(void)
{
    static uint16_t n; /* no clock: a counter, so that every draw differs */
    return (uint16_t)(n += 0x9E37u);
}

uint16_t hal_cycles_now(void)
{
    return 0;
}

uint16_t hal_cycles_since(uint16_t start)
{
    (void)start;
    return 0;
}

uint16_t hal_isr_cycles_max(void)
{
    return 0;
}

int16_t hal_link_read(void)
{
    return -1;
}

void hal_link_write(const uint8_t *p, uint8_t n)
{
    (void)p;
    (void)n;
}
