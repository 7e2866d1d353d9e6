/* twsbr_link.c - the runtime's messages onto the HAL's link: a serial frame, or a CAN frame. */
#include "twsbr_hal.h"
#include "twsbr_runtime.h"

void twsbr_link_send(twsbr_rt_t *rt, const twsbr_msg_t *m)
{
    if (hal_link_kind() == TWSBR_LINK_CAN) {
        uint16_t id;
        uint8_t data[8];
        const uint8_t dlc = twsbr_can_pack(m, &id, data);
        if (dlc != 0u) {
            hal_can_write(id, data, dlc);
        }
    } else {
        uint8_t frame[TWSBR_FRAME_LEN];
        const uint8_t n = twsbr_encode(m, rt->rx.session ? rt->rx.key : 0u, frame); /* the session's key */
        if (n != 0u) {
            hal_link_write(frame, n);
        }
    }
}
