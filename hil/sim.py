"""Pure-Python sampled-data closed loop: the double-precision reference run.

The controller (:mod:`codegen.laws`) sees the state at ``t_k`` and its wheel
voltages are held over ``[t_k, t_k + T)`` while :func:`hil.plant.rk4_period`
integrates the nonlinear plant.  The HIL harness runs the same loop with the
generated C in place of :mod:`codegen.laws`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from codegen.laws import Law, balance_u1, sliding_variable, steering_u2
from codegen.robot import Plant

from .plant import Disturbance, no_disturbance, rk4_period

Reference = Callable[[float], tuple[float, float, float]]


def zero_reference(t: float) -> tuple[float, float, float]:
    """``[phi_r, dphi_r, ddphi_r]`` identically zero."""
    return 0.0, 0.0, 0.0


def sine_reference(t: float) -> tuple[float, float, float]:
    """The paper's steering command ``x_r = [sin t, cos t]`` and its derivative."""
    return float(np.sin(t)), float(np.cos(t)), float(-np.sin(t))


@dataclass(frozen=True)
class Trajectory:
    """A closed-loop run.  Row k of ``v``, ``v_cmd``, ``s`` applies over ``[t_k, t_k+1)``."""

    t: np.ndarray  # (N+1,)
    x: np.ndarray  # (N+1, 6): theta psi dtheta dpsi phi dphi
    v: np.ndarray  # (N, 2): applied (clamped) v_l, v_r
    v_cmd: np.ndarray  # (N, 2): commanded before the clamp
    s: np.ndarray  # (N,): balance sliding variable (0 for linear laws)
    ref: np.ndarray  # (N+1, 3): phi_r, dphi_r, ddphi_r


def simulate(
    plant: Plant,
    balance: Law,
    steering: Law | None,
    x0,
    duration: float,
    T: float,
    substeps: int,
    limit: float,
    reference: Reference = zero_reference,
    disturbance: Disturbance = no_disturbance,
    plant_change: tuple[float, Plant] | None = None,
) -> Trajectory:
    """Run the sampled-data closed loop for ``duration`` seconds.

    Parameters
    ----------
    plant : Plant
        The nonlinear plant's parameters.
    balance, steering : Law
        Controllers; ``steering=None`` holds ``u2 = 0``.
    x0 : sequence of 6 floats
        Initial state.
    duration, T : float
        Run length and sample period, s.
    substeps : int
        RK4 steps per period.
    limit : float
        Wheel voltage clamp, V.
    reference : callable
        ``t -> (phi_r, dphi_r, ddphi_r)``.
    disturbance : callable
        ``t -> (f_u1, d_phi)``, see :func:`hil.plant.rk4_period`.
    plant_change : (t_change, Plant) or None
        From ``t_change`` on, integrate with the second plant (experiment 3).

    Raises
    ------
    ValueError
        If ``x0`` has not 6 entries or ``duration`` is shorter than ``T``.
    """
    if len(x0) != 6:
        raise ValueError(f"x0 has {len(x0)} entries: expected 6 (theta psi dtheta dpsi phi dphi)")
    steps = int(round(duration / T))
    if steps < 1:
        raise ValueError(f"duration = {duration} s: expected at least one period T = {T} s")
    x = tuple(float(v) for v in x0)
    t_out = np.arange(steps + 1) * T
    xs = np.empty((steps + 1, 6))
    vs = np.empty((steps, 2))
    vc = np.empty((steps, 2))
    ss = np.empty(steps)
    refs = np.empty((steps + 1, 3))
    xs[0] = x
    for k in range(steps):
        t = k * T
        r = reference(t)
        refs[k] = r
        ss[k] = 0.0 if balance.is_linear else sliding_variable(balance, x[:4])
        u1 = balance_u1(balance, x[:4])
        u2 = steering_u2(steering, x[4], x[5], r) if steering is not None else 0.0
        cmd_l, cmd_r = 0.5 * (u1 - u2), 0.5 * (u1 + u2)
        v_l = max(-limit, min(limit, cmd_l))
        v_r = max(-limit, min(limit, cmd_r))

        p = plant if plant_change is None or t < plant_change[0] else plant_change[1]
        x = rk4_period(p, x, v_l, v_r, t, T, substeps, disturbance)
        xs[k + 1] = x
        vs[k] = (v_l, v_r)
        vc[k] = (cmd_l, cmd_r)
        if not np.all(np.isfinite(x)) or abs(x[1]) > 1e3:
            # diverged: keep the arrays' shape, fill the rest with the last values
            xs[k + 1 :] = np.nan
            vs[k + 1 :] = np.nan
            vc[k + 1 :] = np.nan
            ss[k + 1 :] = np.nan
            refs[k + 1 :] = np.nan
            break
    else:
        refs[steps] = reference(steps * T)
    return Trajectory(t_out, xs, vs, vc, ss, refs)
