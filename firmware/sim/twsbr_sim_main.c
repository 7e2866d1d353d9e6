/*
 * twsbr_sim_main.c - run an AVR ELF in the harness from the command line:
 * stdin goes to USART0, USART0 output to stdout, until the firmware stops
 * (cli + sleep) or the emulated time limit (argv[2] seconds, default 10) passes.
 */
#include <stdio.h>
#include <stdlib.h>

#include "twsbr_sim.h"

int main(int argc, char **argv)
{
    const uint32_t freq = 16000000u;
    const double seconds = (argc > 2) ? atof(argv[2]) : 10.0;
    uint8_t buf[256];
    twsbr_sim_t *s;
    int n;
    if (argc < 2) {
        fprintf(stderr, "usage: twsbr_sim FIRMWARE.elf [SECONDS]\n");
        return 2;
    }
    s = twsbr_sim_open(argv[1], freq);
    if (s == NULL) {
        return 2;
    }
    while ((n = twsbr_sim_run(s, buf, (int)sizeof buf, 1, (uint64_t)(seconds * freq))) > 0) {
        fwrite(buf, 1, (size_t)n, stdout);
        fflush(stdout);
    }
    twsbr_sim_close(s);
    return 0;
}
