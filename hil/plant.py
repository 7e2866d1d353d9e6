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
    for i in range(substeps):
        ts = t + i * h
        d0 = disturbance(ts)
        dm = disturbance(ts + h / 2)
        d1 = disturbance(ts + h)
        k1 = f(x, v_l, v_r, *d0)
        k2 = f([a + h / 2 * b for a, b in zip(x, k1)], v_l, v_r, *dm)
        k3 = f([a + h / 2 * b for a, b in zip(x, k2)], v_l, v_r, *dm)
        k4 = f([a + h * b for a, b in zip(x, k3)], v_l, v_r, *d1)
        x = tuple(a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4))
    return x
