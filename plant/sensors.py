"""Raw sensor readings of the plant, as the firmware's HAL delivers them (docs/sensors.md).

* Encoders: ticks of each wheel, ``theta_l,r = theta -+ phi W / (2R)`` (Eq. 1),
  ``cpr`` ticks per wheel revolution, as wrapping int16 counters.
* Gyro: pitch rate ``dpsi`` in LSB (``gyro_lsb_per_rad_s``), plus a bias (constant, or drifting
  by a fixed step per reading) and noise.
* Accelerometer: the specific force at the body's centre of mass on the body axes,
  in LSB (``acc_lsb_per_g``) plus noise.  ``acc_z`` runs along the body up,
  ``acc_x`` perpendicular to it and backwards, so that at rest
  ``acc_x = g sin psi`` and ``acc_z = g cos psi``.
"""

from __future__ import annotations

import math

import numpy as np

from twsbr.contract import Plant, Sensors


def _i16(v: float) -> int:
    return int(max(-32768, min(32767, round(v))))


def _wrap16(v: int) -> int:
    return ((v + 32768) & 0xFFFF) - 32768


class SensorModel:
    """Turns the plant state (and its derivative) into quantised raw readings."""

    def __init__(self, plant: Plant, sensors: Sensors, gyro_noise: float = 0.0, acc_noise: float = 0.0, seed: int = 1,
                 gyro_bias: float = 0.0, gyro_drift: float = 0.0):
        self.p = plant
        self.cpr = sensors.encoder_cpr
        self.gyro_lsb = sensors.gyro_lsb_per_rad_s
        self.acc_lsb = sensors.acc_lsb_per_g
        self.gyro_noise = gyro_noise
        self.acc_noise = acc_noise
        self.gyro_bias = gyro_bias  # raw LSB at the first reading
        self.gyro_drift = gyro_drift  # raw LSB added to the bias at every reading after it
        self.rng = np.random.default_rng(seed)

    def held(self, x0, n: int) -> list[dict]:
        """``n`` readings of the robot held still at the pose of ``x0`` (no velocity, no
        acceleration): what the boot calibration sees before the robot is let go."""
        x = (x0[0], x0[1], 0.0, 0.0, x0[4], 0.0)
        zero = (0.0,) * 6
        return [self.read(x, zero) for _ in range(n)]

    def _bias(self) -> float:
        b = self.gyro_bias
        self.gyro_bias += self.gyro_drift
        return b

    def read(self, x, xdot) -> dict:
        p = self.p
        theta, psi, dth, dpsi, phi, _ = x
        ddth, ddpsi = xdot[2], xdot[3]
        half = phi * p.W / (2 * p.R)
        ticks = self.cpr / (2 * math.pi)
        enc_l = _wrap16(int(math.floor((theta - half) * ticks)))
        enc_r = _wrap16(int(math.floor((theta + half) * ticks)))
        L = p.H / 2
        s, c = math.sin(psi), math.cos(psi)
        ax = p.R * ddth + L * (ddpsi * c - dpsi * dpsi * s)
        az = -L * (ddpsi * s + dpsi * dpsi * c)
        f_back = (az + p.g) * s - ax * c
        f_up = ax * s + (az + p.g) * c
        n = self.rng.standard_normal(3) if (self.gyro_noise or self.acc_noise) else (0.0, 0.0, 0.0)
        k = self.acc_lsb / p.g
        return {
            "enc_l": enc_l,
            "enc_r": enc_r,
            "gyro_y": _i16(dpsi * self.gyro_lsb + self._bias() + self.gyro_noise * n[0]),
            "acc_x": _i16(f_back * k + self.acc_noise * n[1]),
            "acc_z": _i16(f_up * k + self.acc_noise * n[2]),
        }
