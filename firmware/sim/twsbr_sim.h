/*
 * twsbr_sim.h - our small harness on libsimavr: runs the real AVR binary
 * cycle-accurately and bridges its USART0 to the caller.
 *
 * The stock `simavr` command has no serial input and the uart_pty part polls
 * every 500 us, so the harness feeds the UART IRQs directly: bytes queued with
 * twsbr_sim_feed() enter the USART as soon as its receive FIFO has room (XON),
 * bytes the firmware transmits are collected for twsbr_sim_run().  Emulated
 * sleep costs no host time (the sleep callback does not wait), so a lockstep
 * loop runs as fast as the emulator can execute the firmware.
 */
#ifndef TWSBR_SIM_H
#define TWSBR_SIM_H

#include <stdint.h>

typedef struct twsbr_sim twsbr_sim_t;

/* Load an ELF for the ATmega328P at freq Hz; NULL (and a message on stderr) on failure. */
twsbr_sim_t *twsbr_sim_open(const char *elf, uint32_t freq);

/* Queue n bytes for the USART receiver; returns how many were queued. */
int twsbr_sim_feed(twsbr_sim_t *s, const uint8_t *data, int n);

/* Run until `want` output bytes are available or the emulated clock reaches
 * until_cycle; copy at most max output bytes to out; return that count, or -1
 * if the core crashed or stopped for good. */
int twsbr_sim_run(twsbr_sim_t *s, uint8_t *out, int max, int want, uint64_t until_cycle);

/* Current emulated cycle and core state (simavr's cpu_* values). */
uint64_t twsbr_sim_cycle(const twsbr_sim_t *s);
int twsbr_sim_state(const twsbr_sim_t *s);

void twsbr_sim_close(twsbr_sim_t *s);

#endif /* TWSBR_SIM_H */
