"""Readings of Eqs. 67-71 and of the experiment set-up: which, if any, reproduce the two
like-for-like cases of Table 3.

Two of the paper's balance laws are fixed by what it prints: pole placement at its stated
poles (a unique K) and Table 2's LMI-H-infinity K (the only printed gain that stabilises the
model).  Their IATE and IAPE can be compared like for like with the printed ones, if we
knew how the paper read its own definitions.  It says little, so every plausible reading
is enumerated (:class:`Reading`): of the set-up (the setting, the plant, the initial state,
where experiment 2's disturbance enters, how experiment 3 changes the robot) and of the
metrics (what ``e_wheel`` is, the window, the angle units, a normalisation).  Each set-up
is simulated with :func:`twsbr.hil.finestep.fine_run` (the double-precision law, at 10 ms or
in the paper's 0.1 ms setting), each metric reading computed from that run.

A reading *reproduces* a printed number when it is within :data:`TOLERANCE` of it.  The
search reports, per case, every one-axis change from our reading (an audit row each) and
the best of the whole product.  IASA is not searched: it comes from the steering
baselines, which the paper does not give (ours, docs/synthesis.md).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np

from twsbr import resources
from twsbr.codegen import paper
from twsbr.contract import Gains, Law
from twsbr.plant.model import derived_matrices
from twsbr.plant.scenario import Scenario, load_scenario

from .finestep import FINE_STEP, fine_run

TOLERANCE = 0.05  # relative: "reproduces within 5 %"
DURATION = 20.0  # s: the longest window read
EXPERIMENTS = {"1": "exp1", "2": "exp2", "3H": "exp3_H", "3M": "exp3_M"}  # Table 3's rows -> our scenarios
CASES = (("pp", "pp"), ("printed/lmi_hinf", "lmi_hinf"))  # our run label -> the paper's row
DEG = 180.0 / math.pi

# the axes and their values; the first value of each is ours
AXES = {
    "setting": ("10 ms", "0.1 ms"),  # the law's period: the firmware's T, or the paper's Simulink setting
    "plant": ("nonlinear", "linear"),  # Eqs. 14-26, or their linearisation (Eqs. 32-37) of the robot that runs
    "x0": ("as printed", "listed order"),  # theta, dtheta, psi, dpsi = 0, 0.3, 0.1, 0.3 typed into [theta, psi, dtheta, dpsi]
    "disturbance": ("on u1", "on each wheel"),  # experiment 2: f on v_l + v_r, or f on v_l and on v_r (B1 (u + f), Eq. 48)
    "change": ("relative", "absolute"),  # experiment 3: M x 1.5, H x 1.43 of Table 1's robot, or M = 0.3 kg and m = 0.065 kg, H = 0.2 m
    "wheel": ("theta", "R theta", "dtheta", "per wheel"),  # e_wheel: mean wheel angle, its distance, its rate, |theta_l| + |theta_r|
    "window": (10.0, 5.0, 20.0),  # s: the t of Eqs. 67-68
    "units": ("rad", "deg"),  # of the angles (and angular rates)
    "norm": ("none", "by window"),  # Table 3 as printed, or IATE / t and IAPE / t^2 (the terms of Eq. 70)
}
SETUP = ("setting", "plant", "x0", "disturbance", "change")
WHERE = {"disturbance": ("2",), "change": ("3H", "3M")}  # axes that only exist for some experiments


@dataclass(frozen=True)
class Reading:
    """One reading of the set-up and of Eqs. 67-68 (the first value of each axis is ours)."""

    setting: str = AXES["setting"][0]
    plant: str = AXES["plant"][0]
    x0: str = AXES["x0"][0]
    disturbance: str = AXES["disturbance"][0]
    change: str = AXES["change"][0]
    wheel: str = AXES["wheel"][0]
    window: float = AXES["window"][0]
    units: str = AXES["units"][0]
    norm: str = AXES["norm"][0]

    def differs(self) -> str:
        """What this reading changes from ours, in words (``ours`` for ours)."""
        base = Reading()
        out = [f"{k} {_show(getattr(self, k))}" for k in AXES if getattr(self, k) != getattr(base, k)]
        return ", ".join(out) or "ours"

    def setup(self, exp: str) -> tuple:
        """The key of the run this reading needs for Table 3 row ``exp``."""
        return tuple(getattr(self, k) if exp in WHERE.get(k, (exp,)) else AXES[k][0] for k in SETUP)


def _show(v) -> str:
    return f"{v:g} s" if isinstance(v, float) else str(v)


def readings_of(exp: str):
    """Every reading of Table 3 row ``exp`` (axes that do not apply to it held at ours)."""
    axes = {k: (v if exp in WHERE.get(k, (exp,)) else v[:1]) for k, v in AXES.items()}
    for values in itertools.product(*axes.values()):
        yield Reading(*values)


def one_at_a_time(exp: str) -> list[Reading]:
    """Ours, then each other value of each axis that applies to ``exp``, one axis at a time."""
    out = [Reading()]
    for k, values in AXES.items():
        if exp in WHERE.get(k, (exp,)):
            out += [dataclasses.replace(Reading(), **{k: v}) for v in values[1:]]
    return out


# --------------------------------------------------------------------------
# the runs of a set-up
# --------------------------------------------------------------------------
def scenario_of(exp: str, key: tuple) -> Scenario:
    """Table 3 row ``exp`` under the set-up ``key`` (:meth:`Reading.setup`), :data:`DURATION` long."""
    _, _, x0, dist, change = key
    sc = load_scenario(resources.scenario(EXPERIMENTS[exp]))
    sc = dataclasses.replace(sc, duration=DURATION)
    if x0 == "listed order":  # section 4.1 lists theta(0), dtheta(0), psi(0), dpsi(0) = 0, 0.3, 0.1, 0.3 ...
        theta, psi, dtheta, dpsi = paper.SEC41_X0
        sc = dataclasses.replace(sc, x0=(theta, dtheta, psi, dpsi, 0.0, 0.0))  # ... typed into [theta, psi, dtheta, dpsi]
    if dist == "on each wheel":
        b = sc.balance_disturbance
        sc = dataclasses.replace(sc, balance_disturbance=dataclasses.replace(b, amplitude=2 * b.amplitude))
    if change == "absolute":
        values = {"3M": {"M": paper.EXP3["M"][1], "m": paper.EXP3["m"]}, "3H": {"H": paper.EXP3["H"][1]}}[exp]
        sc = dataclasses.replace(sc, change_scale={}, change_set=values)
    return sc


def _integrals(run, R: float, W: float) -> dict:
    """``{(wheel, window): (A_wheel, P_wheel, A_pitch, P_pitch)}``: the integrals of |e_wheel|
    and |psi| and of t times them over ``[0, window]`` (trapezoidal), in rad (R theta in m)."""
    t, x = run.t, run.x
    if not np.all(np.isfinite(x)):
        return {}
    th, psi, dth, phi = x[:, 0], x[:, 1], x[:, 2], x[:, 4]
    half = W * phi / (2 * R)  # Eq. 1: phi = R/W (theta_r - theta_l)
    wheel = {"theta": np.abs(th), "R theta": np.abs(R * th), "dtheta": np.abs(dth),
             "per wheel": np.abs(th - half) + np.abs(th + half)}
    dt = np.diff(t)

    def running(e):  # the trapezoidal integral from 0 to each sample, of e and of t e
        return (np.concatenate([[0.0], np.cumsum(0.5 * (e[1:] + e[:-1]) * dt)]),
                np.concatenate([[0.0], np.cumsum(0.5 * (t[1:] * e[1:] + t[:-1] * e[:-1]) * dt)]))

    pitch = running(np.abs(psi))
    sums = {name: running(e) for name, e in wheel.items()}
    out = {}
    for w in AXES["window"]:
        n = int(round(w / run.T))
        for name, (a, p) in sums.items():
            out[(name, w)] = (float(a[n]), float(p[n]), float(pitch[0][n]), float(pitch[1][n]))
    return out


def metrics(integrals: dict, r: Reading) -> tuple[float, float]:
    """IATE and IAPE of reading ``r`` from a run's :func:`_integrals`."""
    aw, pw, ap, pp = integrals[(r.wheel, r.window)]
    sw = 1.0 if r.wheel == "R theta" or r.units == "rad" else DEG
    sp = DEG if r.units == "deg" else 1.0
    iate, iape = sw * aw + sp * ap, sw * pw + sp * pp
    if r.norm == "by window":
        iate, iape = iate / r.window, iape / r.window**2
    return iate, iape


