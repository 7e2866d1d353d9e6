"""The estimators in double precision: what the firmware's estimator computes, as a reference.

Raw readings (:mod:`twsbr.plant.sensors`) -> the controller's state, every period, the way
the firmware does it (docs/sensors.md):

* :class:`Calibration`: at boot, ``2^k`` readings of a robot held still are averaged
  (gyro bias, accelerometer pitch); a reading outside the stillness limits restarts
  it, as ``firmware/src/twsbr_calib.c`` does, with the same integer arithmetic.
* :class:`KalmanEstimator`: the designed filters of gains.json
  (:class:`~twsbr.contract.Filter`), started from the calibration.
* :class:`ComplementaryEstimator`: the baseline filter.

:class:`EstimatorController` closes the loop through one of them with the
double-precision laws: the sensor-mode reference of ``twsbr synth`` and of the HIL
comparison.
"""

from __future__ import annotations

import math

import numpy as np

from twsbr.contract import Estimator, Gains, Law, Sensors

from .laws import balance_u1, sliding_variable, steering_u2
from .loop import Command, Observation


def wrap_delta(now: int, before: int) -> int:
    """The difference of two wrapping int16 counters, as the int16 it is modulo 2^16."""
    return ((now - before + 32768) & 0xFFFF) - 32768


def still_limits(sensors: Sensors, estimator: Estimator) -> tuple[int, int]:
    """The calibration's stillness limits in raw LSB: (gyro max - min, acc_x max - min)."""
    s = estimator.settings
    return (min(32767, int(s.still_rate * sensors.gyro_lsb_per_rad_s)),
            min(32767, int(s.still_acc * sensors.acc_lsb_per_g)))


class Calibration:
    """Averages ``2^log2`` still readings; motion (an encoder tick, a gyro or accelerometer
    excursion beyond the limits) restarts it from the reading that moved."""

    def __init__(self, log2: int, gyro_range: int, acc_range: int):
        self.log2, self.gyro_range, self.acc_range = log2, gyro_range, acc_range
        self.done = False
        self._first = None

    def _restart(self, raw) -> None:
        self._first = (raw["enc_l"], raw["enc_r"])
        self._g = [raw["gyro_y"]] * 2
        self._a = [raw["acc_x"]] * 2
        self._gsum, self._asum, self._n = raw["gyro_y"], raw["acc_x"], 1

    def feed(self, raw) -> bool:
        """One reading; True once the calibration is complete (it then ignores readings)."""
        if self.done:
            return True
        if self._first is None:
            self._restart(raw)
        else:
            g, a = raw["gyro_y"], raw["acc_x"]
            lo_g, hi_g = min(self._g[0], g), max(self._g[1], g)
            lo_a, hi_a = min(self._a[0], a), max(self._a[1], a)
            if (raw["enc_l"], raw["enc_r"]) != self._first or hi_g - lo_g > self.gyro_range or hi_a - lo_a > self.acc_range:
                self._restart(raw)
            else:
                self._g, self._a = [lo_g, hi_g], [lo_a, hi_a]
                self._gsum += g
                self._asum += a
                self._n += 1
        if self._n == 1 << self.log2:
            half = (1 << self.log2) >> 1
            self.gyro_mean = (self._gsum + half) >> self.log2
            self.acc_mean = (self._asum + half) >> self.log2
            self.done = True
        return self.done


def calibration_of(gains: Gains) -> Calibration:
    return Calibration(gains.estimator.calibration_log2, *still_limits(gains.sensors, gains.estimator))


def _clamp(v: float, lim: float) -> float:
    return -lim if v < -lim else lim if v > lim else v


class KalmanEstimator:
    """The designed filters (:class:`~twsbr.contract.Filter`) on raw readings, in double precision.

    ``balance`` / ``steering`` replace the gains' filters (the quantised ones, to compare
    the firmware's arithmetic with exact arithmetic over the same coefficients).
    """

    def __init__(self, gains: Gains, balance=None, steering=None):
        est, s, p = gains.estimator, gains.sensors, gains.plant
        self.M = np.array((balance or est.balance).M)
        self.G = np.array((balance or est.balance).G)
        self.Ms = np.array((steering or est.steering).M)
        self.Gs = np.array((steering or est.steering).G)
        self.theta_tick = math.pi / s.encoder_cpr
        self.phi_tick = 2 * math.pi * p.R / (p.W * s.encoder_cpr)
        self.gyro_unit = 1.0 / s.gyro_lsb_per_rad_s
        self.acc_unit = p.g / s.acc_lsb_per_g  # m/s^2 per LSB
        self.acc_lsb_per_g = s.acc_lsb_per_g
        self.env = gains.envelope

    def start(self, raw, gyro_mean: int, acc_mean: int) -> None:
        """From the calibration: at rest, the pitch the filter's linear model reads from the
        accelerometer (``acc_x = g psi``), the bias from the gyro."""
        self.prev = (raw["enc_l"], raw["enc_r"])
        self.sum = self.dif = 0
        self.z = np.array([0.0, acc_mean / self.acc_lsb_per_g, 0.0, 0.0, gyro_mean * self.gyro_unit])
        self.zs = np.zeros(2)

    def inputs(self, raw, u1: float, u2: float) -> tuple[np.ndarray, np.ndarray]:
        """The filters' input vectors of this period (and the counters' update)."""
        dl = wrap_delta(raw["enc_l"], self.prev[0])
        dr = wrap_delta(raw["enc_r"], self.prev[1])
        self.prev = (raw["enc_l"], raw["enc_r"])
        self.sum += dl + dr
        self.dif += dr - dl
        return (np.array([u1, (dl + dr) * self.theta_tick, raw["gyro_y"] * self.gyro_unit, raw["acc_x"] * self.acc_unit]),
                np.array([u2, (dr - dl) * self.phi_tick]))

    def update(self, raw, u1: float, u2: float) -> tuple:
        """The state estimate from this period's readings and the inputs held over the last."""
        v, vs = self.inputs(raw, u1, u2)
        self.z = self.M @ self.z + self.G @ v
        self.zs = self.Ms @ self.zs + self.Gs @ vs
        e, z, zs = self.env, self.z, self.zs
        return (_clamp(self.sum * self.theta_tick + z[0], e.theta), _clamp(z[1], e.psi), _clamp(z[2], e.dtheta),
                _clamp(z[3], e.dpsi), _clamp(self.dif * self.phi_tick + zs[0], e.phi), _clamp(zs[1], e.dphi))


