"""Scores of a run: the paper's Eqs. 67-71 and the actuator and chattering figures.

Errors (section 4.3): ``e_wheel = theta``, ``e_pitch = psi``, ``e_yaw = phi -
phi_r`` (``phi`` itself when the reference is zero).  Integrals by the
trapezoidal rule over the run's samples:

    IATE  = int (|e_wheel| + |e_pitch|) dt                              (67)
    IAPE  = int t (|e_wheel| + |e_pitch|) dt                            (68)
    IASA  = int |e_yaw| dt                                              (69)
    CWPEI = w1 IATE / (N1 t) + w2 IAPE / (N1 t^2) + w3 IASA / (N3 t)    (70)
    Per   = |max CWPEI - min CWPEI| / max CWPEI over a set of runs      (71)

with ``t`` the run's duration and weights (0.3, 0.5, 0.2).  The paper sets
``N1 = max(|e_wheel|, |e_pitch|)`` "according to the experimental results" and
calls ``N3 = |e_yaw|_max`` "the maximum steering angle"; two rules are offered
(:data:`RULES`, a scenario's ``[scoring] rule``, ``twsbr reproduce --cwpei-rule``):

``per-run`` (the default)
    each run is normalised by its own maxima over its samples::

        N1 = max_k max(|theta(t_k)|, |psi(t_k)|)
        N3 = max_k |phi(t_k) - phi_r(t_k)|

    so every term is a shape factor: ``IATE / (N1 t) <= 2``, ``IAPE / (N1 t^2) <= 1``,
    ``IASA / (N3 t) <= 1``.  A term whose error is identically zero (a run without
    yaw motion: ``N3 = IASA = 0``) counts 0.
``fixed``
    the same numbers for every run: ``N1 = [scoring] n_pitch`` (default 0.1 rad,
    the initial pitch of experiment 1), ``N3 = n_yaw`` (default 1 rad, the
    amplitude of the steering command).

The paper's printed CWPEI rows are consistent with ``per-run`` and not with any
constant normalisers (``twsbr audit``, section Table 3).  CWPEI is reported in percent.
"""

from __future__ import annotations

import numpy as np

from twsbr.codegen.protocol import FAULTS
from twsbr.errors import ScoringError
from twsbr.plant.loop import BALANCED_PSI
from twsbr.plant.scenario import CWPEI_RULES as RULES
from twsbr.plant.scenario import DEFAULT_CWPEI_RULE as DEFAULT_RULE

WEIGHTS = (0.3, 0.5, 0.2)


def check_rule(rule: str) -> str:
    """``rule`` if it is one of :data:`RULES`.

    Raises
    ------
    ScoringError
        For any other name.
    """
    if rule not in RULES:
        raise ScoringError(f"CWPEI normalisation rule {rule!r}: expected one of {', '.join(RULES)}")
    return rule


def normalisers(rule: str, max_balance: float, max_yaw: float, n_pitch: float, n_yaw: float) -> tuple[float, float]:
    """``(N1, N3)`` of Eq. 70 under ``rule`` (module docstring).

    Parameters
    ----------
    rule : {"per-run", "fixed"}
    max_balance, max_yaw : float
        The run's ``max max(|e_wheel|, |e_pitch|)`` and ``max |e_yaw|`` (used by ``per-run``).
    n_pitch, n_yaw : float
        The scenario's fixed values (used by ``fixed``).

    Raises
    ------
    ScoringError
        For an unknown rule.
    """
    return (max_balance, max_yaw) if check_rule(rule) == "per-run" else (n_pitch, n_yaw)


def _term(weight: float, integral: float, scale: float) -> float:
    # an identically zero error has a zero integral and a zero per-run maximum: it costs nothing
    return 0.0 if integral == 0.0 else weight * integral / scale


def cwpei(iate: float, iape: float, iasa: float, duration: float, n1: float, n3: float, weights=WEIGHTS) -> float:
    """Eq. 70 in percent, with the normalisers ``n1 = N1`` and ``n3 = N3`` already chosen."""
    w1, w2, w3 = weights
    return 100.0 * (_term(w1, iate, n1 * duration) + _term(w2, iape, n1 * duration**2) + _term(w3, iasa, n3 * duration))


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.trapezoid(y, t))


