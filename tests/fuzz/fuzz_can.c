/*
 * fuzz_can.c - libFuzzer target: the firmware's CAN unpacker, twsbr_can_unpack(), on
 * arbitrary frames.
 *
 * Input: records of 11 bytes, one CAN frame each: identifier (2 bytes, little-endian), dlc
 * (any byte), 8 data bytes; all fed to one parser.  The data goes in an 8-byte buffer like
 * the HAL's, whose bytes past min(dlc, 8) are poisoned: ASan reports any read past the frame.
 * A record with identifier 0xFFFF is no frame: it opens a session (the key in its first two
 * data bytes), as a hello accepted by the runtime does.
 *
 * Asserts, after every frame (docs/protocol.md, CAN mapping):
 *  - an accepted frame packs back with twsbr_can_pack to the same identifier, length and data;
 *  - a frame is accepted exactly when it decodes on its own (a fresh parser, in a session if
 *    this one is), the sequence window admits its seq (newer than the last accepted, within
 *    127; the hello restarts it), and it is a hello or a session is open;
 *  - the counters never decrease and count every frame once (fuzz.h).
 */
#include <sanitizer/asan_interface.h>
#include <string.h>

#include "fuzz.h"

#define FUZZ_CAN_RECORD 11u

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    twsbr_parser_t p;
    fuzz_window_t w = {0, 0};
    size_t i;
    uint8_t session = 0;
    twsbr_parser_init(&p);
    for (i = 0; i + FUZZ_CAN_RECORD <= size; i += FUZZ_CAN_RECORD) {
        const uint16_t id = fuzz_rd16(&data[i]);
        if (id == 0xFFFFu) {
            const uint16_t key = fuzz_rd16(&data[i + 3u]);
            twsbr_parser_session(&p, key ? key : 1u);
            session = 1;
            continue;
        }
        const uint8_t dlc = data[i + 2u];
        const size_t len = dlc < 8u ? dlc : 8u;
        const twsbr_link_counters_t before = p.count;
        twsbr_parser_t alone;
        twsbr_msg_t m, m_alone;
        uint8_t *frame = malloc(8u), packed[8];
        uint16_t packed_id;
        uint8_t got, expect;
        FUZZ_CHECK(frame != NULL, "out of memory");
        memcpy(frame, &data[i + 3u], 8u);
        ASAN_POISON_MEMORY_REGION(frame + len, 8u - len);
        twsbr_parser_init(&alone);
        if (session) {
            twsbr_parser_session(&alone, 1u);
        }
        expect = twsbr_can_unpack(&alone, id, frame, dlc, &m_alone);
        expect = (uint8_t)(expect && fuzz_window_admits(&w, m_alone.id, m_alone.seq)
                           && (session || twsbr_is_hello(m_alone.id))); /* before a session only a hello */
        got = twsbr_can_unpack(&p, id, frame, dlc, &m);
        FUZZ_CHECK(got == expect, "accepts exactly the frames that decode and that the window admits");
        if (got) {
            const uint8_t n = twsbr_can_pack(&m, &packed_id, packed);
            FUZZ_CHECK(n == dlc && packed_id == id && memcmp(packed, frame, n) == 0,
                       "an accepted frame packs back to the same identifier, length and data");
            fuzz_window_accept(&w, m.seq);
        }
        fuzz_check_counted(&before, &p.count, 1, got);
        ASAN_UNPOISON_MEMORY_REGION(frame, 8u);
        free(frame);
    }
    return 0;
}