class ComplementaryEstimator:
    """The baseline: pitch from the gyro (less the calibrated bias) pulled towards the
    accelerometer with time constant ``filter_tau``; wheel and yaw rates from low-passed
    encoder differences (``rate_tau``)."""

    def __init__(self, gains: Gains):
        s, p = gains.sensors, gains.plant
        self.T = gains.T
        self.c = gains.T / s.filter_tau
        self.b = gains.T / (s.rate_tau + gains.T)
        self.theta_tick = math.pi / s.encoder_cpr
        self.phi_tick = 2 * math.pi * p.R / (p.W * s.encoder_cpr)
        self.gyro_lsb = s.gyro_lsb_per_rad_s
        self.acc_lsb = s.acc_lsb_per_g
        self.env = gains.envelope

    def start(self, raw, gyro_mean: int, acc_mean: int) -> None:
        self.prev = (raw["enc_l"], raw["enc_r"])
        self.sum = self.dif = 0
        self.bias = gyro_mean
        self.psi = acc_mean / self.acc_lsb
        self.dtheta = self.dphi = 0.0

    def update(self, raw, u1: float, u2: float) -> tuple:
        dl = wrap_delta(raw["enc_l"], self.prev[0])
        dr = wrap_delta(raw["enc_r"], self.prev[1])
        self.prev = (raw["enc_l"], raw["enc_r"])
        self.sum += dl + dr
        self.dif += dr - dl
        e = self.env
        self.dtheta += ((dl + dr) * self.theta_tick / self.T - self.dtheta) * self.b
        self.dphi += ((dr - dl) * self.phi_tick / self.T - self.dphi) * self.b
        dpsi = _clamp((raw["gyro_y"] - self.bias) / self.gyro_lsb, e.dpsi)
        self.psi += self.T * dpsi
        self.psi = _clamp(self.psi + (raw["acc_x"] / self.acc_lsb - self.psi) * self.c, e.psi)
        return (_clamp(self.sum * self.theta_tick, e.theta), self.psi, _clamp(self.dtheta, e.dtheta), dpsi,
                _clamp(self.dif * self.phi_tick, e.phi), _clamp(self.dphi, e.dphi))


def estimator_of(gains: Gains):
    """The double-precision estimator of the gains' kind."""
    return KalmanEstimator(gains) if gains.estimator.kind == "kalman" else ComplementaryEstimator(gains)


class EstimatorController:
    """Sensor mode in double precision: calibration, estimator, laws, the voltage clamp.

    Like the firmware it drives the motors only once calibrated (before that, and if the
    calibration never completes, the wheels get 0 V), and it feeds the estimator the
    voltages it applied over the last period.
    """

    target, transport, realtime = "python", "none", False

    def __init__(self, gains: Gains, balance: Law, steering: Law | None, names: tuple[str, str | None] = ("", None),
                 estimator=None):
        self.law_b, self.law_s = balance, steering
        self.limit = gains.actuator.limit
        self.per_volt = gains.actuator.pwm_top / gains.actuator.supply_voltage
        self.balance, self.steering = names
        self.hold = 1 << gains.estimator.calibration_log2
        self.calibration = calibration_of(gains)
        self.estimator = estimator if estimator is not None else estimator_of(gains)
        self.started = False
        self.u = (0.0, 0.0)
        self.estimates: list[tuple] = []  # the state estimate of every period, for comparisons

    def start(self, obs: Observation, held=()) -> None:
        for raw in held:
            if self.calibration.feed(raw):
                if not self.started:
                    self.estimator.start(raw, self.calibration.gyro_mean, self.calibration.acc_mean)
                    self.started = True
                else:
                    self.estimator.update(raw, 0.0, 0.0)

    def step(self, obs: Observation) -> Command:
        if not self.started:
            self.estimates.append((math.nan,) * 6)
            return Command(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        x = self.estimator.update(obs.raw, *self.u)
        self.estimates.append(x)
        law_b = self.law_b
        s = 0.0 if law_b.is_linear else sliding_variable(law_b, x[:4])
        u1 = balance_u1(law_b, x[:4])
        u2 = steering_u2(self.law_s, x[4], x[5], obs.ref) if self.law_s is not None else 0.0
        cmd_l, cmd_r = 0.5 * (u1 - u2), 0.5 * (u1 + u2)
        v_l, v_r = _clamp(cmd_l, self.limit), _clamp(cmd_r, self.limit)
        self.u = (v_l + v_r, v_r - v_l)
        return Command(v_l, v_r, cmd_l, cmd_r, v_l * self.per_volt, v_r * self.per_volt, s)

    def finish(self) -> None:
        pass
