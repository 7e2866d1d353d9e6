/*
 * ctrl_eval - run the generated controller over a batch of inputs (test tool).
 *
 * stdin:  n records of 9 int16 (little endian): theta psi dtheta dpsi phi dphi phi_r dphi_r ddphi_r
 * stdout: n records of 4 int16: duty_l duty_r sigma flags
 * argv[1] == "f": the float variant; the 9 inputs are then float32 in SI units.
 */
#include <stdio.h>
#include <string.h>

#include "twsbr_ctrl.h"

int main(int argc, char **argv)
{
    const int use_float = (argc > 1 && strcmp(argv[1], "f") == 0);
    for (;;) {
        twsbr_out_t out;
        int16_t rec[4];
        if (use_float) {
            float in[9];
            if (fread(in, sizeof in, 1, stdin) != 1) {
                break;
            }
            const twsbr_state_f_t x = {in[0], in[1], in[2], in[3], in[4], in[5]};
            const twsbr_ref_f_t r = {in[6], in[7], in[8]};
            twsbr_ctrl_step_f(&x, &r, &out);
        } else {
            int16_t in[9];
            if (fread(in, sizeof in, 1, stdin) != 1) {
                break;
            }
            const twsbr_state_q_t x = {in[0], in[1], in[2], in[3], in[4], in[5]};
            const twsbr_ref_q_t r = {in[6], in[7], in[8]};
            twsbr_ctrl_step_q(&x, &r, &out);
        }
        rec[0] = out.duty_l;
        rec[1] = out.duty_r;
        rec[2] = out.sigma;
        rec[3] = (int16_t)out.flags;
        if (fwrite(rec, sizeof rec, 1, stdout) != 1) {
            return 1;
        }
    }
    return 0;
}
