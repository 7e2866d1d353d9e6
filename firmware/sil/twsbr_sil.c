/* twsbr_sil.c - see twsbr_sil.h. */
#include "twsbr_sil.h"

#define IN_ROW (1 + TWSBR_SIL_IN_FIELDS)
#define OUT_ROW (2 + TWSBR_SIL_OUT_FIELDS)

void twsbr_link_send(twsbr_rt_t *rt, const twsbr_msg_t *m)
{
    twsbr_sil_t *s = (twsbr_sil_t *)(void *)rt; /* rt is the first member of its instance */
    if (s->n_out < TWSBR_SIL_OUTBOX) {
        s->out[s->n_out++] = *m;
    }
}

int32_t twsbr_sil_size(void)
{
    return (int32_t)sizeof(twsbr_sil_t);
}

void twsbr_sil_init(twsbr_sil_t *s, int32_t n)
{
    int32_t i;
    for (i = 0; i < n; ++i) {
        twsbr_rt_init(&s[i].rt);
        s[i].seq = 0;
        s[i].n_out = 0;
    }
}

/* a harness message from its row: 1 if the id is one the harness sends */
static int pack(twsbr_msg_t *m, const int32_t *r, uint16_t nonce)
{
    const int16_t a = (int16_t)r[1], b = (int16_t)r[2], c = (int16_t)r[3];
    m->id = (uint8_t)r[0];
    switch (m->id) {
    case TWSBR_MSG_STATE_A:
        m->u.state_a.theta = a;
        m->u.state_a.psi = b;
        m->u.state_a.dtheta = c;
        return 1;
    case TWSBR_MSG_STATE_B:
        m->u.state_b.dpsi = a;
        m->u.state_b.phi = b;
        m->u.state_b.dphi = c;
        return 1;
    case TWSBR_MSG_RAW_A:
        m->u.raw_a.enc_l = a;
        m->u.raw_a.enc_r = b;
        m->u.raw_a.gyro_y = c;
        return 1;
    case TWSBR_MSG_RAW_B:
        m->u.raw_b.acc_x = a;
        m->u.raw_b.acc_z = b;
        return 1;
    case TWSBR_MSG_REFERENCE:
        m->u.reference.phi_r = a;
        m->u.reference.dphi_r = b;
        m->u.reference.ddphi_r = c;
        return 1;
    case TWSBR_MSG_ARM:
        m->u.arm.arm = (uint8_t)r[1];
        return 1;
    case TWSBR_MSG_MODE:
        m->u.mode.mode = (uint8_t)r[1];
        m->u.mode.nonce = nonce;
        return 1;
    case TWSBR_MSG_ADVANCE:
        m->u.advance.periods = (uint8_t)r[1];
        return 1;
    case TWSBR_MSG_HEARTBEAT_HOST:
        m->u.heartbeat_host.status = (uint8_t)r[1];
        return 1;
    default:
        return 0;
    }
}

/* a firmware message into its row */
static void unpack(const twsbr_msg_t *m, int32_t *r)
{
    int k;
    for (k = 0; k < OUT_ROW; ++k) {
        r[k] = 0;
    }
    r[0] = m->id;
    r[1] = m->seq;
    switch (m->id) {
    case TWSBR_MSG_COMMAND:
        r[2] = m->u.command.ack;
        r[3] = m->u.command.duty_l;
        r[4] = m->u.command.duty_r;
        r[5] = m->u.command.cycles;
        break;
    case TWSBR_MSG_TELEMETRY:
        r[2] = m->u.telemetry.sigma;
        r[3] = m->u.telemetry.status;
        r[4] = m->u.telemetry.faults;
        r[5] = m->u.telemetry.isr_cycles;
        break;
    case TWSBR_MSG_HEARTBEAT_FW:
        r[2] = m->u.heartbeat_fw.status;
        r[3] = m->u.heartbeat_fw.faults;
        r[4] = m->u.heartbeat_fw.rx_bad;
        break;
    case TWSBR_MSG_HELLO:
        r[2] = m->u.hello.nonce;
        r[3] = m->u.hello.caps;
        r[4] = m->u.hello.profile;
        r[5] = m->u.hello.reset;
        r[6] = m->u.hello.mode;
        break;
    default:
        break;
    }
}

int32_t twsbr_sil_exchange(twsbr_sil_t *s, int32_t n, int32_t n_msg, const int32_t *in, int32_t *out, int32_t *count)
{
    int32_t i, j;
    for (i = 0; i < n; ++i) {
        twsbr_sil_t *si = &s[i];
        si->n_out = 0;
        for (j = 0; j < n_msg; ++j) {
            twsbr_msg_t m;
            if (!pack(&m, &in[(i * n_msg + j) * IN_ROW], si->rt.nonce)) { /* the nonce its hello would announce */
                return -1;
            }
            m.seq = si->seq++;
            twsbr_rt_message(&si->rt, &m);
        }
        for (j = 0; j < si->n_out; ++j) {
            unpack(&si->out[j], &out[(i * TWSBR_SIL_OUTBOX + j) * OUT_ROW]);
        }
        count[i] = si->n_out;
    }
    return 0;
}