def simulate(gains: Gains, law: Law, exp: str, key: tuple):
    """The run of set-up ``key`` for Table 3 row ``exp`` (the balance law alone)."""
    setting, plant, *_ = key
    sc = scenario_of(exp, key)
    h = gains.T if setting == "10 ms" else FINE_STEP
    linear = None
    if plant == "linear":  # the linearisation of the robot that runs (after experiment 3's change)
        p = (sc.changed_plant(gains.plant) or (0.0, gains.plant))[1]
        linear = derived_matrices(p)
    return fine_run(gains.plant, sc, law, None, gains.actuator, h, linear=linear)


def search(label: str, gains: Gains, law: Law, experiments=tuple(EXPERIMENTS)) -> dict:
    """The runs of every set-up of case ``label`` (:data:`CASES`) with its gains and balance
    law: ``{(label, exp): {set-up: integrals}}``, for :func:`rows`."""
    data = {}
    if label not in dict(CASES):
        raise ValueError(f"unknown case {label!r}; expected one of {', '.join(dict(CASES))}")
    for exp in experiments:
        keys = {r.setup(exp) for r in readings_of(exp)}
        data[(label, exp)] = {k: _integrals(simulate(gains, law, exp, k), gains.plant.R, gains.plant.W) for k in sorted(keys)}
    return data


