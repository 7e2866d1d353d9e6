/*
 * fuzz_runtime.c - libFuzzer target: the firmware runtime (twsbr_runtime.c with the
 * fixed-point law and the estimator) driven by arbitrary events.
 *
 * Input: records, each starting with a kind byte k; k % 10 selects:
 *   0     a timer tick: 11 more bytes, the raw sensors hal_sensors() returns during it
 *         (enc_l, enc_r, gyro_y, acc_x, acc_z, int16 little-endian) and the timer periods since
 *         the last tick, 1 + (last byte & 1) (2: the loop missed one);
 *   1..9  a message of the host side (fuzz_ids[]): 7 more bytes, the seq as the difference
 *         to the previous message's seq (any seq; 1 is the next), then 6 payload bytes
 *         (int16 fields little-endian in schema order; a u8 field is the first byte).  A mode
 *         message's nonce is the firmware's (as a harness that asked for its hello sends it)
 *         when bit 0 of its fourth payload byte is set, the fuzzer's second and third bytes
 *         otherwise.
 * A record cut short by the end of the input is dropped.  Messages go straight to
 * twsbr_rt_message(), as if the parser had accepted them (any seq, any order).
 *
 * The harness keeps a model of what the rules of twsbr_runtime.c's header comment and
 * docs/protocol.md say, never of the code: the mode (of the last valid mode message), the
 * latest sample (a state_b or raw_b that follows its first half with the next seq outside
 * standalone, or a standalone tick) and its pitch (from state_a, or the estimate the
 * firmware made of raw readings), the periods without a sample since (advance periods in
 * lockstep, ticks in real time), and the latched faults.  Asserted after every event:
 *  - a command's duties are zero if the firmware was disarmed before the event, is
 *    disarmed after it, or reports itself disarmed in the telemetry that follows;
 *  - |duty| <= TWSBR_DUTY_LIMIT_Q, in commands and at the motors; the motors run only
 *    armed and standalone (in the HIL modes the plant is simulated), and are off while
 *    disarmed;
 *  - after a step (a command) on a sample with |psi| > TWSBR_TIP_OVER_Q the firmware is
 *    disarmed and the step's duties are zero; lockstep answers every sample with a command
 *    acking its seq, standalone steps on every tick;
 *  - arming succeeds only on arm = 1 with a sample fewer than TWSBR_LINK_TIMEOUT periods
 *    old and |psi| <= TWSBR_ARM_MAX_PITCH_Q; arm = 0 and a valid mode message disarm;
 *  - link loss is reported only after TWSBR_LINK_TIMEOUT periods without a sample, and
 *    the firmware is never armed in a HIL mode after that many;
 *  - a fault bit (but saturated, which is not latched) set in the firmware or reported
 *    stays set, in the firmware and in every report, until an arm that may succeed does;
 *  - a tick after a missed period (periods > 1) in a mode the timer drives (real time,
 *    standalone) leaves it disarmed with overrun latched;
 *  - sessions: a mode message whose nonce is not the firmware's is refused: the mode, the armed
 *    state and the faults stay as they were, and the firmware says its hello (at once, or at the
 *    next tick when one went out this period: at most one a period otherwise); an accepted one
 *    draws a new nonce, never 0; every hello names the hil image, its capabilities and its mode.
 */
#include <string.h>

#include "fuzz_rt.h"
#include "twsbr_hal.h"
#include "twsbr_params.h"

#define FUZZ_TICK_LEN 12u
#define FUZZ_MSG_LEN 8u

/* the host messages in the order of codegen/protocol.py's SCHEMA (tools/fuzz.py writes the seeds so) */
static const uint8_t fuzz_ids[] = {TWSBR_MSG_STATE_A, TWSBR_MSG_STATE_B, TWSBR_MSG_RAW_A, TWSBR_MSG_RAW_B, TWSBR_MSG_REFERENCE,
                                   TWSBR_MSG_ARM, TWSBR_MSG_MODE, TWSBR_MSG_HEARTBEAT_HOST, TWSBR_MSG_ADVANCE};
