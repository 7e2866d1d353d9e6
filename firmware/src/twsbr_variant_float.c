/* twsbr_variant_float.c - the runtime's controller is the float step of the same law, for
 * timing comparisons: the inputs arrive in the fixed-point formats and go to SI units first. */
#include "twsbr_ctrl.h"
#include "twsbr_params.h"

void twsbr_ctrl_step(const twsbr_state_q_t *x, const twsbr_ref_q_t *r, twsbr_out_t *out);

void twsbr_ctrl_step(const twsbr_state_q_t *x, const twsbr_ref_q_t *r, twsbr_out_t *out)
{
    const twsbr_state_f_t xf = {(float)x->theta / (float)(1L << TWSBR_Q_THETA), (float)x->psi / (float)(1L << TWSBR_Q_PSI),
                                (float)x->dtheta / (float)(1L << TWSBR_Q_DTHETA), (float)x->dpsi / (float)(1L << TWSBR_Q_DPSI),
                                (float)x->phi / (float)(1L << TWSBR_Q_PHI), (float)x->dphi / (float)(1L << TWSBR_Q_DPHI)};
    const twsbr_ref_f_t rf = {(float)r->phi_r / (float)(1L << TWSBR_Q_PHI_R), (float)r->dphi_r / (float)(1L << TWSBR_Q_DPHI_R),
                              (float)r->ddphi_r / (float)(1L << TWSBR_Q_DDPHI_R)};
    twsbr_ctrl_step_f(&xf, &rf, out);
}
