/*
 * twsbr_runtime.h - modes, safety and the link around the generated controller.
 *
 * The whole state of one firmware is a twsbr_rt_t, so that the same code runs once on a
 * microcontroller and many times over in-process (the SIL target steps a batch of them).
 * What the runtime has to say goes to twsbr_link_send(): src/twsbr_link.c puts it on the
 * HAL's serial or CAN link; the in-process target collects it instead.
 */
#ifndef TWSBR_RUNTIME_H
#define TWSBR_RUNTIME_H

#include <stdint.h>

#include "twsbr_ctrl.h"
#include "twsbr_calib.h"
#include "twsbr_est.h"
#include "twsbr_proto.h"

typedef struct {
    twsbr_parser_t rx;
    twsbr_est_t est;
    twsbr_cal_t cal; /* the boot calibration; the estimator runs once it is done */
    twsbr_state_q_t x;
    twsbr_ref_q_t r;
    int16_t pend[3]; /* first half of a sample (state_a or raw_a) */
    uint8_t pend_id, pend_seq, have_pend;
    uint8_t mode, armed, faults, fresh;
    uint8_t sensed; /* the last sample was raw readings (the state is the estimator's) */
    uint8_t tx_seq, ack;
    uint8_t stale; /* periods without a sample: the link's periods in lockstep, the timer's otherwise */
    uint16_t beat; /* timer periods to the next heartbeat while no sample arrives */
    uint16_t step_cycles;
} twsbr_rt_t;

/* Where the runtime's messages go (numbered by the runtime); rt says whose they are. */
void twsbr_link_send(twsbr_rt_t *rt, const twsbr_msg_t *m);

/* Start in lockstep mode, disarmed. */
void twsbr_rt_init(twsbr_rt_t *rt);

/* One message received from the link. */
void twsbr_rt_message(twsbr_rt_t *rt, const twsbr_msg_t *m);

/* One period of the hardware timer.  In lockstep it only paces the heartbeat: there the
 * firmware's time is the link's (samples and advance messages), never the wall clock. */
void twsbr_rt_tick(twsbr_rt_t *rt);

/* The embedded loop body: handle what the HAL has (received bytes or CAN frames, the
 * period tick), or idle. */
void twsbr_rt_poll(twsbr_rt_t *rt);

#endif /* TWSBR_RUNTIME_H */
