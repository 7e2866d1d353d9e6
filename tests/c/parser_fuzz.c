/*
 * parser_fuzz - feed stdin to the firmware-side link parser (test tool, built with
 * ASan + UBSan).  stdout: one line per accepted frame, "F <id> <seq> <7 payload
 * bytes in hex>", then "C <ok> <bad_length> <bad_trailer> <bad_crc> <bad_cobs>
 * <unknown_id> <bad_padding> <stale_seq> <bad_session> <rejected>".  Arguments: "can" makes
 * the input CAN frames instead (records of id (2 bytes LE), dlc (1), 8 data bytes); a number
 * opens a session with that key first.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "twsbr_proto.h"

static void print_frame(const twsbr_msg_t *m)
{
    uint8_t buf[8] = {0};
    uint16_t id;
    const uint8_t n = twsbr_can_pack(m, &id, buf); /* re-packing gives the payload bytes */
    uint8_t i;
    (void)n;
    printf("F %u %u ", m->id, m->seq);
    for (i = 1; i < 8u; ++i) {
        printf("%02x", buf[i]);
    }
    printf("\n");
}

int main(int argc, char **argv)
{
    twsbr_parser_t p;
    twsbr_msg_t m;
    int can = 0, i;
    twsbr_parser_init(&p);
    for (i = 1; i < argc; ++i) {
        if (strcmp(argv[i], "can") == 0) {
            can = 1;
        } else {
            twsbr_parser_session(&p, (uint16_t)strtoul(argv[i], NULL, 0));
        }
    }
    if (can) {
        uint8_t rec[11];
        while (fread(rec, sizeof rec, 1, stdin) == 1) {
            const uint16_t id = (uint16_t)(rec[0] | (rec[1] << 8));
            if (twsbr_can_unpack(&p, id, &rec[3], rec[2], &m)) {
                print_frame(&m);
            }
        }
    } else {
        int c;
        while ((c = getchar()) != EOF) {
            if (twsbr_parser_feed(&p, (uint8_t)c, &m)) {
                print_frame(&m);
            }
        }
    }
    printf("C %u %u %u %u %u %u %u %u %u %u\n", p.count.ok, p.count.bad_length, p.count.bad_trailer, p.count.bad_crc,
           p.count.bad_cobs, p.count.unknown_id, p.count.bad_padding, p.count.stale_seq, p.count.bad_session,
           p.count.rejected);
    return 0;
}
