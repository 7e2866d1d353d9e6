"""The control laws in double precision: the reference the generated C is held to.

Every controller of ``gains.json`` reduces to one implementable form, its ``law``
block (docs/gains-json.md)::

    balance   u1 = -K . x - kappa * sw(c . x)                       x = [theta, psi, dtheta, dpsi]
    steering  u2 = -K . z + ff . r - kappa * sw(c . z)              z = [phi - phi_r, dphi - dphi_r]
                                                                    r = [phi_r, dphi_r, ddphi_r]
    wheels    v_l = (u1 - u2) / 2,  v_r = (u1 + u2) / 2, each clamped to +-limit
    PWM       duty = round(v / supply_voltage * pwm_top)

A linear controller has ``kappa = 0``.  The switching functions, with boundary
layer ``Delta``::

    sgn   sign(s)                 (0 at s = 0)
    sat   clip(s / Delta, -1, 1)
    tanh  tanh(s / Delta)
    cont  s / (|s| + Delta)       (the paper's "continuous function" th(S))

This module and the templates are the only two places the law is written; its
implementable form, :class:`~twsbr.contract.Law`, is part of the gains contract.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from twsbr.contract import SWITCHING, Actuator, Law


class LawColumns(NamedTuple):
    """Several laws of one switching kind as one, each parameter a numpy column (a batch of runs,
    each with its own law): what :func:`balance_u1` and :func:`steering_u2` evaluate elementwise."""

    subsystem: str
    K: tuple
    c: tuple
    kappa: np.ndarray
    switching: str
    Delta: np.ndarray
    ff: tuple

    @property
    def is_linear(self) -> bool:
        return self.switching == "none" or not np.any(self.kappa)


def law_columns(laws: list[Law]) -> LawColumns:
    """``laws`` (one per run of a batch, all of one subsystem and switching kind) as columns.

    Raises
    ------
    ValueError
        For laws of different subsystems or switching kinds.
    """
    kinds = {(law.subsystem, law.switching if not law.is_linear else "none") for law in laws}
    if len(kinds) != 1:
        raise ValueError(f"laws of different kinds cannot share a batch: {sorted(kinds)}")
    (subsystem, switching), = kinds

    def col(get) -> tuple:
        return tuple(np.array(v, dtype=float) for v in zip(*(get(law) for law in laws)))

    return LawColumns(subsystem, col(lambda law: law.K), col(lambda law: law.c),
                      np.array([law.kappa if not law.is_linear else 0.0 for law in laws]), switching,
                      np.array([law.Delta for law in laws]), col(lambda law: law.ff) if subsystem == "steering" else ())


def switch(kind: str, s, Delta: float):
    """The switching function ``sw(s)`` of the module docstring (scalars or arrays)."""
    if kind == "sgn":
        return np.sign(s)
    if kind == "sat":
        return np.clip(s / Delta, -1.0, 1.0)
    if kind == "tanh":
        return np.tanh(s / Delta)
    if kind == "cont":
        return s / (np.abs(s) + Delta)
    if kind == "none":
        return 0.0 * s
    raise ValueError(f"switching {kind!r}: expected one of {', '.join(SWITCHING)}")


def sliding_variable(law: Law, x):
    """``c . x`` (balance) or ``c . z`` (steering, ``x`` already the error); x may hold arrays."""
    return sum(ci * xi for ci, xi in zip(law.c, x))


def balance_u1(law: Law, x):
    """``u1`` in volts for the balance state ``x = [theta, psi, dtheta, dpsi]``."""
    u = -sum(k * xi for k, xi in zip(law.K, x))
    if not law.is_linear:
        u = u - law.kappa * switch(law.switching, sliding_variable(law, x), law.Delta)
    return u


def steering_u2(law: Law, phi, dphi, ref=(0.0, 0.0, 0.0)):
    """``u2`` in volts for yaw ``phi, dphi`` and reference ``[phi_r, dphi_r, ddphi_r]``."""
    z = (phi - ref[0], dphi - ref[1])
    u = -(law.K[0] * z[0] + law.K[1] * z[1]) + sum(f * r for f, r in zip(law.ff, ref))
    if not law.is_linear:
        u = u - law.kappa * switch(law.switching, sliding_variable(law, z), law.Delta)
    return u


def wheel_voltages(u1, u2, limit: float):
    """Mix ``u1, u2`` into ``(v_l, v_r)``, each clamped to ``+-limit``."""
    return np.clip(0.5 * (u1 - u2), -limit, limit), np.clip(0.5 * (u1 + u2), -limit, limit)


def dead_band_inverse(v, actuator: Actuator):
    """The firmware's PWM stage: a non-zero wheel voltage grows by the dead band (``dead_band`` of
    the duty, ``dead_band supply_voltage`` volts, so that the motor gets what the law asked for once
    the driver and the gearbox have taken theirs), clamped to the voltage limit; zero stays zero.
    Scalars or arrays."""
    db = actuator.dead_band * actuator.supply_voltage
    if not db:
        return v
    out = np.clip(v + np.sign(v) * db, -actuator.limit, actuator.limit)
    return out if isinstance(v, np.ndarray) else float(out)


def voltage_to_duty(v, supply_voltage: float, pwm_top: int, duty_limit: int):
    """Signed PWM duty for a wheel voltage: round half away from zero, clamped."""
    d = np.asarray(v, dtype=float) / supply_voltage * pwm_top
    q = np.minimum(np.floor(np.abs(d) + 0.5), duty_limit)
    return (np.sign(d) * q).astype(np.int64)


def duties(balance: Law, steering: Law | None, x6, ref, actuator: Actuator, whole: bool = True):
    """The whole step as the firmware computes it: signed PWM duties ``(duty_l, duty_r)``.

    ``x6`` = [theta, psi, dtheta, dpsi, phi, dphi] and ``ref`` = [phi_r, dphi_r,
    ddphi_r] in SI units (scalars or arrays); ``actuator`` is gains.json's block.
    ``whole``: rounded to whole PWM steps; otherwise the exact duty in steps,
    clamped to the duty limit (the firmware outputs it in Q(duty_frac)).
    """
    u1 = balance_u1(balance, x6[:4])
    u2 = steering_u2(steering, x6[4], x6[5], ref) if steering is not None else 0.0 * u1
    v_l, v_r = wheel_voltages(u1, u2, actuator.limit)
    args = (actuator.supply_voltage, actuator.pwm_top, actuator.duty_limit)
    if whole:
        return voltage_to_duty(v_l, *args), voltage_to_duty(v_r, *args)
    per_volt, lim = actuator.pwm_top / actuator.supply_voltage, actuator.duty_limit
    return np.clip(v_l * per_volt, -lim, lim), np.clip(v_r * per_volt, -lim, lim)
