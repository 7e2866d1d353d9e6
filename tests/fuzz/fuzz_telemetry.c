/*
 * fuzz_telemetry.c - libFuzzer target: the runtime of the standalone+telemetry profile (the
 * robot's own firmware with its link: twsbr_runtime.c with the fixed-point law, the boot
 * calibration and the estimator) driven by arbitrary ticks and commands.
 *
 * Input: records, each starting with a kind byte k; k % 7 selects:
 *   0     a timer tick: 11 more bytes, the raw sensors hal_sensors() returns during it
 *         (enc_l, enc_r, gyro_y, acc_x, acc_z, int16 little-endian) and whether the IMU
 *         answered (bit 0 of the last byte set: it did not);
 *   1..6  a command the profile takes (fuzz_ids[]): 7 more bytes, as fuzz_runtime.c's.
 *
 * The harness keeps a model of what twsbr_runtime.c's header comment, docs/board.md and
 * docs/protocol.md say: the mode (standalone or check, of the last valid mode message),
 * whether automatic arming is allowed (not after a disarm until an arm or a mode message),
 * the open-loop drive left in check mode, the gains of the last accepted gain command, and
 * the latched faults.  Asserted after every event:
 *  - |duty| <= TWSBR_DUTY_LIMIT_Q, in commands and at the motors;
 *  - the motors run only armed in standalone mode, or in check mode for the periods of an
 *    accepted drive command, at its duties clamped to the limit; the firmware is never
 *    armed in check mode;
 *  - it arms only on a tick, in standalone mode, with automatic arming allowed, the IMU
 *    answering and the calibration's mean acc_x within TWSBR_ARM_ACC (upright); a disarm
 *    or a mode message disarms;
 *  - while it calibrates (status without `calibrated`) the state it reports and steps on is
 *    zero: no step runs on an estimate from before the calibration;
 *  - a step with |psi| > TWSBR_TIP_OVER_Q leaves it disarmed with the motors off; a tick
 *    on which the IMU does not answer disarms and sets the sensor fault;
 *  - armed in standalone, the motors get the law's duties on the estimate it reports (scaled by the
 *    gains, grown by the dead band past the driver)
 *    (estimate_a/b), scaled as docs/board.md says: balance part (l + r)/2 by gain_bal/128,
 *    steering part (r - l)/2 by gain_st/128; a gain above 128 is refused (arm refused) and
 *    the gains stay; a drive outside check mode is refused likewise;
 *  - every tick reports: command and telemetry, then the estimate (standalone) or the raw
 *    readings it was given (check mode);
 *  - a fault bit (but saturated) stays set in the firmware and in every report until the
 *    firmware arms again.
 */
#include <string.h>

#include "fuzz_rt.h"
#include "twsbr_board.h"
#include "twsbr_hal.h"
#include "twsbr_params.h"

#define FUZZ_TICK_LEN 12u
#define FUZZ_MSG_LEN 8u

/* the commands of the profile, in the order of codegen/protocol.py's SCHEMA */
static const uint8_t fuzz_ids[] = {TWSBR_MSG_REFERENCE, TWSBR_MSG_ARM, TWSBR_MSG_MODE, TWSBR_MSG_HEARTBEAT_HOST,
                                   TWSBR_MSG_DRIVE, TWSBR_MSG_GAIN};
#define FUZZ_KINDS (1u + sizeof fuzz_ids)

typedef struct {
    uint8_t mode;
    uint8_t auto_arm;
    uint8_t drive;            /* check-mode periods of open-loop drive left */
    int16_t drive_l, drive_r; /* its duties, clamped */
    uint8_t gain_bal, gain_st;
    uint8_t faults; /* latched */
} fuzz_model_t;

static fuzz_model_t fuzz_model;
static uint8_t fuzz_imu_fault;
static int16_t fuzz_motor[2];
static uint8_t fuzz_motor_calls;
static twsbr_state_q_t fuzz_x_step;

static int16_t fuzz_clamp(int16_t d)
{
    return d > TWSBR_DUTY_LIMIT_Q ? TWSBR_DUTY_LIMIT_Q : (d < -TWSBR_DUTY_LIMIT_Q ? (int16_t)-TWSBR_DUTY_LIMIT_Q : d);
}

/* the HAL: firmware/sil/hal_clockless.c, and motors recorded, sensors from the input */
void hal_motors(int16_t duty_l, int16_t duty_r)
{
    FUZZ_CHECK(fuzz_abs(duty_l) <= TWSBR_DUTY_LIMIT_Q && fuzz_abs(duty_r) <= TWSBR_DUTY_LIMIT_Q,
               "|motor duty| <= TWSBR_DUTY_LIMIT_Q");
    fuzz_motor[0] = duty_l;
    fuzz_motor[1] = duty_r;
    fuzz_x_step = fuzz_rt.x; /* the state of the step that drives them (the tick may clear it after) */
    ++fuzz_motor_calls;
}

