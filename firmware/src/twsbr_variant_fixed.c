/* twsbr_variant_fixed.c - the runtime's controller is the fixed-point step (what is flashed). */
#include "twsbr_ctrl.h"

void twsbr_ctrl_step(const twsbr_state_q_t *x, const twsbr_ref_q_t *r, twsbr_out_t *out);

void twsbr_ctrl_step(const twsbr_state_q_t *x, const twsbr_ref_q_t *r, twsbr_out_t *out)
{
    twsbr_ctrl_step_q(x, r, out);
}
