"""Fixed-step integration of the nonlinear plant with the input held over T.

The controller's wheel voltages are a zero-order hold: constant over each period
``T``, which is integrated with ``substeps`` classical Runge-Kutta steps.  The
disturbances may vary with time inside the period (they are evaluated at the RK4
stage times).
"""

from __future__ import annotations

from typing import Callable

from functools import lru_cache

from codegen.model import make_derivative
from codegen.robot import Plant

Disturbance = Callable[[float], tuple[float, float]]


def no_disturbance(t: float) -> tuple[float, float]:
    """``(f_u1, d_phi)`` identically zero."""
    return 0.0, 0.0


@lru_cache(maxsize=64)
def _derivative_of(plant: Plant):
    return make_derivative(plant)


def rk4_period(
    plant: Plant,
    x: tuple[float, ...],
    v_l: float,
    v_r: float,
    t: float,
    T: float,
    substeps: int,
    disturbance: Disturbance = no_disturbance,
) -> tuple[float, ...]:
    """Advance the state by one period ``T`` with ``v_l, v_r`` held.

    Parameters
    ----------
    plant : Plant
    x : tuple of 6 floats
        State at time ``t``: ``[theta, psi, dtheta, dpsi, phi, dphi]``.
    v_l, v_r : float
        Wheel voltages held over the period, V.
    t : float
        Time at the start of the period, s.
    T : float
        Period, s.
    substeps : int
        RK4 steps per period (>= 1).
    disturbance : callable
        ``t -> (f_u1, d_phi)``: matched balance disturbance in volts of u1 and yaw
        disturbance in rad/s^2.

    Returns
    -------
    tuple of 6 floats
        State at ``t + T``.

    Raises
    ------
    ValueError
        If ``substeps`` < 1 or ``x`` does not have 6 entries.
    """
    if substeps < 1:
        raise ValueError(f"substeps = {substeps}: expected an integer >= 1")
    if len(x) != 6:
        raise ValueError(f"state has {len(x)} entries: expected 6 (theta psi dtheta dpsi phi dphi)")
    f = _derivative_of(plant)
    h = T / substeps
    h2, h6 = h / 2, h / 6
    x0, x1, x2, x3, x4, x5 = x
    for i in range(substeps):  # unrolled over the 6 states: this runs once per HIL exchange
        ts = t + i * h
        dm = disturbance(ts + h2)
        a0, a1, a2, a3, a4, a5 = f((x0, x1, x2, x3, x4, x5), v_l, v_r, *disturbance(ts))
        b0, b1, b2, b3, b4, b5 = f((x0 + h2 * a0, x1 + h2 * a1, x2 + h2 * a2, x3 + h2 * a3, x4 + h2 * a4, x5 + h2 * a5), v_l, v_r, *dm)
        c0, c1, c2, c3, c4, c5 = f((x0 + h2 * b0, x1 + h2 * b1, x2 + h2 * b2, x3 + h2 * b3, x4 + h2 * b4, x5 + h2 * b5), v_l, v_r, *dm)
        d0, d1, d2, d3, d4, d5 = f((x0 + h * c0, x1 + h * c1, x2 + h * c2, x3 + h * c3, x4 + h * c4, x5 + h * c5), v_l, v_r, *disturbance(ts + h))
        x0 += h6 * (a0 + 2 * b0 + 2 * c0 + d0)
        x1 += h6 * (a1 + 2 * b1 + 2 * c1 + d1)
        x2 += h6 * (a2 + 2 * b2 + 2 * c2 + d2)
        x3 += h6 * (a3 + 2 * b3 + 2 * c3 + d3)
        x4 += h6 * (a4 + 2 * b4 + 2 * c4 + d4)
        x5 += h6 * (a5 + 2 * b5 + 2 * c5 + d5)
    return (x0, x1, x2, x3, x4, x5)