uint8_t hal_sensor_fault(void)
{
    return fuzz_imu_fault;
}

int16_t hal_yaw_rate(void)
{
    return (int16_t)(fuzz_sensor[0] ^ fuzz_sensor[1]); /* any value: it is only reported */
}

void hal_led(uint8_t on)
{
    (void)on;
}

/* the duties docs/board.md says the gain command makes of the law's */
static void fuzz_scaled(const twsbr_out_t *law, int16_t *l, int16_t *r)
{
    const int32_t sum = (int32_t)law->duty_l + law->duty_r, diff = (int32_t)law->duty_r - law->duty_l;
    const int32_t bal = sum * fuzz_model.gain_bal, st = diff * fuzz_model.gain_st;
    *l = (int16_t)((bal - st) >> 8); /* floor */
    *r = (int16_t)((bal + st) >> 8);
    if (fuzz_model.gain_bal == 128u && fuzz_model.gain_st == 128u) {
        FUZZ_CHECK(*l == law->duty_l && *r == law->duty_r, "as designed the gains leave the law's duties as they are");
    }
}

/* docs/effects.md: past the driver, a non-zero duty grows by the dead band, clamped to the limit */
static int16_t fuzz_past_dead_band(int16_t d)
{
    int32_t v = d == 0 ? 0 : (d > 0 ? (int32_t)d + TWSBR_DEAD_BAND_Q : (int32_t)d - TWSBR_DEAD_BAND_Q);
    v = v > TWSBR_DUTY_LIMIT_Q ? TWSBR_DUTY_LIMIT_Q : v < -TWSBR_DUTY_LIMIT_Q ? -TWSBR_DUTY_LIMIT_Q : v;
    return (int16_t)v;
}

static void fuzz_check_reports(uint8_t latched_before, uint8_t newly_armed, uint8_t *reported)
{
    uint8_t k;
    for (k = 0; k < fuzz_n_out; ++k) {
        const twsbr_msg_t *o = &fuzz_out[k];
        if (o->id == TWSBR_MSG_COMMAND) {
            FUZZ_CHECK(fuzz_abs(o->u.command.duty_l) <= TWSBR_DUTY_LIMIT_Q
                           && fuzz_abs(o->u.command.duty_r) <= TWSBR_DUTY_LIMIT_Q,
                       "|command duty| <= TWSBR_DUTY_LIMIT_Q");
        } else if (o->id == TWSBR_MSG_TELEMETRY) {
            const uint8_t faults = (uint8_t)(o->u.telemetry.faults & ~TWSBR_FAULT_SATURATED);
            FUZZ_CHECK(newly_armed || (faults & latched_before) == latched_before, "every report carries the latched faults");
            FUZZ_CHECK(!(o->u.telemetry.status & TWSBR_STATUS_ARMED) == !fuzz_rt.armed, "the telemetry says whether it is armed");
            *reported |= faults;
        }
    }
}

