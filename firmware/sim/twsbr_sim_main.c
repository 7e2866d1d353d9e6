/*
 * twsbr_sim_main.c - run an AVR ELF in the harness from the command line:
 * stdin is streamed into USART0, USART0 output goes to stdout, until the
 * firmware stops (cli + sleep), stdin is exhausted and the output stays quiet
 * for 10 ms of emulated time, or the emulated time limit (argv[2] seconds,
 * default 10) passes.
 */
#include <stdio.h>
#include <stdlib.h>

#include "twsbr_sim.h"

int main(int argc, char **argv)
{
    const uint32_t freq = 16000000u;
    const double seconds = (argc > 2) ? atof(argv[2]) : 10.0;
    const uint64_t limit = (uint64_t)(seconds * freq), quiet = freq / 100u;
    uint8_t in[256], out[256];
    int eof = 0;
    twsbr_sim_t *s;
    if (argc < 2) {
        fprintf(stderr, "usage: twsbr_sim FIRMWARE.elf [SECONDS] < input\n");
        return 2;
    }
    s = twsbr_sim_open(argv[1], freq);
    if (s == NULL) {
        return 2;
    }
    for (;;) {
        int n;
        if (!eof) {
            const size_t got = fread(in, 1, sizeof in, stdin);
            if (got == 0) {
                eof = 1;
            } else {
                int fed = 0;
                while (fed < (int)got) { /* the queue drains as the firmware reads */
                    fed += twsbr_sim_feed(s, in + fed, (int)got - fed);
                    if (fed < (int)got) {
                        n = twsbr_sim_run(s, out, (int)sizeof out, 1, twsbr_sim_cycle(s) + 1000u);
                        if (n < 0) {
                            break;
                        }
                        fwrite(out, 1, (size_t)n, stdout);
                    }
                }
            }
        }
        n = twsbr_sim_run(s, out, (int)sizeof out, (int)sizeof out, eof ? twsbr_sim_cycle(s) + quiet : twsbr_sim_cycle(s) + 2000u);
        if (n < 0) {
            break;
        }
        fwrite(out, 1, (size_t)n, stdout);
        if ((eof && n == 0) || twsbr_sim_cycle(s) >= limit) {
            break;
        }
    }
    fflush(stdout);
    twsbr_sim_close(s);
    return 0;
}
