/* twsbr_runtime.h - modes, safety and the link around the generated controller. */
#ifndef TWSBR_RUNTIME_H
#define TWSBR_RUNTIME_H

/* Initialise the HAL, the link parser and the estimator; start in lockstep mode, disarmed. */
void twsbr_rt_init(void);

/* Handle what is pending (received bytes or CAN frames, the period tick), or idle. */
void twsbr_rt_poll(void);

#endif /* TWSBR_RUNTIME_H */
