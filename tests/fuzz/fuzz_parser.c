/*
 * fuzz_parser.c - libFuzzer target: the firmware's serial frame parser, twsbr_parser_feed(),
 * on arbitrary bytes.
 *
 * Input: one flags byte, then (flags bit 1: the parser is in a session) its key as two bytes,
 * then the byte stream fed to one parser.  Flags bit 0 set: the harness first writes the right
 * CRC trailer (its own CRC-16/X-25) over every 13-byte run between delimiters, so that
 * mutations reach the COBS, id, padding, session and sequence checks (random trailers pass
 * once in about 2^24); the trailer is XORed with the key when the run's second byte is odd, so
 * that keyed and unkeyed frames of every message come.
 *
 * Asserts, after every byte (docs/protocol.md):
 *  - a message is returned only on a delimiter, and then exactly when the run before it is
 *    the canonical frame of a message the firmware receives (it re-encodes with
 *    twsbr_encode, under the session's key, to the same 14 bytes: a hello without a key, any
 *    other message with it, and outside a session only a hello) whose seq the window admits
 *    (newer than the last accepted, within 127; the hello restarts it); the returned message
 *    re-encodes to the run;
 *  - the counters never decrease and count every non-empty run once (fuzz.h).
 */
#include <string.h>

#include "fuzz.h"

/* CRC-16/X-25 by its definition (reflected 0x1021, init and xorout 0xFFFF) */
static uint16_t fuzz_crc16_x25(const uint8_t *d, size_t n)
{
    uint16_t crc = 0xFFFFu;
    size_t i;
    unsigned k;
    for (i = 0; i < n; ++i) {
        crc ^= d[i];
        for (k = 0; k < 8u; ++k) {
            crc = (crc & 1u) ? (uint16_t)((crc >> 1) ^ 0x8408u) : (uint16_t)(crc >> 1);
        }
    }
    return (uint16_t)(crc ^ 0xFFFFu);
}

static void fuzz_fix_trailers(uint8_t *s, size_t n, uint16_t key)
{
    size_t start = 0, i;
    for (i = 0; i <= n; ++i) {
        if (i == n || s[i] == 0u) {
            if (i - start == TWSBR_WIRE_LEN) {
                const uint16_t crc = (uint16_t)(fuzz_crc16_x25(&s[start], TWSBR_COBS_LEN) ^ ((s[start + 1u] & 1u) ? key : 0u));
                s[start + TWSBR_COBS_LEN] = (uint8_t)(0x40u | (crc & 0x3Fu));
                s[start + TWSBR_COBS_LEN + 1u] = (uint8_t)(0x40u | ((crc >> 6) & 0x3Fu));
                s[start + TWSBR_COBS_LEN + 2u] = (uint8_t)(0x40u | ((crc >> 12) & 0x0Fu));
            }
            start = i + 1u;
        }
    }
}

/* COBS by its definition; the decoded length, or -1 for a broken code chain */
static int fuzz_cobs_decode(const uint8_t *in, unsigned n, uint8_t *out, unsigned cap)
{
    unsigned i = 0, o = 0, k;
    while (i < n) {
        const unsigned code = in[i];
        if (code == 0u || i + code > n) {
            return -1;
        }
        for (k = 1; k < code; ++k) {
            if (o == cap) {
                return -1;
            }
            out[o++] = in[i + k];
        }
        i += code;
        if (code < 0xFFu && i < n) {
            if (o == cap) {
                return -1;
            }
            out[o++] = 0;
        }
    }
    return (int)o;
}

/* 1 if run is the canonical frame of a message the firmware receives, sent with key.  The
 * message is rebuilt from the body by the CAN path (its payload layout is the serial one), on
 * a parser of its own (in a session: the CAN path takes any message then), and must re-encode
 * to run. */
static uint8_t fuzz_canonical(const uint8_t run[TWSBR_WIRE_LEN], uint16_t key, twsbr_msg_t *m)
{
    uint8_t body[TWSBR_BODY_LEN + 1u], enc[TWSBR_FRAME_LEN];
    uint8_t dlc;
    if (fuzz_cobs_decode(run, TWSBR_COBS_LEN, body, sizeof body) != (int)TWSBR_BODY_LEN) {
        return 0;
    }
    for (dlc = 2; dlc <= 8u; ++dlc) {
        twsbr_parser_t scratch;
        twsbr_parser_init(&scratch);
        twsbr_parser_session(&scratch, 1u);
        if (twsbr_can_unpack(&scratch, (uint16_t)(TWSBR_CAN_BASE_ID + body[0]), &body[1], dlc, m)) {
            return (uint8_t)(twsbr_encode(m, key, enc) == TWSBR_FRAME_LEN && memcmp(enc, run, TWSBR_WIRE_LEN) == 0
                             && enc[TWSBR_WIRE_LEN] == 0u);
        }
    }
    return 0;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static const uint8_t check[] = "123456789";
    twsbr_parser_t p;
    twsbr_msg_t m, want;
    fuzz_window_t w = {0, 0};
    uint8_t run[TWSBR_WIRE_LEN], enc[TWSBR_FRAME_LEN];
    size_t run_len = 0, n, i, skip = 1;
    uint8_t *s, session = 0;
    uint16_t key = 0;
    FUZZ_CHECK(fuzz_crc16_x25(check, 9u) == 0x906Eu, "the harness's CRC-16/X-25 has its check value");
    if (size == 0u) {
        return 0;
    }
    if ((data[0] & 2u) && size >= 3u) {
        session = 1;
        key = fuzz_rd16(data + 1);
        key = key ? key : 1u; /* no session has key 0 */
        skip = 3;
    }
    n = size - skip;
    s = malloc(n + 1u);
    FUZZ_CHECK(s != NULL, "out of memory");
    memcpy(s, data + skip, n);
    if (data[0] & 1u) {
        fuzz_fix_trailers(s, n, session ? key : 0u);
    }
    twsbr_parser_init(&p);
    if (session) {
        twsbr_parser_session(&p, key);
    }
    for (i = 0; i < n; ++i) {
        const twsbr_link_counters_t before = p.count;
        const uint8_t got = twsbr_parser_feed(&p, s[i], &m);
        uint8_t expect = 0;
        if (s[i] != 0u) {
            FUZZ_CHECK(!got, "a message is returned only on a delimiter");
            fuzz_check_counted(&before, &p.count, 0, 0);
            if (run_len < TWSBR_WIRE_LEN) {
                run[run_len] = s[i];
            }
            ++run_len;
            continue;
        }
        if (run_len == TWSBR_WIRE_LEN && fuzz_canonical(run, key, &want) && (session || twsbr_is_hello(want.id))) {
            expect = fuzz_window_admits(&w, want.id, want.seq);
        }
        FUZZ_CHECK(got == expect, "accepts exactly the canonical frames of firmware-bound messages of the session the window "
                                  "admits");
        if (got) {
            FUZZ_CHECK(twsbr_encode(&m, key, enc) == TWSBR_FRAME_LEN && memcmp(enc, run, TWSBR_WIRE_LEN) == 0
                           && enc[TWSBR_WIRE_LEN] == 0u,
                       "an accepted frame re-encodes to the same 14 bytes");
            fuzz_window_accept(&w, m.seq);
        }
        fuzz_check_counted(&before, &p.count, run_len != 0u, got);
        run_len = 0;
    }
    free(s);
    return 0;
}
