/*
 * twsbr_runtime.h - modes, safety and the link around the generated controller.
 *
 * The whole state of one firmware is a twsbr_rt_t, so that the same code runs once on a
 * microcontroller and many times over in-process (the SIL target steps a batch of them).
 * What the runtime has to say goes to twsbr_link_send(): src/twsbr_link.c puts it on the
 * HAL's serial or CAN link; the in-process target collects it instead.  The standalone
 * profile (TWSBR_PROFILE_STANDALONE, twsbr_hal.h) has no link: none of that is built.
 */
#ifndef TWSBR_RUNTIME_H
#define TWSBR_RUNTIME_H

#include <stdint.h>

#include "twsbr_calib.h"
#include "twsbr_ctrl.h"
#include "twsbr_est.h"
#include "twsbr_hal.h"
#include "twsbr_proto.h"

typedef struct {
#if TWSBR_HAS_LINK
    twsbr_parser_t rx;
#endif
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
    uint16_t step_cycles; /* the last step's: the law's (HIL profile: plus the estimator's from raw samples) */
#if TWSBR_PROFILE == TWSBR_PROFILE_HIL
    uint16_t est_cycles; /* the estimator's of this period (0 while calibrating) */
#endif
    uint8_t auto_arm; /* standalone: arm when calibrated upright (a disarm command holds it off) */
    uint8_t drive;    /* check mode: periods of open-loop drive left */
    uint8_t led;      /* a period counter for the LED's patterns */
    int16_t drive_l, drive_r;
#if TWSBR_PROFILE == TWSBR_PROFILE_TELEMETRY
    uint8_t gain_bal, gain_st; /* gain command: each law's output in 1/128 (128: as designed) */
#endif
} twsbr_rt_t;


/* Where the runtime's messages go (numbered by the runtime); rt says whose they are. */
void twsbr_link_send(twsbr_rt_t *rt, const twsbr_msg_t *m);

/* Start disarmed: in lockstep mode (the HIL profile), in standalone mode otherwise. */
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