#define FUZZ_KINDS (1u + sizeof fuzz_ids)

typedef struct {
    uint8_t mode;
    uint8_t have_sample;
    int16_t psi;    /* of the latest sample */
    uint32_t stale; /* periods without a sample since it */
    uint8_t have_prev, prev_id, prev_seq;
    int16_t prev_psi; /* of the previous message, if it was state_a */
    uint16_t faults;  /* latched */
    uint8_t hello_owed; /* a refused mode's hello is owed to the next tick */
    uint8_t period_hellos; /* hellos said since the last tick began (its own included) */
} fuzz_model_t;

typedef struct {
    uint8_t is_msg, id, seq, arg; /* arg: the first payload byte */
    uint8_t sample;               /* the event completed a sample */
    uint8_t armed_before;
    uint16_t latched_before;
    uint8_t periods;  /* a tick's */
    uint8_t refused;  /* a mode message with another nonce */
    uint16_t nonce_before, faults_before;
    uint8_t mode_before;
} fuzz_event_t;

static fuzz_model_t fuzz_model;
static uint8_t fuzz_armed_before;
static int16_t fuzz_motor[2];

/* the HAL: firmware/sil/hal_clockless.c, and motors checked when driven, sensors from the input */
void hal_motors(int16_t duty_l, int16_t duty_r)
{
    FUZZ_CHECK(fuzz_abs(duty_l) <= TWSBR_DUTY_LIMIT_Q && fuzz_abs(duty_r) <= TWSBR_DUTY_LIMIT_Q,
               "|motor duty| <= TWSBR_DUTY_LIMIT_Q");
    if (duty_l != 0 || duty_r != 0) {
        FUZZ_CHECK(fuzz_armed_before && fuzz_rt.armed, "the motors run only while armed");
        FUZZ_CHECK(fuzz_model.mode == TWSBR_MODE_STANDALONE, "the motors run only standalone");
    }
    fuzz_motor[0] = duty_l;
    fuzz_motor[1] = duty_r;
}

static void fuzz_sample(int16_t psi)
{
    fuzz_model.have_sample = 1;
    fuzz_model.psi = psi;
    fuzz_model.stale = 0;
}

static void fuzz_tick(fuzz_event_t *e, const uint8_t *p)
{
    unsigned k;
    for (k = 0; k < 5u; ++k) {
        fuzz_sensor[k] = (int16_t)fuzz_rd16(&p[2u * k]);
    }
    e->periods = (uint8_t)(1u + (p[10] & 1u));
    twsbr_rt_tick(&fuzz_rt, e->periods);
    if (fuzz_model.mode == TWSBR_MODE_STANDALONE) {
        e->sample = 1;
        fuzz_sample(fuzz_rt.x.psi); /* the firmware's estimate from this tick's sensors */
    } else if (fuzz_model.mode == TWSBR_MODE_REALTIME) {
        ++fuzz_model.stale;
    }
}