static void fuzz_tick(const uint8_t *p, uint8_t latched_before)
{
    const fuzz_model_t *md = &fuzz_model;
    const uint8_t armed_before = fuzz_rt.armed;
    uint8_t reported = 0, k;
    for (k = 0; k < 5u; ++k) {
        fuzz_sensor[k] = (int16_t)fuzz_rd16(&p[2u * k]);
    }
    fuzz_imu_fault = (uint8_t)(p[10] & 1u);
    fuzz_motor_calls = 0;
    twsbr_rt_tick(&fuzz_rt);
    FUZZ_CHECK(fuzz_motor_calls >= 1u, "every tick sets the motors");
    FUZZ_CHECK(fuzz_n_out == 4u && fuzz_out[0].id == TWSBR_MSG_COMMAND && fuzz_out[1].id == TWSBR_MSG_TELEMETRY,
               "every tick reports: command, telemetry and two more");
    FUZZ_CHECK(fuzz_out[0].u.command.duty_l == fuzz_motor[0] && fuzz_out[0].u.command.duty_r == fuzz_motor[1],
               "the command reports the duties at the motors");
    if (!armed_before && fuzz_rt.armed) {
        FUZZ_CHECK(md->mode == TWSBR_MODE_STANDALONE, "it arms only in standalone mode");
        FUZZ_CHECK(md->auto_arm, "it does not arm itself after a disarm until an arm or a mode message");
        FUZZ_CHECK(!fuzz_imu_fault, "it does not arm while the IMU does not answer");
        FUZZ_CHECK(fuzz_abs(fuzz_rt.cal.mean[TWSBR_CAL_ACC]) <= TWSBR_ARM_ACC, "it arms only calibrated upright");
    }
    if (fuzz_imu_fault) {
        FUZZ_CHECK(!fuzz_rt.armed && (fuzz_rt.faults & TWSBR_FAULT_SENSOR), "an IMU that does not answer disarms");
    }
    if (md->mode == TWSBR_MODE_CHECK) {
        FUZZ_CHECK(!fuzz_rt.armed, "never armed in check mode");
        FUZZ_CHECK(fuzz_out[2].id == TWSBR_MSG_SENSORS_A && fuzz_out[3].id == TWSBR_MSG_SENSORS_B
                       && fuzz_out[2].u.sensors_a.enc_l == fuzz_sensor[0] && fuzz_out[2].u.sensors_a.enc_r == fuzz_sensor[1]
                       && fuzz_out[2].u.sensors_a.gyro_y == fuzz_sensor[2] && fuzz_out[3].u.sensors_b.acc_x == fuzz_sensor[3]
                       && fuzz_out[3].u.sensors_b.acc_z == fuzz_sensor[4],
                   "check mode reports the readings of the period");
        if (fuzz_model.drive) {
            FUZZ_CHECK(fuzz_motor[0] == md->drive_l && fuzz_motor[1] == md->drive_r,
                       "check mode drives the drive command's duties, clamped");
            --fuzz_model.drive;
        } else {
            FUZZ_CHECK(fuzz_motor[0] == 0 && fuzz_motor[1] == 0, "check mode drives only for a drive command's periods");
        }
    } else {
        const twsbr_state_q_t *x = &fuzz_x_step;
        FUZZ_CHECK(fuzz_out[2].id == TWSBR_MSG_ESTIMATE_A && fuzz_out[3].id == TWSBR_MSG_ESTIMATE_B
                       && fuzz_out[2].u.estimate_a.theta == x->theta && fuzz_out[2].u.estimate_a.psi == x->psi
                       && fuzz_out[2].u.estimate_a.dtheta == x->dtheta && fuzz_out[3].u.estimate_b.dpsi == x->dpsi
                       && fuzz_out[3].u.estimate_b.phi == x->phi && fuzz_out[3].u.estimate_b.dphi == x->dphi,
                   "standalone reports the estimate the step used");
        if (!(fuzz_out[1].u.telemetry.status & TWSBR_STATUS_CALIBRATED)) {
            FUZZ_CHECK(x->theta == 0 && x->psi == 0 && x->dtheta == 0 && x->dpsi == 0 && x->phi == 0 && x->dphi == 0,
                       "no estimate while it calibrates: the state is zero");
        }
        if (fuzz_abs(x->psi) > TWSBR_TIP_OVER_Q) {
            FUZZ_CHECK(!fuzz_rt.armed, "a step beyond the tip-over limit disarms");
        }
        if (fuzz_rt.armed && armed_before) {
            twsbr_out_t law;
            int16_t l, r;
            twsbr_ctrl_step_q(x, &fuzz_rt.r, &law);
            fuzz_scaled(&law, &l, &r);
            FUZZ_CHECK(fuzz_motor[0] == fuzz_past_dead_band(l) && fuzz_motor[1] == fuzz_past_dead_band(r),
                       "armed, the motors get the law's duties, scaled by the gains, past the dead band");
        } else if (!fuzz_rt.armed) {
            FUZZ_CHECK(fuzz_motor[0] == 0 && fuzz_motor[1] == 0, "the motors are off while disarmed");
        }
    }
    fuzz_check_reports(latched_before, (uint8_t)(fuzz_rt.armed && !armed_before), &reported);
    if (!(fuzz_rt.armed && !armed_before)) {
        FUZZ_CHECK((fuzz_rt.faults & latched_before) == latched_before, "a fault stays latched until it arms again");
    }
    fuzz_model.faults = (fuzz_rt.armed && !armed_before) ? fuzz_rt.faults : (uint8_t)(latched_before | fuzz_rt.faults | reported);
}

