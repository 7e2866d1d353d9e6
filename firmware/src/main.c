/* main.c - embedded entry point: the runtime loop, forever. */
#include "twsbr_runtime.h"

int main(void)
{
    twsbr_rt_init();
    for (;;) {
        twsbr_rt_poll();
    }
}