def score(run, n_pitch: float = 0.1, n_yaw: float = 1.0, limit: float | None = None, psi_tol: float = 1e-3,
          weights=WEIGHTS, rule: str = DEFAULT_RULE) -> dict:
    """Every metric of one run (a :class:`twsbr.plant.loop.Run`); CWPEI under ``rule``.

    Raises
    ------
    ScoringError
        For an unknown ``rule``.
    """
    ok = np.all(np.isfinite(run.x), axis=1)
    t, x, ref = run.t[ok], run.x[ok], run.ref[ok]
    dur = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    e_bal = np.abs(x[:, 0]) + np.abs(x[:, 1])
    e_yaw = np.abs(x[:, 4] - ref[:, 0])
    iate = _trapz(e_bal, t)
    iape = _trapz(t * e_bal, t)
    iasa = _trapz(e_yaw, t)
    max_bal = float(np.max(np.maximum(np.abs(x[:, 0]), np.abs(x[:, 1])))) if len(x) else 0.0
    max_yaw = float(np.max(e_yaw)) if len(x) else 0.0
    n1, n3 = normalisers(rule, max_bal, max_yaw, n_pitch, n_yaw)
    cw = cwpei(iate, iape, iasa, dur, n1, n3, weights) if dur > 0 else float("nan")
    v = run.v[np.all(np.isfinite(run.v), axis=1)]
    outside = np.abs(x[:, 1]) >= psi_tol
    if not outside.any():
        settle = 0.0
    elif outside[-1]:
        settle = None  # never settled
    else:
        settle = float(t[np.nonzero(outside)[0][-1] + 1])
    out = {
        "duration": dur,
        "diverged": bool(not ok.all()),
        "IATE": iate,
        "IAPE": iape,
        "IASA": iasa,
        "CWPEI_percent": cw,
        "normalisers": {"rule": rule, "N1": n1, "N3": n3, "n_pitch": n_pitch, "n_yaw": n_yaw, "weights": list(weights)},
        "max_abs_balance_error": max_bal,
        "peak_voltage": float(np.max(np.abs(v))) if len(v) else 0.0,
        "time_at_limit": float(np.count_nonzero(np.max(np.abs(v), axis=1) >= limit - 1e-9) * run.T) if limit and len(v) else 0.0,
        "saturated_periods": int(np.count_nonzero(run.faults & 0x04)),
        "chattering": {"total_variation_v_l": float(np.sum(np.abs(np.diff(v[:, 0])))) if len(v) > 1 else 0.0,
                       "total_variation_v_r": float(np.sum(np.abs(np.diff(v[:, 1])))) if len(v) > 1 else 0.0,
                       "total_variation_u1": float(np.sum(np.abs(np.diff(v[:, 0] + v[:, 1])))) if len(v) > 1 else 0.0,
                       "total_variation_u2": float(np.sum(np.abs(np.diff(v[:, 1] - v[:, 0])))) if len(v) > 1 else 0.0},
        "peak_u2": float(np.max(np.abs(v[:, 1] - v[:, 0]))) if len(v) else 0.0,
        "settling_time_psi": settle,
        "psi_tol": psi_tol,
        "final_abs_psi": float(np.max(np.abs(x[-max(1, int(1.0 / run.T)):, 1]))),
        "max_abs_yaw_error": max_yaw,
    }
    s_ok = run.s[np.isfinite(run.s)]
    out["sliding_band"] = float(np.max(np.abs(s_ok[-max(1, int(round(1.0 / run.T))):]))) if len(s_ok) else 0.0
    if run.latency is not None:
        lat = run.latency[np.isfinite(run.latency)]
        out["realtime"] = {
            "deadline_misses": run.deadline_misses,
            "latency_ms": {
                "min": float(lat.min() * 1e3) if len(lat) else None,
                "median": float(np.median(lat) * 1e3) if len(lat) else None,
                "max": float(lat.max() * 1e3) if len(lat) else None,
            },
            "latency_histogram_ms": np.histogram(lat * 1e3, bins=10)[0].tolist() if len(lat) else [],
            "latency_bin_edges_ms": np.histogram(lat * 1e3, bins=10)[1].tolist() if len(lat) else [],
        }
    if run.cycles.any():
        out["step_cycles"] = {"min": int(run.cycles.min()), "median": int(np.median(run.cycles)), "max": int(run.cycles.max())}
    return out