def _verdict(ours: float, printed: float) -> tuple[float, bool]:
    rel = ours / printed - 1.0
    return rel, abs(rel) <= TOLERANCE


def evaluate(data: dict, label: str, exp: str, r: Reading) -> dict | None:
    """One reading of one case against the paper's printed IATE and IAPE (None: the run fell)."""
    paper_name = dict(CASES)[label]
    p_iate, p_iape = paper.TABLE3[(exp, paper_name)][:2]
    ints = data[(label, exp)].get(r.setup(exp))
    if not ints:
        return None
    iate, iape = metrics(ints, r)
    ri, oi = _verdict(iate, p_iate)
    rp, op = _verdict(iape, p_iape)
    return {"case": f"{paper_name} exp. {exp}", "label": label, "exp": exp, "reading": r.differs(), "IATE": iate, "IAPE": iape,
            "paper_IATE": p_iate, "paper_IAPE": p_iape, "rel_IATE": ri, "rel_IAPE": rp, "IATE_ok": oi, "IAPE_ok": op,
            "both": oi and op}


def rows(data: dict) -> dict:
    """The report's rows: per case, ours and every one-axis change (``one``), and over the
    whole product the best reading (least worse relative error of IATE and IAPE) and how many
    readings reproduce IATE, IAPE, both (``best``)."""
    one, best = [], []
    for (label, exp) in data:
        one += [e for r in one_at_a_time(exp) if (e := evaluate(data, label, exp, r)) is not None]
        every = [e for r in readings_of(exp) if (e := evaluate(data, label, exp, r)) is not None]
        top = min(every, key=lambda e: max(abs(e["rel_IATE"]), abs(e["rel_IAPE"])))
        best.append({**top, "n": len(every), "n_IATE": sum(e["IATE_ok"] for e in every),
                     "n_IAPE": sum(e["IAPE_ok"] for e in every), "n_both": sum(e["both"] for e in every),
                     "best_IATE": min(every, key=lambda e: abs(e["rel_IATE"])),
                     "best_IAPE": min(every, key=lambda e: abs(e["rel_IAPE"]))})
    return {"one": one, "best": best, "tolerance": TOLERANCE, "axes": {k: [_show(v) for v in vs] for k, vs in AXES.items()}}