static void fuzz_message(uint8_t id, uint8_t seq, const uint8_t *p, uint8_t latched_before)
{
    fuzz_model_t *md = &fuzz_model;
    twsbr_msg_t m;
    const int16_t a = (int16_t)fuzz_rd16(p), b = (int16_t)fuzz_rd16(p + 2), c = (int16_t)fuzz_rd16(p + 4);
    const uint8_t armed_before = fuzz_rt.armed, refused_before = (uint8_t)(fuzz_rt.faults & TWSBR_FAULT_ARM_REFUSED);
    memset(&m, 0, sizeof m);
    m.id = id;
    m.seq = seq;
    switch (id) {
    case TWSBR_MSG_REFERENCE:
        m.u.reference.phi_r = a;
        m.u.reference.dphi_r = b;
        m.u.reference.ddphi_r = c;
        break;
    case TWSBR_MSG_ARM:
        m.u.arm.arm = p[0];
        break;
    case TWSBR_MSG_MODE:
        m.u.mode.mode = p[0];
        break;
    case TWSBR_MSG_HEARTBEAT_HOST:
        m.u.heartbeat_host.status = p[0];
        break;
    case TWSBR_MSG_DRIVE:
        m.u.drive.duty_l = a;
        m.u.drive.duty_r = b;
        m.u.drive.periods = p[4];
        break;
    default: /* TWSBR_MSG_GAIN */
        m.u.gain.balance = p[0];
        m.u.gain.steering = p[1];
        break;
    }
    fuzz_n_out = 0;
    fuzz_motor_calls = 0;
    twsbr_rt_message(&fuzz_rt, &m);
    FUZZ_CHECK(fuzz_n_out == 0u, "a command is not answered");
    FUZZ_CHECK(armed_before || !fuzz_rt.armed, "no command arms it at once: it arms from a calibration");
    switch (id) {
    case TWSBR_MSG_ARM:
        if (p[0] == 0u) {
            FUZZ_CHECK(!fuzz_rt.armed && fuzz_motor[0] == 0 && fuzz_motor[1] == 0, "a disarm disarms and stops the motors");
            md->auto_arm = 0;
        } else if (p[0] == 1u && md->mode == TWSBR_MODE_STANDALONE) {
            md->auto_arm = 1;
        } else {
            FUZZ_CHECK(fuzz_rt.faults & TWSBR_FAULT_ARM_REFUSED, "an arm other than 1, or in check mode, is refused");
        }
        break;
    case TWSBR_MSG_MODE:
        if (p[0] == TWSBR_MODE_STANDALONE || p[0] == TWSBR_MODE_CHECK) {
            FUZZ_CHECK(!fuzz_rt.armed, "a mode message disarms");
            md->mode = p[0];
            md->auto_arm = (uint8_t)(p[0] == TWSBR_MODE_STANDALONE);
            md->drive = 0;
        }
        break;
    case TWSBR_MSG_DRIVE:
        if (md->mode == TWSBR_MODE_CHECK) {
            md->drive = p[4];
            md->drive_l = fuzz_clamp(a);
            md->drive_r = fuzz_clamp(b);
        } else {
            FUZZ_CHECK(fuzz_rt.faults & TWSBR_FAULT_ARM_REFUSED, "a drive outside check mode is refused");
        }
        break;
    case TWSBR_MSG_GAIN:
        if (p[0] <= 128u && p[1] <= 128u) {
            md->gain_bal = p[0];
            md->gain_st = p[1];
        } else {
            FUZZ_CHECK(fuzz_rt.faults & TWSBR_FAULT_ARM_REFUSED, "a gain above the design is refused");
        }
        break;
    default:
        break;
    }
    if (!(fuzz_rt.faults & TWSBR_FAULT_ARM_REFUSED)) {
        FUZZ_CHECK(!refused_before, "arm refused stays latched");
    }
    FUZZ_CHECK((fuzz_rt.faults & latched_before) == latched_before, "a command clears no fault");
    md->faults = (uint8_t)(latched_before | fuzz_rt.faults);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    size_t i = 0;
    uint8_t seq = 0;
    twsbr_rt_init(&fuzz_rt);
    memset(&fuzz_model, 0, sizeof fuzz_model);
    fuzz_model.mode = TWSBR_MODE_STANDALONE;
    fuzz_model.auto_arm = 1;
    fuzz_model.gain_bal = fuzz_model.gain_st = 128u;
    fuzz_motor[0] = fuzz_motor[1] = 0;
    FUZZ_CHECK(!fuzz_rt.armed && fuzz_rt.mode == TWSBR_MODE_STANDALONE, "it boots disarmed in standalone mode");
    while (i < size) {
        const uint8_t kind = (uint8_t)(data[i] % FUZZ_KINDS);
        const uint8_t latched = fuzz_model.faults;
        if (kind == 0u) {
            if (i + FUZZ_TICK_LEN > size) {
                break;
            }
            fuzz_n_out = 0;
            fuzz_tick(&data[i + 1u], latched);
            i += FUZZ_TICK_LEN;
        } else {
            if (i + FUZZ_MSG_LEN > size) {
                break;
            }
            seq = (uint8_t)(seq + data[i + 1u]);
            fuzz_message(fuzz_ids[kind - 1u], seq, &data[i + 2u], latched);
            i += FUZZ_MSG_LEN;
        }
    }
    return 0;
}