static void fuzz_message(fuzz_event_t *e, const uint8_t *p)
{
    fuzz_model_t *md = &fuzz_model;
    twsbr_msg_t m;
    const int16_t a = (int16_t)fuzz_rd16(p), b = (int16_t)fuzz_rd16(p + 2), c = (int16_t)fuzz_rd16(p + 4);
    const uint8_t follows = md->have_prev && (uint8_t)(md->prev_seq + 1u) == e->seq;
    memset(&m, 0, sizeof m);
    m.id = e->id;
    m.seq = e->seq;
    switch (e->id) {
    case TWSBR_MSG_STATE_A:
        m.u.state_a.theta = a;
        m.u.state_a.psi = b;
        m.u.state_a.dtheta = c;
        break;
    case TWSBR_MSG_STATE_B:
        m.u.state_b.dpsi = a;
        m.u.state_b.phi = b;
        m.u.state_b.dphi = c;
        break;
    case TWSBR_MSG_RAW_A:
        m.u.raw_a.enc_l = a;
        m.u.raw_a.enc_r = b;
        m.u.raw_a.gyro_y = c;
        break;
    case TWSBR_MSG_RAW_B:
        m.u.raw_b.acc_x = a;
        m.u.raw_b.acc_z = b;
        break;
    case TWSBR_MSG_REFERENCE:
        m.u.reference.phi_r = a;
        m.u.reference.dphi_r = b;
        m.u.reference.ddphi_r = c;
        break;
    case TWSBR_MSG_ARM:
        m.u.arm.arm = e->arg;
        break;
    case TWSBR_MSG_MODE:
        m.u.mode.mode = e->arg;
        m.u.mode.nonce = (p[3] & 1u) ? fuzz_rt.nonce : fuzz_rd16(p + 1);
        e->refused = (uint8_t)(m.u.mode.nonce != fuzz_rt.nonce);
        break;
    case TWSBR_MSG_HEARTBEAT_HOST:
        m.u.heartbeat_host.status = e->arg;
        break;
    default: /* TWSBR_MSG_ADVANCE */
        m.u.advance.periods = e->arg;
        break;
    }
    twsbr_rt_message(&fuzz_rt, &m);
    if (follows && md->mode != TWSBR_MODE_STANDALONE) {
        if (e->id == TWSBR_MSG_STATE_B && md->prev_id == TWSBR_MSG_STATE_A) {
            e->sample = 1;
            fuzz_sample(md->prev_psi);
        } else if (e->id == TWSBR_MSG_RAW_B && md->prev_id == TWSBR_MSG_RAW_A) {
            e->sample = 1;
            fuzz_sample(fuzz_rt.x.psi); /* the firmware's estimate from the raw readings */
        }
    }
    if (e->id == TWSBR_MSG_ADVANCE && md->mode == TWSBR_MODE_LOCKSTEP) {
        md->stale += e->arg;
    }
    if (e->refused) {
        return; /* as if it never came: the firmware keeps its state and its sample pairing */
    }
    if (e->id == TWSBR_MSG_MODE && e->arg <= TWSBR_MODE_STANDALONE) {
        md->mode = e->arg;
    }
    md->have_prev = 1;
    md->prev_id = e->id;
    md->prev_seq = e->seq;
    md->prev_psi = b;
}

