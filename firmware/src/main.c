/* main.c - the entry point of every firmware target: the HAL, then the runtime loop, forever.
 * A HAL that takes no arguments (AVR, Cortex-M) ignores argc and argv. */
#include "twsbr_hal.h"
#include "twsbr_runtime.h"

int main(int argc, char **argv)
{
    static twsbr_rt_t rt;
    hal_init(argc, argv);
    twsbr_rt_init(&rt);
    for (;;) {
        twsbr_rt_poll(&rt);
    }
}
