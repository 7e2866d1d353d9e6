/*
 * fuzz.h - what the libFuzzer targets of tests/fuzz/ share: the failed-invariant abort and
 * the link counters' accounting (docs/fuzzing.md).
 */
#ifndef FUZZ_H
#define FUZZ_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#include "twsbr_proto.h"

/* the libFuzzer entry point */
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

/* an invariant failed: say which, and abort so that libFuzzer keeps the input as a crash */
static inline void fuzz_fail(const char *file, int line, const char *what)
{
    fprintf(stderr, "%s:%d: invariant violated: %s\n", file, line, what);
    abort();
}

#define FUZZ_CHECK(cond, what) ((cond) ? (void)0 : fuzz_fail(__FILE__, __LINE__, (what)))

static inline uint16_t fuzz_rd16(const uint8_t *p)
{
    return (uint16_t)(p[0] | ((uint16_t)p[1] << 8));
}

#define FUZZ_REASONS 8u

static inline void fuzz_reasons(const twsbr_link_counters_t *c, uint16_t r[FUZZ_REASONS])
{
    r[0] = c->bad_length;
    r[1] = c->bad_trailer;
    r[2] = c->bad_crc;
    r[3] = c->bad_cobs;
    r[4] = c->unknown_id;
    r[5] = c->bad_padding;
    r[6] = c->stale_seq;
    r[7] = c->bad_session;
}

/* Counters never decrease.  With frames = 1 (one frame or CAN record ended), it was counted
 * exactly once: as ok if accepted, otherwise under one reason and in rejected; with
 * frames = 0 nothing was counted.  A counter that reached 0xFFFF stays there (the header's
 * saturation), so exactness is only asked of unsaturated counters. */
static inline void fuzz_check_counted(const twsbr_link_counters_t *b, const twsbr_link_counters_t *a, uint8_t frames,
                                      uint8_t accepted)
{
    uint16_t rb[FUZZ_REASONS], ra[FUZZ_REASONS];
    unsigned k, reasons = 0, saturated = (b->ok == 0xFFFFu || b->rejected == 0xFFFFu);
    fuzz_reasons(b, rb);
    fuzz_reasons(a, ra);
    FUZZ_CHECK(a->ok >= b->ok && a->rejected >= b->rejected, "link counters never decrease");
    for (k = 0; k < FUZZ_REASONS; ++k) {
        FUZZ_CHECK(ra[k] >= rb[k], "link counters never decrease");
        reasons += (unsigned)(ra[k] - rb[k]);
        saturated |= (rb[k] == 0xFFFFu);
    }
    if (saturated) {
        return;
    }
    FUZZ_CHECK((unsigned)(a->ok - b->ok) == (unsigned)(frames && accepted), "ok counts the accepted frames");
    FUZZ_CHECK((unsigned)(a->rejected - b->rejected) == (unsigned)(frames && !accepted),
               "rejected counts every rejected frame once");
    FUZZ_CHECK(reasons == (unsigned)(frames && !accepted), "a rejected frame is counted under exactly one reason");
}

/* The sequence window of docs/protocol.md, kept by the harness: a frame is admitted if it
 * is the first, a hello (mode), or newer than the last accepted one (modulo 256, within 127). */
typedef struct {
    uint8_t have, last;
} fuzz_window_t;

static inline uint8_t fuzz_window_admits(const fuzz_window_t *w, uint8_t id, uint8_t seq)
{
    const uint8_t d = (uint8_t)(seq - w->last);
    return (uint8_t)(twsbr_is_hello(id) || !w->have || (d >= 1u && d <= 127u));
}

static inline void fuzz_window_accept(fuzz_window_t *w, uint8_t seq)
{
    w->have = 1;
    w->last = seq;
}

#endif /* FUZZ_H */