static void fuzz_check_event(const fuzz_event_t *e)
{
    const fuzz_model_t *md = &fuzz_model;
    const twsbr_rt_t *rt = &fuzz_rt;
    const uint8_t fresh = md->have_sample && md->stale < TWSBR_LINK_TIMEOUT;
    const uint8_t tipped = md->have_sample && fuzz_abs(md->psi) > TWSBR_TIP_OVER_Q;
    const uint8_t arm1 = e->is_msg && e->id == TWSBR_MSG_ARM && e->arg == 1u;
    const uint8_t may_arm = arm1 && fresh && fuzz_abs(md->psi) <= TWSBR_ARM_MAX_PITCH_Q;
    const uint8_t cleared_ok = may_arm && rt->armed;
    uint8_t commands = 0, acked = 0, hellos = 0, k;
    uint16_t reported = 0;
    for (k = 0; k < fuzz_n_out; ++k) {
        const twsbr_msg_t *o = &fuzz_out[k];
        uint16_t faults;
        if (o->id == TWSBR_MSG_HELLO) {
            ++hellos;
            FUZZ_CHECK(o->u.hello.nonce == rt->nonce && o->u.hello.nonce != 0u, "a hello says the firmware's nonce, never 0");
            FUZZ_CHECK(o->u.hello.profile == TWSBR_PROFILE_HIL && o->u.hello.mode == rt->mode
                           && o->u.hello.caps == (TWSBR_CAP_LOCKSTEP | TWSBR_CAP_REALTIME | TWSBR_CAP_STANDALONE | TWSBR_CAP_SAMPLES),
                       "a hello names the hil image, its capabilities and its mode");
            continue;
        }
        if (o->id == TWSBR_MSG_COMMAND) {
            const uint8_t says_disarmed = (uint8_t)(k + 1u < fuzz_n_out && fuzz_out[k + 1u].id == TWSBR_MSG_TELEMETRY
                                                    && !(fuzz_out[k + 1u].u.telemetry.status & TWSBR_STATUS_ARMED));
            const uint8_t zero = o->u.command.duty_l == 0 && o->u.command.duty_r == 0;
            ++commands;
            acked = (uint8_t)(acked || o->u.command.ack == e->seq);
            FUZZ_CHECK(fuzz_abs(o->u.command.duty_l) <= TWSBR_DUTY_LIMIT_Q
                           && fuzz_abs(o->u.command.duty_r) <= TWSBR_DUTY_LIMIT_Q,
                       "|command duty| <= TWSBR_DUTY_LIMIT_Q");
            FUZZ_CHECK(zero || e->armed_before, "a command's duties are zero if disarmed before the event");
            FUZZ_CHECK(zero || rt->armed, "a command's duties are zero if disarmed after the event");
            FUZZ_CHECK(zero || !says_disarmed, "a command's duties are zero if its telemetry says disarmed");
            FUZZ_CHECK(zero || !tipped, "a step on a sample beyond the tip-over limit has zero duties");
            continue;
        }
        if (o->id == TWSBR_MSG_TELEMETRY) {
            faults = (uint16_t)(o->u.telemetry.faults & ~TWSBR_FAULT_SATURATED);
        } else if (o->id == TWSBR_MSG_HEARTBEAT_FW) {
            faults = o->u.heartbeat_fw.faults;
        } else {
            continue;
        }
        FUZZ_CHECK(cleared_ok || (faults & e->latched_before) == e->latched_before,
                   "every report carries the latched faults");
        reported |= faults;
    }
    if (commands && tipped) {
        FUZZ_CHECK(!rt->armed, "a step on a sample beyond the tip-over limit disarms");
    }
    if (e->sample && md->mode == TWSBR_MODE_LOCKSTEP) {
        FUZZ_CHECK(acked, "lockstep answers every sample with a command acking its seq");
    }
    if (e->sample && md->mode == TWSBR_MODE_STANDALONE) {
        FUZZ_CHECK(commands != 0u, "standalone steps on every tick");
    }
    if (!e->armed_before && rt->armed) {
        FUZZ_CHECK(arm1, "only arm = 1 arms");
        FUZZ_CHECK(fresh, "arming needs a sample fewer than TWSBR_LINK_TIMEOUT periods old");
        FUZZ_CHECK(fuzz_abs(md->psi) <= TWSBR_ARM_MAX_PITCH_Q, "arming needs |psi| <= TWSBR_ARM_MAX_PITCH_Q");
    }
    if (e->is_msg && e->id == TWSBR_MSG_ARM && e->arg == 0u) {
        FUZZ_CHECK(!rt->armed, "arm = 0 disarms");
    }
    if (e->is_msg && e->id == TWSBR_MSG_MODE && e->arg <= TWSBR_MODE_STANDALONE && !e->refused) {
        FUZZ_CHECK(!rt->armed, "a mode message disarms");
    }
    if (!rt->armed) {
        FUZZ_CHECK(fuzz_motor[0] == 0 && fuzz_motor[1] == 0, "the motors are off while disarmed");
    }
    if ((uint8_t)((rt->faults | reported) & ~e->latched_before) & TWSBR_FAULT_LINK_LOSS) {
        FUZZ_CHECK(md->stale >= TWSBR_LINK_TIMEOUT, "no link loss before TWSBR_LINK_TIMEOUT periods without a sample");
    }
    if (rt->armed && md->mode != TWSBR_MODE_STANDALONE) {
        FUZZ_CHECK(md->stale < TWSBR_LINK_TIMEOUT, "TWSBR_LINK_TIMEOUT periods without a sample disarm");
    }
    FUZZ_CHECK(cleared_ok || (rt->faults & e->latched_before) == e->latched_before,
               "a fault stays latched until an accepted arm");
    fuzz_model.faults = cleared_ok ? rt->faults : (uint16_t)(e->latched_before | rt->faults | reported);
    if (!e->is_msg && e->periods > 1u && md->mode != TWSBR_MODE_LOCKSTEP) {
        FUZZ_CHECK(!rt->armed && (rt->faults & TWSBR_FAULT_OVERRUN), "a missed period where the timer drives disarms: overrun");
    }
    FUZZ_CHECK(hellos <= 1u && (e->is_msg ? fuzz_model.period_hellos + hellos : hellos) <= 1u, "at most one hello a period");
    if (e->is_msg && e->id == TWSBR_MSG_MODE) {
        if (e->refused) {
            FUZZ_CHECK(rt->armed == e->armed_before && rt->faults == e->faults_before && rt->nonce == e->nonce_before
                           && rt->mode == e->mode_before,
                       "a mode message with another nonce is refused: nothing changes");
            /* at once, unless one went out this period: then at the next tick */
            FUZZ_CHECK(hellos == 1u || fuzz_model.period_hellos != 0u, "a refused mode is answered with the hello");
            fuzz_model.hello_owed = (uint8_t)(fuzz_model.hello_owed || hellos == 0u);
        } else {
            FUZZ_CHECK(rt->nonce != e->nonce_before && rt->nonce != 0u, "a session draws a new nonce, never 0");
            FUZZ_CHECK(hellos == 0u, "an accepted mode is not answered");
        }
    } else if (e->is_msg) {
        FUZZ_CHECK(hellos == 0u, "only a refused mode is answered with the hello");
    } else {
        FUZZ_CHECK(!fuzz_model.hello_owed || hellos == 1u, "a hello owed is said at the next tick");
        fuzz_model.hello_owed = 0;
        fuzz_model.period_hellos = 0;
    }
    fuzz_model.period_hellos = (uint8_t)(fuzz_model.period_hellos + hellos);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    size_t i = 0;
    uint8_t seq = 0;
    twsbr_rt_init(&fuzz_rt);
    memset(&fuzz_model, 0, sizeof fuzz_model);
    fuzz_model.mode = TWSBR_MODE_LOCKSTEP;
    fuzz_motor[0] = fuzz_motor[1] = 0;
    while (i < size) {
        const uint8_t kind = (uint8_t)(data[i] % FUZZ_KINDS);
        fuzz_event_t e;
        memset(&e, 0, sizeof e);
        e.armed_before = fuzz_armed_before = fuzz_rt.armed;
        e.latched_before = fuzz_model.faults;
        e.nonce_before = fuzz_rt.nonce;
        e.faults_before = fuzz_rt.faults;
        e.mode_before = fuzz_rt.mode;
        fuzz_n_out = 0;
        if (kind == 0u) {
            if (i + FUZZ_TICK_LEN > size) {
                break;
            }
            fuzz_tick(&e, &data[i + 1u]);
            i += FUZZ_TICK_LEN;
        } else {
            if (i + FUZZ_MSG_LEN > size) {
                break;
            }
            seq = (uint8_t)(seq + data[i + 1u]);
            e.is_msg = 1;
            e.id = fuzz_ids[kind - 1u];
            e.seq = seq;
            e.arg = data[i + 2u];
            fuzz_message(&e, &data[i + 2u]);
            i += FUZZ_MSG_LEN;
        }
        fuzz_check_event(&e);
    }
    return 0;
}
