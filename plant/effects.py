"""What a real robot adds to the model of Eqs. 14-26 (docs/effects.md).

The paper's plant is ideal: the wheel voltage is what the controller asked for, the motor
has viscous friction only, the sensors read the state at the sampling instant and every
period runs.  A robot on the floor has, each a field with a default taken from the robot
file (or gains.json) and a scenario's ``[effects]`` / ``[timing]`` tables to change it:

* drivetrain (every mode): the driver's dead band (``[actuator] dead_band``, a share of the duty), the battery's
  charge (``supply``, a factor on ``supply_voltage``) and internal resistance
  (``[actuator] battery_resistance``: the supply sags with the motors' current), Coulomb and
  static friction between body and motor (``[plant] fc``, ``fs``);
* sensors (sensor mode): the IMU's digital low-pass as its group delay (``[sensors]
  bandwidth`` selects the MPU-6050's DLPF_CFG; the register map gives its delay, the gyro's
  for both sensors: the accelerometer's is within 0.1 ms of it but at DLPF_CFG 0), the IMU's
  mounting tilt (``[sensors] imu_tilt``), a gyro bias random walk (``[sensors]
  gyro_bias_walk``);
* timing (``[timing]``): periods the firmware misses, and the jitter of its sampling instant.

:class:`Effects` holds the values a run uses; :func:`effects_of` resolves them.  A run
whose effects are all off is the paper's plant, computed by the same code as before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Mapping

# Coulomb friction as a smooth function of the relative speed (RK4 cannot integrate a sign):
# (fc + (fs - fc) exp(-(w / STRIBECK)^2)) tanh(w / SMOOTH).  Below SMOOTH a wheel creeps rather
# than sticks; auto_substeps keeps the integration stable on the slope fs / SMOOTH.
FRICTION_SMOOTH = 0.02  # rad/s
FRICTION_STRIBECK = 0.2  # rad/s


@dataclass(frozen=True)
class Effects:
    """The real-robot effects of one run (module docstring).  Fields may be numpy columns
    over a batch of runs (a sweep's supply factors)."""

    supply: Any = 1.0  # the battery's voltage / supply_voltage
    supply_voltage: float = 1.0  # the robot's, V: a command of this many volts is 100 % duty
    dead_band: float = 0.0  # the share of the duty the driver swallows
    battery_resistance: float = 0.0  # ohm
    fc: Any = 0.0  # Coulomb friction torque per wheel, N m
    fs: Any = 0.0  # static friction torque per wheel, N m (>= fc)
    imu_delay: float = 0.0  # s: the IMU's readings are of the state this long before the sampling instant
    imu_tilt: float = 0.0  # rad
    gyro_walk: float = 0.0  # rad/s/sqrt(s)
    missed: float = 0.0  # probability that the firmware misses a period
    jitter: float = 0.0  # s: the sampling instant falls uniformly in [t_k, t_k + jitter]
    timing_seed: int = 1

    @property
    def drivetrain(self) -> bool:
        """Whether the motors differ from the paper's model by more than the battery's charge (a
        factor on the voltages, which the paper's model takes as it is)."""
        return _any(self.dead_band, self.battery_resistance, self.fc, self.fs)

    @property
    def charged(self) -> bool:
        """Whether the battery differs from ``supply_voltage``."""
        return _any_not_one(self.supply)

    @property
    def timing(self) -> bool:
        return bool(self.missed or self.jitter)

    @property
    def delayed(self) -> bool:
        return bool(self.imu_delay)

    def document(self) -> dict:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if hasattr(v, "tolist") else v
        return out


def _any(*values) -> bool:
    return any(bool((v != 0).any()) if hasattr(v, "any") else v != 0 for v in values)


def _any_not_one(v) -> bool:
    return bool((v != 1).any()) if hasattr(v, "any") else v != 1


NONE = Effects()

# [effects] keys and what each overrides (docs/effects.md)
EFFECT_KEYS = ("supply", "dead_band", "battery_resistance", "fc", "fs", "imu_delay", "imu_tilt", "gyro_bias_walk")


def effects_of(plant, actuator, sensors, scenario=None, sensor_mode: bool | None = None, T: float | None = None,
               supply=None) -> Effects:
    """The effects of a run: the robot's own (``plant``, ``actuator``, ``sensors`` of a robot file or
    gains.json), then the scenario's ``[effects]`` and ``[timing]``.  The sensor effects apply in
    sensor mode only; ``supply`` (a sweep's draw) multiplies the scenario's.

    The period ``T`` bounds the jitter (it must stay inside the period)."""
    mode = sensor_mode if sensor_mode is not None else (scenario is not None and scenario.mode == "sensor")
    e = Effects(
        supply=1.0,
        supply_voltage=actuator.supply_voltage,
        dead_band=actuator.dead_band,
        battery_resistance=actuator.battery_resistance,
        fc=plant.fc,
        fs=plant.breakaway,
        imu_delay=sensors.imu_delays[1] if mode else 0.0,
        imu_tilt=sensors.imu_tilt if mode else 0.0,
        gyro_walk=sensors.gyro_bias_walk if mode else 0.0,
    )
    if scenario is not None:
        over: Mapping[str, float] = dict(scenario.effects)
        changes = {k: over[k] for k in ("supply", "dead_band", "battery_resistance", "fc", "fs") if k in over}
        if mode:
            if "imu_delay" in over:
                changes["imu_delay"] = over["imu_delay"]
            if "imu_tilt" in over:
                changes["imu_tilt"] = over["imu_tilt"]
            if "gyro_bias_walk" in over:
                changes["gyro_walk"] = over["gyro_bias_walk"]
        if "fc" in changes and "fs" not in changes:
            changes["fs"] = max(changes["fc"], e.fs)
        e = replace(e, **changes, missed=scenario.missed, jitter=scenario.jitter, timing_seed=scenario.timing_seed)
    if supply is not None:
        e = replace(e, supply=e.supply * supply)
    if T is not None and e.jitter >= T:
        raise ValueError(f"jitter = {e.jitter:g} s: expected less than the period T = {T:g} s")
    return e


def friction_slope(effects: Effects) -> float:
    """The steepest slope of the friction torque against the relative speed, N m s (for the step size)."""
    fs = effects.fs
    fs = float(fs.max()) if hasattr(fs, "max") else float(fs)
    return fs / FRICTION_SMOOTH if fs > 0 else 0.0


def make_torques(p, effects: Effects, xp=math):
    """``tau(v_l, v_r, w_l, w_r, f_u1) -> (tau_l, tau_r)``: each wheel's torque on it from its motor, N m.

    ``v`` are the voltages the controller commanded (duty x ``supply_voltage`` / pwm_top, the
    robot's ``supply_voltage`` in ``effects``), ``w``
    the wheels' speeds relative to the body, rad/s, ``f_u1`` the matched disturbance in volts
    of ``u1`` (half on each wheel, added to the motor's voltage after the driver).

    The driver turns the duty ``d = v / supply_voltage`` into ``(d - dz) V_s`` on the motor, its
    dead band ``dz`` a share of the duty (``|d| <= dead_band``: nothing; docs/effects.md: the duty at
    which a wheel starts to turn, what a builder measures); the battery gives
    ``V_s = supply supply_voltage - R_b I`` with ``I = sum d_i I_i`` the current it delivers,
    ``I_i = (d_i V_s - Kb w_i) / Rm`` (solved for ``V_s`` in closed form; ``d_i`` past the dead band:
    the driver's, so the battery sees the duty the motor gets).  The motor's torque ``n Kt I_i - fm w_i`` (Eq. 26's ``alpha v - beta w``) loses the
    Coulomb/static friction.
    """
    V = effects.supply_voltage
    db = effects.dead_band
    Rb, Rm, Kb = effects.battery_resistance, p.Rm, p.Kb
    a = p.n * p.Kt / Rm  # torque per volt, Eq. 26
    fm, fc, dfs = p.fm, effects.fc, effects.fs - effects.fc
    v0 = effects.supply * V
    has_fric = _any(fc, effects.fs)
    tanh, exp = xp.tanh, xp.exp
    if xp is math:
        def clip(v, lo, hi):
            return lo if v < lo else hi if v > hi else v
    else:
        clip = xp.clip

    def tau(v_l, v_r, w_l, w_r, f_u1=0.0):
        d_l, d_r = v_l / V, v_r / V
        if db:
            d_l, d_r = d_l - clip(d_l, -db, db), d_r - clip(d_r, -db, db)
        if Rb:
            vs = (v0 + Rb * (d_l * Kb * w_l + d_r * Kb * w_r) / Rm) / (1.0 + Rb * (d_l * d_l + d_r * d_r) / Rm)
        else:
            vs = v0
        u_l, u_r = d_l * vs, d_r * vs
        half = 0.5 * f_u1
        t_l = a * (u_l + half - Kb * w_l) - fm * w_l
        t_r = a * (u_r + half - Kb * w_r) - fm * w_r
        if has_fric:
            t_l = t_l - (fc + dfs * exp(-(w_l / FRICTION_STRIBECK) ** 2)) * tanh(w_l / FRICTION_SMOOTH)
            t_r = t_r - (fc + dfs * exp(-(w_r / FRICTION_STRIBECK) ** 2)) * tanh(w_r / FRICTION_SMOOTH)
        return t_l, t_r

    return tau
