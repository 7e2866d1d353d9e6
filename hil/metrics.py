"""Scores of a run: the paper's Eqs. 67-71 and the actuator and chattering figures.

Errors (section 4.3): ``e_wheel = theta``, ``e_pitch = psi``, ``e_yaw = phi -
phi_r`` (``phi`` itself when the reference is zero).  Integrals by the
trapezoidal rule over the run's samples:

    IATE  = int (|e_wheel| + |e_pitch|) dt                              (67)
    IAPE  = int t (|e_wheel| + |e_pitch|) dt                            (68)
    IASA  = int |e_yaw| dt                                              (69)
    CWPEI = w1 IATE / (N1 t) + w2 IAPE / (N1 t^2) + w3 IASA / (N3 t)    (70)
    Per   = |max CWPEI - min CWPEI| / max CWPEI over a set of runs      (71)

with ``t`` the run's duration, weights (0.3, 0.5, 0.2) and the normalisers
``N1 = max(|e_wheel|, |e_pitch|)`` and ``N3 = |e_yaw|_max``.  The paper leaves
the normalisers to "the experimental results"; here they are fixed per
scenario (``[scoring] n_pitch``, default 0.1 rad, the initial pitch of
experiment 1; ``n_yaw``, default 1 rad, the amplitude of the steering command)
so that CWPEI compares controllers on one scale.  CWPEI is reported in percent.
"""

from __future__ import annotations

import numpy as np

from twsbr.codegen.protocol import FAULTS

WEIGHTS = (0.3, 0.5, 0.2)


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.trapezoid(y, t))


def score(run, n_pitch: float = 0.1, n_yaw: float = 1.0, limit: float | None = None, psi_tol: float = 1e-3,
          weights=WEIGHTS) -> dict:
    """Every metric of one run (a :class:`hil.runner.Run`)."""
    ok = np.all(np.isfinite(run.x), axis=1)
    t, x, ref = run.t[ok], run.x[ok], run.ref[ok]
    dur = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    e_bal = np.abs(x[:, 0]) + np.abs(x[:, 1])
    e_yaw = np.abs(x[:, 4] - ref[:, 0])
    iate = _trapz(e_bal, t)
    iape = _trapz(t * e_bal, t)
    iasa = _trapz(e_yaw, t)
    w1, w2, w3 = weights
    cwpei = (w1 * iate / (n_pitch * dur) + w2 * iape / (n_pitch * dur**2) + w3 * iasa / (n_yaw * dur)) if dur > 0 else float("nan")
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
        "CWPEI_percent": 100.0 * cwpei,
        "normalisers": {"n_pitch": n_pitch, "n_yaw": n_yaw, "weights": list(weights)},
        "peak_voltage": float(np.max(np.abs(v))) if len(v) else 0.0,
        "time_at_limit": float(np.count_nonzero(np.max(np.abs(v), axis=1) >= limit - 1e-9) * run.T) if limit and len(v) else 0.0,
        "saturated_periods": int(np.count_nonzero(run.faults & 0x04)),
        "chattering": {"total_variation_v_l": float(np.sum(np.abs(np.diff(v[:, 0])))) if len(v) > 1 else 0.0,
                       "total_variation_v_r": float(np.sum(np.abs(np.diff(v[:, 1])))) if len(v) > 1 else 0.0},
        "settling_time_psi": settle,
        "psi_tol": psi_tol,
        "final_abs_psi": float(np.max(np.abs(x[-max(1, int(1.0 / run.T)):, 1]))),
        "max_abs_yaw_error": float(np.max(e_yaw)),
    }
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


def per(cwpei_values) -> float:
    """Eq. 71: relative spread of CWPEI over a set of runs (a fraction)."""
    vals = [float(v) for v in cwpei_values]
    if not vals or max(vals) == 0:
        return float("nan")
    return abs(max(vals) - min(vals)) / max(vals)


OUTCOMES = ("balanced", "not settled", "fell", "cut off", "void")
BALANCED_PSI = 0.01  # rad: the largest |psi| over a run's last second that counts as balanced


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