def traction(run, plant, mu_static: float, mu_kinetic: float) -> dict:
    """The floor force a run asks for, against Coulomb friction (the plant cannot slip).

    The robot's horizontal momentum is ``(2m + M) R dtheta + M L cos(psi) dpsi``, so the
    floor pushes ``F = (2m + M) R ddtheta + M L (ddpsi cos psi - dpsi^2 sin psi)``
    and carries ``N = (2m + M) g - M L (ddpsi sin psi + dpsi^2 cos psi)``; the
    accelerations are central differences of the recorded rates.  No wheel slips
    while ``|F| / N < mu_static``.
    """
    ok = np.all(np.isfinite(run.x), axis=1)
    t, x = run.t[ok], run.x[ok]
    if len(t) < 3:
        return {"mu_static": mu_static, "mu_kinetic": mu_kinetic, "peak_ratio": None, "slips": None}
    psi, dpsi = x[:, 1], x[:, 3]
    ddth, ddpsi = np.gradient(x[:, 2], t), np.gradient(dpsi, t)
    mass, ML = 2 * plant.m + plant.M, plant.M * plant.L
    F = mass * plant.R * ddth + ML * (ddpsi * np.cos(psi) - dpsi**2 * np.sin(psi))
    N = mass * plant.g - ML * (ddpsi * np.sin(psi) + dpsi**2 * np.cos(psi))
    ratio = float(np.max(np.abs(F) / N))
    return {"mu_static": mu_static, "mu_kinetic": mu_kinetic, "peak_ratio": ratio, "slips": ratio >= mu_static}


def drive(run, scenario, R: float) -> dict:
    """A [drive] run (section 5): the path of the axle's centre, ``dx_m = R dtheta cos(phi)``,
    ``dy_m = R dtheta sin(phi)`` (Eq. 3, trapezoidal), against the ramp at its end time
    ``t_end`` (at the last sample, and where the ramp is then, when the run is shorter)."""
    ok = np.all(np.isfinite(run.x), axis=1)
    t, x = run.t[ok], run.x[ok]
    v = R * x[:, 2]
    xm = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] * np.cos(x[1:, 4]) + v[:-1] * np.cos(x[:-1, 4])) * np.diff(t))])
    ym = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] * np.sin(x[1:, 4]) + v[:-1] * np.sin(x[:-1, 4])) * np.diff(t))])
    t_end = scenario.drive_start + scenario.drive_distance / abs(scenario.drive_speed) if scenario.drive_speed else 0.0
    at = min(t_end, float(t[-1])) if len(t) else 0.0
    target = R * scenario.theta_ref(at, R)[0] if at < t_end else float(np.copysign(scenario.drive_distance, scenario.drive_speed))
    reached = float(np.interp(at, t, xm)) if len(t) else 0.0
    return {"distance_m": scenario.drive_distance, "target_m": target, "t_end": t_end, "at_s": at, "reached_m": reached,
            "error_percent": 100.0 * (reached - target) / abs(target) if target else float("nan"),
            "final_m": float(xm[-1]) if len(t) else 0.0, "lateral_max_m": float(np.max(np.abs(ym))) if len(t) else 0.0,
            "speed_set": float(scenario.drive_speed or 0.0), "speed_peak": float(np.max(np.abs(v))) if len(t) else 0.0,
            "speed_final": float(v[-1]) if len(t) else 0.0, "peak_abs_psi": float(np.max(np.abs(x[:, 1]))) if len(t) else 0.0,
            "peak_abs_phi": float(np.max(np.abs(x[:, 4]))) if len(t) else 0.0}


def per(cwpei_values) -> float:
    """Eq. 71: relative spread of CWPEI over a set of runs (a fraction)."""
    vals = [float(v) for v in cwpei_values]
    if not vals or max(vals) == 0:
        return float("nan")
    return abs(max(vals) - min(vals)) / max(vals)


OUTCOMES = ("balanced", "not settled", "fell", "cut off", "void")


def faults_seen(run) -> list[str]:
    """The names of the firmware fault bits raised at any period of the run."""
    bits = int(np.bitwise_or.reduce(run.faults)) if len(run.faults) else 0
    return [name for name, bit in FAULTS.items() if bits & bit]


def outcome(run, metrics: dict, tip_over: float) -> str:
    """The verdict of a completed run (a run that could not complete is ``void``):

    * ``fell``: the state diverged, or |psi| passed the tip-over limit;
    * ``cut off``: the firmware's safety logic cut the motors (tip-over or link-loss
      fault) although the robot did not fall;
    * ``not settled``: |psi| over the last second stayed at or above :data:`BALANCED_PSI`;
    * ``balanced``: none of these.
    """
    psi = run.x[:, 1]
    if metrics["diverged"] or not np.all(np.isfinite(psi)) or np.max(np.abs(psi)) > tip_over:
        return "fell"
    if set(faults_seen(run)) & {"tip_over", "link_loss"}:
        return "cut off"
    if metrics["final_abs_psi"] >= BALANCED_PSI:
        return "not settled"
    return "balanced"
