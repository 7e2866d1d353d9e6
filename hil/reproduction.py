"""The reproduction report: our Table 3, Per, peak voltages and the paper's
figures, from the runs just made, beside what the paper printed, and the rows
that say what causes each remaining gap.

Every number in the report is computed here from :class:`hil.experiments.Result`
objects; the paper's own numbers come from :mod:`codegen.paper`.  The report is
a function of its inputs: the same results give the same bytes (README, JSON and
PNG files alike).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from types import SimpleNamespace

import jinja2
import numpy as np

from twsbr import resources
from twsbr.codegen import paper
from twsbr.codegen.audit import audit, per_run_intervals, printed_bPb
from twsbr.contract import Gains
from twsbr.fsutil import write_atomic
from twsbr.plant.model import linear_model
from twsbr.plant.robot import Robot
from twsbr.plant.scenario import load_scenario

from . import readings
from .experiments import (BALANCE, CONDITIONS, CT, CT_BALANCE, DRIVE, READINGS, SECTION5, SENSOR, STEERING_CHANGED, STEERING_OF, STEERING_PLANTS,
                          Result)
from .metrics import DEFAULT_RULE, RULES, WEIGHTS, check_rule, cwpei, normalisers, per
from .pool import default_workers, process_pool
from .report import png_bytes

__all__ = ["cwpei", "per_table", "table3", "write_report"]

PAPER_ROW = {"exp1": "1", "exp2": "2", "exp3_H": "3H", "exp3_M": "3M"}
FAMILY_FIGS = {"pp": (6, "pp", "pp_d"), "lqr": (7, "lqr", "dlqr"), "lmi_smc": (8, "lmi_smc", "lmi_smc_d"),
               "lmi_hinf": (9, "lmi_hinf", "lmi_hinf_d")}
STEER_FIGS = {10: "steering_pp", 11: "steering_lqr", 12: "steering", 13: "steering_hinf"}
# Table 3 rows beyond the paper's controllers: label -> (paper row it stands beside, steering law of its IASA)
VARIANTS = {"scale/lmi_smc": ("lmi_smc", "steering"), "printed/lmi_hinf": ("lmi_hinf", "steering_hinf")}
PLANT_OF = {v: k for k, v in STEERING_PLANTS.items()}  # tracking scenario -> steering plant
SMC_LAWS = ("lmi_smc", "lmi_smc_d", "scale/lmi_smc")  # rows with a sliding surface: Fig. 8 (f)
# designs the paper does not give (the discrete-time variants, the steering baselines): ours, marked so
OURS = ("pp_d", "dlqr", "lmi_smc_d", "lmi_hinf_d", "steering_d", "steering_pp", "steering_lqr", "steering_hinf")
# the paper's setting: each balance law with the steering law of its IASA
CT_LABELS = {b: STEERING_OF[b] if b in STEERING_OF else VARIANTS[b][1] for b in CT_BALANCE}


def _index(results: list[Result]) -> dict:
    return {(r.label, r.scenario): r for r in results}


def _ok(r: Result | None) -> bool:
    return r is not None and bool(r.metrics) and not r.metrics.get("fell", True)


# --------------------------------------------------------------------------
# tables
# --------------------------------------------------------------------------
def table3(results: list[Result], rule: str = DEFAULT_RULE, labels=None, prefix: str = "") -> list[dict]:
    """Rows of our Table 3: IATE, IAPE and N1 from each balance run, IASA and N3 from
    the family's steering run, CWPEI under every rule and ``CWPEI`` under ``rule``.

    ``labels`` maps a run label to the steering law whose run gives its IASA (default:
    the balance laws of :data:`BALANCE` with :data:`STEERING_OF`); ``prefix`` selects a
    setting's runs (:data:`CT`: the paper's continuous-time setting), the rows keep the
    unprefixed names.

    Raises
    ------
    ScoringError
        For an unknown rule.
    """
    check_rule(rule)
    idx = _index(results)
    labels = labels or {b: STEERING_OF[b] for b in BALANCE}
    rows = []
    for b, steering in labels.items():
        steer = idx.get((f"{prefix}steering/{steering}", "steering"))
        ms = steer.metrics if steer is not None else {}
        steer_s = idx.get((f"{prefix}steering/{steering}", "steering" + SENSOR))
        ms_s = steer_s.metrics if steer_s is not None else {}
        paper_name = VARIANTS.get(b, (b,))[0]
        for cond in CONDITIONS:
            r = idx.get((prefix + b, cond))
            if r is None:
                continue
            m = r.metrics
            row = {"controller": b, "condition": cond, "fell": (not m) or m.get("fell", True), "error": r.error, "via": r.via}
            if m:
                iasa, n3_run = ms.get("IASA", float("nan")), ms.get("max_abs_yaw_error", float("nan"))
                n = m["normalisers"]
                by_rule = {}
                for k in RULES:
                    n1, n3 = normalisers(k, m["max_abs_balance_error"], n3_run, n["n_pitch"], n["n_yaw"])
                    by_rule[k] = cwpei(m["IATE"], m["IAPE"], iasa, m["duration"], n1, n3)
                row.update({"IATE": m["IATE"], "IAPE": m["IAPE"], "IASA": iasa, "duration": m["duration"],
                            "N1": m["max_abs_balance_error"], "N3": n3_run, "CWPEI_by_rule": by_rule, "CWPEI": by_rule[rule],
                            "peak_voltage": m["peak_voltage"], "time_at_limit": m["time_at_limit"],
                            "tv_u1": m["chattering"]["total_variation_u1"], "settling": m["settling_time_psi"]})
            rs = idx.get((prefix + b, cond + SENSOR))  # the same run from raw readings, through the estimator
            if rs is not None:
                msr = rs.metrics
                if msr and not msr.get("fell", True):
                    n = msr["normalisers"]
                    n1, n3 = normalisers(rule, msr["max_abs_balance_error"], ms_s.get("max_abs_yaw_error", float("nan")),
                                         n["n_pitch"], n["n_yaw"])
                    row["sensor"] = {"CWPEI": cwpei(msr["IATE"], msr["IAPE"], ms_s.get("IASA", float("nan")), msr["duration"],
                                                    n1, n3), "outcome": msr["outcome"]}
                else:
                    row["sensor"] = {"CWPEI": None, "outcome": "void" if rs.error else msr.get("outcome", "void")}
            pr = paper.TABLE3.get((PAPER_ROW[cond], paper_name))
            if pr and b not in VARIANTS:
                row["paper"] = dict(zip(("IATE", "IAPE", "IASA", "CWPEI"), pr))
            rows.append(row)
    return rows


def per_table(rows: list[dict]) -> list[dict]:
    """Eq. 71 over the four conditions of each controller, under every rule."""
    out = []
    for b in dict.fromkeys(r["controller"] for r in rows):
        mine = [r for r in rows if r["controller"] == b]
        good = [r for r in mine if not r["fell"] and "CWPEI" in r]
        fell = [r["condition"] + (" (void)" if r["error"] else "") for r in mine if r["fell"]]
        pers = {k: per([r["CWPEI_by_rule"][k] for r in good]) if len(good) > 1 else float("nan") for k in RULES}
        nominal = next((r for r in good if r["condition"] == "exp1"), None)
        top = {k: max((r["CWPEI_by_rule"][k] for r in good), default=float("nan")) for k in RULES}
        # the reading of Eq. 71 that gives every printed Per (audit): the fluctuation from experiment 1
        from1 = {k: abs(top[k] - nominal["CWPEI_by_rule"][k]) / top[k] if nominal and len(good) > 1 else float("nan")
                 for k in RULES}
        out.append({"controller": b, "per": pers, "per_exp1": from1, "n": len(good), "fell": fell,
                    "paper": paper.PER.get(b) if b not in VARIANTS else None, "via": any(r["via"] for r in mine)})
    return out


def _second_half(r: Result) -> slice:
    return slice(len(r.t) // 2, len(r.t))


def setting_of(r: Result) -> tuple[str, str]:
    """``(setting, label)``: ``"10 ms"`` for the firmware's runs, the fine step for those of the
    paper's setting (:data:`CT`), and the label without its prefix."""
    if r.label.startswith(CT):
        return f"{1e3 * r.metrics.get('step', float('nan')):g} ms", r.label[len(CT):]
    return "10 ms", r.label


def ours(name: str) -> str:
    """A design name, marked when the paper gives no such design (it is ours)."""
    return f"{name} (ours)" if name in OURS else name


def steering_table(results: list[Result]) -> list[dict]:
    """Every tracking run: the law, the setting, the steering plant, the robot, the mode,
    IASA, N3 and how well it tracks."""
    rows = []
    for r in sorted(results, key=lambda r: (r.label, r.scenario)):
        setting, label = setting_of(r)
        if not label.startswith(("steering/", "steering39/")):
            continue
        law = label.split("/", 1)[1]
        row = {"law": law, "name": ours(law), "setting": setting, "scenario": r.scenario,
               "plant": PLANT_OF.get(r.scenario, "derived"),
               "robot": {"steering_M": "M x 1.5", "steering_H": "H x 1.43"}.get(r.scenario, "nominal"),
               "mode": "sensor" if r.scenario.endswith(SENSOR) else "ideal", "error": r.error, "via": r.via, "fell": not _ok(r)}
        if r.metrics:
            h = _second_half(r)
            row.update({"IASA": r.metrics["IASA"], "N3": r.metrics["max_abs_yaw_error"],
                        "amplitude": float(np.max(np.abs(r.x[h, 4]))),  # of phi_r = sin t: 1 when it tracks
                        "error_late": float(np.max(np.abs(r.x[h, 4] - r.ref[h, 0]))),
                        "peak_u2": r.metrics["peak_u2"], "tv_u2": r.metrics["chattering"]["total_variation_u2"]})
        rows.append(row)
    order = {"derived": 0, "printed": 1}
    return sorted(rows, key=lambda x: (x["robot"] != "nominal", x["robot"], x["mode"], x["setting"] != "10 ms",
                                       order[x["plant"]], x["law"]))


def switching_table(results: list[Result], Delta: float) -> list[dict]:
    """LMI-SMC of experiment 1 with each switching function (Fig. 3)."""
    idx = _index(results)
    rows = []
    runs = {"sat": idx.get(("lmi_smc", "exp1"))}
    runs.update({lbl.split("/")[1]: r for (lbl, sc), r in idx.items() if sc == "exp1" and lbl.startswith("switching/")})
    for sw, r in sorted(runs.items()):
        if r is None or not r.metrics:
            continue
        m = r.metrics
        ct = idx.get((CT + ("lmi_smc" if sw == "sat" and r.label == "lmi_smc" else f"switching/{sw}"), "exp1"))
        mc = ct.metrics if ct is not None and ct.metrics else {}
        rows.append({"switching": sw, "CWPEI": m["CWPEI_percent"], "rule": m["normalisers"]["rule"],
                     "tv_u1": m["chattering"]["total_variation_u1"], "band": m["sliding_band"],
                     "Delta": None if sw == "sgn" else Delta, "peak": m["peak_voltage"], "settling": m["settling_time_psi"],
                     "final_psi": m["final_abs_psi"], "fell": m["fell"],
                     "ct_CWPEI": mc.get("CWPEI_percent"), "ct_tv_u1": mc["chattering"]["total_variation_u1"] if mc else None,
                     "ct_band": mc.get("sliding_band")})
    return rows


def settings_table(rows: list[dict], ct_rows: list[dict]) -> list[dict]:
    """Table 3 in both settings, one row per controller and experiment run in both: the
    firmware every T (10 ms) and the paper's setting (the law in double precision at the fine step)."""
    ct = {(r["controller"], r["condition"]): r for r in ct_rows}
    out = []
    for r in rows:
        c = ct.get((r["controller"], r["condition"]))
        if c is None:
            continue
        out.append({"controller": r["controller"], "condition": r["condition"], "ms": r, "ct": c, "paper": r.get("paper")})
    return out


def section5_table(results: list[Result]) -> list[dict]:
    idx = _index(results)
    rows = []
    for name in SECTION5:
        r = idx.get(("sec5/lmi_smc", name))
        if r is None or not r.metrics:
            continue
        sc = load_scenario(resources.scenario(name))
        m = r.metrics
        fl = m.get("floor") or {}
        rows.append({"scenario": name, "mode": sc.mode, "noise": f"{sc.noise_gyro:g} / {sc.noise_acc:g}" if sc.mode == "sensor" else "-",
                     "duration": m["duration"], "IATE": m["IATE"], "CWPEI": m["CWPEI_percent"], "N1": m["max_abs_balance_error"],
                     "final_psi": m["final_abs_psi"], "peak": m["peak_voltage"], "tv_u1": m["chattering"]["total_variation_u1"],
                     "theta_end": float(r.x[-1, 0]), "traction": fl.get("peak_ratio"), "mu_static": fl.get("mu_static"),
                     "mu_kinetic": fl.get("mu_kinetic"), "slips": fl.get("slips"), "fell": m["fell"]})
    return rows


def readings_table(results: list[Result]) -> dict | None:
    """The readings search (hil/readings.py) of the like-for-like cases that ran, as rows."""
    data = {}
    for r in results:
        if r.label.startswith(READINGS) and r.metrics:
            data.update(r.metrics["readings"])
    if not data:
        return None
    out = readings.rows(data)
    # the error's weighted mean time IAPE / IATE: what no scale of e_wheel or of the angles moves
    mean_times = []
    for (label, exp), runs in data.items():
        paper_name = dict(readings.CASES)[label]
        iate, iape = paper.TABLE3[(exp, paper_name)][:2]
        vals = []
        for rd in readings.readings_of(exp):
            ints = runs.get(rd.setup(exp))
            if ints and rd.norm == "none":  # normalised by the window, the ratio is no longer a time
                a, b = readings.metrics(ints, rd)
                vals.append(b / a)
        if vals:
            mean_times.append({"case": f"{paper_name} exp. {exp}", "paper": iape / iate, "lo": min(vals), "hi": max(vals),
                               "inside": min(vals) <= iape / iate <= max(vals), "n": len(vals)})
    out["mean_time"] = mean_times
    return out


def cwpei_shapes(rows: list[dict], ct_rows: list[dict], steer: list[dict], duration: float) -> list[dict]:
    """The sharper per-run CWPEI test: for each printed Table 3 row, the shape ratios ``max /
    mean`` its CWPEI allows (codegen/audit.py ``per_run_intervals``) against those of our runs.

    ``rho1 = N1 t / IATE`` (balance) and ``rho3 = N3 t / IASA`` (yaw) of the controller's own
    runs (10 ms; and the paper's setting); ``needs_rho1``: the balance ratio the printed row
    then requires with our yaw ratio.  A row passes *only at an edge* of a ratio when the
    ratio's interval holds none of the ratios of any of our runs, of any controller and
    setting: it needs an error flatter than the flattest we see (towards the hard bounds
    ``rho3 >= 1``, a yaw error everywhere as large as its mean; ``rho1 >= 0.5``), or peakier
    than the peakiest.  Returns the rows and the ranges of ``rho1`` and ``rho3`` over our runs.
    """
    w3 = WEIGHTS[2]
    mine = {(r["controller"], r["condition"]): r for r in rows if not r["fell"] and "IATE" in r}
    mine_ct = {(r["controller"], r["condition"]): r for r in ct_rows if not r["fell"] and "IATE" in r}
    every1 = [r["N1"] * r["duration"] / r["IATE"] for r in [*mine.values(), *mine_ct.values()] if r["IATE"]]
    every3 = [s["N3"] * duration / s["IASA"] for s in steer if s.get("IASA") and s["mode"] == "ideal"]
    out = []
    for v in per_run_intervals(duration):
        cond = {p: c for c, p in PAPER_ROW.items()}[v["exp"]]
        r, rc = mine.get((v["ctrl"], cond)), mine_ct.get((v["ctrl"], cond))

        def ratios(r):
            return (r["N1"] * r["duration"] / r["IATE"], r["N3"] * r["duration"] / r["IASA"]) if r else (None, None)

        o1, o3 = ratios(r)
        c1, c3 = ratios(rc)

        def inside(x, iv):
            return x is not None and iv[0] <= x <= iv[1]

        def edge(iv, every):  # the interval lies beyond every run of ours: flatter than the flattest, or peakier
            return v["consistent"] and bool(every) and (iv[1] < min(every) or iv[0] > max(every))

        iate = paper.TABLE3[(v["exp"], v["ctrl"])][0]
        need = predicted = None
        if o3 is not None:
            y = w3 / o3
            c = v["printed"] / 100
            need = (v["B"] / (c - y)) * duration / iate if c > y else math.inf
            predicted = 100 * (v["B"] / (o1 * iate / duration) + y)  # Eq. 70 of the printed inputs, our maxima's shapes
        out.append({"ctrl": v["ctrl"], "exp": v["exp"], "printed": v["printed"], "consistent": v["consistent"],
                    "rho1": v["rho1"], "rho1_bound": v["rho1_bound"], "rho3": v["rho3"], "ours_rho1": o1, "ours_rho3": o3,
                    "ct_rho1": c1, "ct_rho3": c3, "inside1": inside(o1, v["rho1"]), "inside3": inside(o3, v["rho3"]),
                    "ct_inside1": inside(c1, v["rho1"]), "ct_inside3": inside(c3, v["rho3"]), "needs_rho1": need,
                    "predicted": predicted,
                    "edge1": edge(v["rho1"], every1), "edge3": edge(v["rho3"], every3)})
    return out, (min(every1, default=None), max(every1, default=None)), (min(every3, default=None), max(every3, default=None))


def drive_table(results: list[Result]) -> list[dict]:
    """Section 5's drive: where the robot got at the ramp's end, how it leaned, what it asked of the floor."""
    r = _index(results).get(("sec5/lmi_smc", DRIVE))
    if r is None or not r.metrics:
        return []
    m = r.metrics
    d, fl = m["drive"], m.get("floor") or {}
    return [{"scenario": DRIVE, "via": r.via, "outcome": m["outcome"], **d, "traction": fl.get("peak_ratio"),
             "mu_static": fl.get("mu_static"), "mu_kinetic": fl.get("mu_kinetic"), "slips": fl.get("slips"),
             "peak": m["peak_voltage"], "within_5_percent": abs(d["error_percent"]) <= 5.0}]


# --------------------------------------------------------------------------
# figures
# --------------------------------------------------------------------------
PANELS = [  # title, y-axis label, run -> (t, y)
    ("(a) average wheel angle", "theta [rad]", lambda r: (r.t, r.x[:, 0])),
    ("(b) average wheel rate", "dtheta [rad/s]", lambda r: (r.t, r.x[:, 2])),
    ("(c) body pitch", "psi [rad]", lambda r: (r.t, r.x[:, 1])),
    ("(d) pitch rate", "dpsi [rad/s]", lambda r: (r.t, r.x[:, 3])),
    ("(e) control input", "u1 = v_l + v_r [V]", lambda r: (r.t[:-1], r.v[:, 0] + r.v[:, 1])),
    ("(f) sliding surface", "s [V s]", lambda r: (r.t[:-1], r.s)),
]
STEER_PANELS = [
    ("(a) yaw", "phi [rad]", lambda r: (r.t, r.x[:, 4])),
    ("(b) yaw rate", "dphi [rad/s]", lambda r: (r.t, r.x[:, 5])),
    ("(c) steering input", "u2 = v_r - v_l [V]", lambda r: (r.t[:-1], r.v[:, 1] - r.v[:, 0])),
]
STYLES = ("-", "--", "-.", ":")
SEC5_AXIS = 10.0  # s: the section-5 runs this long share a figure; longer ones get their own axis


def DRIVE_PANELS(R: float) -> list:
    """Fig. 17's panels (b)-(g) of a drive, and the input; roll, (a), is not in the planar model."""
    return [
        ("(b) displacement", "x_m = R theta [m]", lambda r: (r.t, R * r.x[:, 0])),
        ("(c) speed", "R dtheta [m/s]", lambda r: (r.t, R * r.x[:, 2])),
        ("(d) body pitch", "psi [rad]", lambda r: (r.t, r.x[:, 1])),
        ("(e) pitch rate", "dpsi [rad/s]", lambda r: (r.t, r.x[:, 3])),
        ("(f) yaw", "phi [rad]", lambda r: (r.t, r.x[:, 4])),
        ("(g) yaw rate", "dphi [rad/s]", lambda r: (r.t, r.x[:, 5])),
        ("control input", "u1 = v_l + v_r [V]", lambda r: (r.t[:-1], r.v[:, 0] + r.v[:, 1])),
    ]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colours(n: int):
    """One colour per series: tab10 up to ten, tab20 beyond (each distinct)."""
    plt = _pyplot()
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i) for i in range(n)]


def _fig(panels, runs: dict, title: str, ncols: int = 2) -> bytes:
    """Each panel with its own y label and legend; every series its own colour and dash."""
    plt = _pyplot()
    nrows = (len(panels) + ncols - 1) // ncols
    fig, ax = plt.subplots(nrows, ncols, figsize=(11, 3.2 * nrows), squeeze=False)
    colours = _colours(len(runs))
    for a, (label, ylabel, get) in zip(ax.ravel(), panels):
        for i, (name, r) in enumerate(runs.items()):
            if len(r.t) == 0:
                continue
            tt, yy = get(r)
            if not np.isfinite(yy).any():  # e.g. the reference has no input to show
                continue
            a.plot(tt, yy, label=name, lw=1.1, color=colours[i], ls=STYLES[i % len(STYLES)])
        a.set_title(label, fontsize=9)
        a.set_xlabel("t [s]", fontsize=8)
        a.set_ylabel(ylabel, fontsize=8)
        a.tick_params(labelsize=7)
        a.grid(alpha=0.3)
        a.legend(fontsize=6.5, loc="best")
    for a in ax.ravel()[len(panels):]:
        a.axis("off")
    fig.suptitle(title, fontsize=10)
    # a fixed layout: tight_layout draws every figure twice (a third of the report's time)
    height = 3.2 * nrows  # inches: margins for the suptitle and the last axis labels, whatever the rows
    fig.subplots_adjust(left=0.08 if ncols < 3 else 0.06, right=0.98, bottom=0.5 / height, top=1 - 0.65 / height,
                        hspace=0.55, wspace=0.28)
    return png_bytes(fig)


def _forced(gains: Gains, name: str, r: Result) -> bool:
    """A run shown apart: its law fails the check at T, or it did not run on the firmware."""
    return r.via is not None or (name in gains.controllers and not gains.controller(name).stable_at_T)


def figures(results: list[Result], out: Path, gains: Gains, rule: str) -> dict[str, str]:
    """The paper's Figs. 3-14 and 17 as PNG files; returns {file stem: file name}."""
    idx = _index(results)
    jobs = []

    def want(name: str, panels: tuple, runs: dict, title: str, ncols: int = 2) -> None:
        jobs.append(("panels", name, panels, runs, title, ncols))

    sw = {"sat (default)" if lbl == "lmi_smc" else lbl.split("/")[1]: r for (lbl, sc), r in idx.items()
          if sc == "exp1" and (lbl == "lmi_smc" or lbl.startswith("switching/")) and _ok(r)}
    if sw:
        want("fig3_switching.png", ("balance", 6), dict(sorted(sw.items())), "Fig. 3: switching functions of LMI-SMC, experiment 1")
    for num, cond, title in ((4, "exp1", "experiment 1"), (5, "exp2", "experiment 2, f = 0.3 sin t")):
        runs = {b: idx[(b, cond)] for b in BALANCE if _ok(idx.get((b, cond)))}
        shown = {ours(b): r for b, r in runs.items() if not _forced(gains, b, r)}
        apart = {ours(b): r for b, r in runs.items() if _forced(gains, b, r)}
        if shown:
            want(f"fig{num}_{cond}.png", ("balance", 6), shown, f"Fig. {num}: controllers that work at T, {title}")
        if apart:
            want(f"fig{num}_{cond}_forced.png", ("balance", 5), apart, f"Fig. {num}, apart: laws that fail at T, forced, {title}")
    for fam, (num, cont, disc) in FAMILY_FIGS.items():
        shown, apart = {}, {}
        for name in (cont, disc):
            for cond, lab in (("exp1", "N"), ("exp3_M", "M"), ("exp3_H", "H")):
                r = idx.get((name, cond))
                if _ok(r):
                    (apart if _forced(gains, name, r) else shown)[f"{ours(name)} {lab}"] = r
        panels = ("balance", 6 if fam == "lmi_smc" else 5)
        if shown:
            want(f"fig{num}_{fam}.png", panels, shown, f"Fig. {num}: {fam} after the robot's parameters change")
        if apart:
            want(f"fig{num}_{fam}_forced.png", ("balance", 5), apart, f"Fig. {num}, apart: {fam} laws that fail at T, forced")
    for num, s in STEER_FIGS.items():
        runs = {}
        for prefix, plant in (("steering", "Eq. 31 plant"), ("steering39", "Eq. 39 plant")):
            r = idx.get((f"{prefix}/{s}", STEERING_PLANTS["derived" if prefix == "steering" else "printed"]))
            if r is not None and len(r.t):
                runs[f"{s}, {plant}"] = r
        if runs:
            first = next(iter(runs.values()))
            ref = SimpleNamespace(t=first.t, x=np.column_stack([np.zeros((len(first.t), 4)), first.ref[:, :2]]),
                                  v=np.full((len(first.t) - 1, 2), np.nan))
            want(f"fig{num}_{s}.png", ("steer", None), {**runs, "reference sin t, cos t": ref},
                 f"Fig. {num}: trajectory tracking, {ours(s)}, on both steering plants")
    b1 = np.array(gains.model.B1)[:, :1]
    bpb = {"lmi_smc": 1.0, "scale/lmi_smc": float((b1.T @ paper.SEC41_P @ b1)[0, 0])}  # b1'Pb1 of each scale
    scale = {}
    for lbl, lab in (("lmi_smc", "1"), ("scale/lmi_smc", "paper's")):
        for prefix, setting in (("", "10 ms"), (CT, "0.1 ms")):
            r = idx.get((prefix + lbl, "exp2"))
            if _ok(r):  # s over b1'Pb1: the same surface at either scale, in V s (else one trace flattens the other)
                scale[f"b1'Pb1 = {lab}, {setting_of(r)[0] if prefix else setting}"] = dataclasses.replace(r, s=r.s / bpb[lbl])
    if scale:
        want("fig8s_scale.png", ("scale", None), scale,
             "LMI-SMC at two scales of P, experiment 2, every 10 ms and in the paper's setting", ncols=3)
    sec5 = {name: idx.get(("sec5/lmi_smc", name)) for name in SECTION5}
    sec5 = {k: r for k, r in sec5.items() if r is not None and len(r.t)}
    short = {k: r for k, r in sec5.items() if r.t[-1] <= SEC5_AXIS + 1e-9}  # one time axis per length of transient
    if short:
        want("fig17_section5.png", ("balance", 5), short, "Section 5's floor and noise: experiment 1's recovery, LMI-SMC")
    for k, r in sec5.items():
        if k not in short:
            want(f"fig17_{k}.png", ("balance", 5), {k: r}, f"Section 5's floor and noise: {k}, {r.t[-1]:g} s")
    dr = idx.get(("sec5/lmi_smc", DRIVE))
    if dr is not None and len(dr.t):
        R = gains.plant.R
        sc = load_scenario(resources.scenario(DRIVE))
        ramp = np.array([sc.theta_ref(t, R) for t in dr.t])
        ref = SimpleNamespace(t=dr.t, x=np.column_stack([ramp[:, 0], np.zeros(len(dr.t)), ramp[:, 1], np.zeros((len(dr.t), 3))]),
                              v=np.full((len(dr.t) - 1, 2), np.nan))
        want("fig17_drive.png", ("drive", R), {"LMI-SMC through the firmware": dr, "the ramp (reference)": ref},
             "Fig. 17 (section 5): LMI-SMC drives 5 m in 10 s at 0.5 m/s; roll (a) is not in the planar model")
    rows = table3(results, rule)
    if rows:
        jobs.append(("cwpei", "fig14_cwpei.png", rows, rule))
    files = {}
    for name, data in _render(jobs):
        write_atomic(out / name, data)
        files[name[:-4]] = name
    return files


def _panels(spec: tuple) -> list:
    """The panels of a figure by name (lambdas do not cross to a worker; names do)."""
    kind, arg = spec
    if kind == "balance":
        return PANELS[:arg]
    if kind == "steer":
        return STEER_PANELS
    if kind == "scale":  # s over b1'Pb1: the same surface at either scale (else one trace flattens the other)
        return [PANELS[2], PANELS[4], ("(f) sliding surface over b1'Pb1", "s / (b1'Pb1) [V s]", PANELS[5][2])]
    return DRIVE_PANELS(arg)


def _draw(job: tuple) -> tuple[str, bytes]:
    """One figure's PNG (in a worker: a pure function of the job)."""
    if job[0] == "panels":
        _, name, spec, runs, title, ncols = job
        return name, _fig(_panels(spec), runs, title, ncols)
    _, name, rows, rule = job
    return name, _cwpei_figure(rows, rule)


def _render(jobs: list) -> list[tuple[str, bytes]]:
    """Every figure, on both cores when there are (a figure takes about a second to draw)."""
    workers = min(default_workers(), len(jobs))
    if workers < 2:
        return [_draw(j) for j in jobs]
    _pyplot()  # imported once, before the workers fork: not once in each
    with process_pool(workers) as pool:
        return list(pool.map(_draw, jobs))


def _cwpei_figure(rows: list[dict], rule: str) -> bytes:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(RULES), figsize=(12, 4), squeeze=False)
    ctrls = [b for b in BALANCE if any(r["controller"] == b for r in rows)]
    colours = _colours(len(CONDITIONS))
    w = 0.8 / len(CONDITIONS)
    for ax, k in zip(axes[0], RULES):
        for j, cond in enumerate(CONDITIONS):
            vals = []
            for b in ctrls:
                r = next((r for r in rows if r["controller"] == b and r["condition"] == cond), None)
                vals.append(r["CWPEI_by_rule"][k] if r and not r["fell"] else 0.0)
            ax.bar(np.arange(len(ctrls)) + j * w, vals, w, label=cond, color=colours[j])
        ax.set_xticks(np.arange(len(ctrls)) + 0.4 - w / 2)
        ax.set_xticklabels([ours(b) for b in ctrls], fontsize=7, rotation=30)
        ax.set_ylabel("CWPEI [%]", fontsize=8)
        ax.set_title(f"rule {k}" + (" (headline)" if k == rule else ""), fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle("Fig. 14: CWPEI in the robustness test (0 = the robot fell)", fontsize=10)
    fig.tight_layout()
    return png_bytes(fig)


# --------------------------------------------------------------------------
# the report
# --------------------------------------------------------------------------
def _f(v, digits=3):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.3e}"


def _pct(v) -> str:
    return f"{100 * v:.2f} %" if v is not None and np.isfinite(v) else "-"


def _assumption_facts(robot: Robot, gains: Gains) -> dict:
    """The numbers the assumptions section quotes, from the robot, its gains and the scenario files."""
    steer = load_scenario(resources.scenario("steering"))
    exp3 = {c: load_scenario(resources.scenario(f"exp3_{c}")).change_scale[c] for c in ("M", "H")}
    b2_ours = abs(gains.model.B2[1][1])
    b2_printed = abs(float(paper.EQ39_B2[1][1]))
    yaw = steer.yaw_disturbance.amplitude
    unstable = ", ".join(f"`{n}` (spectral radius {_f(c.spectral_radius, 2)})"
                         for n, c in sorted(gains.controllers.items()) if not c.stable_at_T)
    return {
        "eq39_ratio": _f(b2_printed / b2_ours, 3),
        "yaw_amp": _f(yaw),
        "u2_ours": _f(yaw / b2_ours, 3),
        "u2_printed": _f(yaw / b2_printed, 2),
        "n_pitch": _f(steer.n_pitch), "n_yaw": _f(steer.n_yaw), "duration": _f(steer.duration),
        "M": _f(robot.plant.M, 4), "H": _f(robot.plant.H, 4),
        "M_scale": _f(exp3["M"], 5), "H_scale": _f(exp3["H"], 5),
        "paper_M": " -> ".join(_f(v) for v in paper.EXP3["M"]),
        "paper_H": " -> ".join(_f(v) for v in paper.EXP3["H"]),
        "paper_peaks": " and ".join(f"{_f(v)} V ({k})" for k, v in sorted(paper.FIG4_PEAKS.items())),
        "unstable": unstable,
        "steer_Delta": _f(robot.design["steering"]["Delta"]),
        "steer_switching": robot.design["steering"]["switching"],
        "bal_Delta": _f(robot.design["lmi_smc"]["Delta"]),
        "bPb": _f(robot.design["lmi_smc"]["bPb"]),
    }


def _audit_summary(rows) -> dict:
    """How many printed CWPEI rows each rule reproduces (fixed) or is consistent with (per-run)."""
    t3 = [r for r in rows if r.section == "Table 3"]
    fixed = [r for r in t3 if r.item.endswith("rule fixed")]
    per_run = [r for r in t3 if r.item.endswith("rule per-run")]
    const = next(r for r in t3 if r.item.startswith("one constant"))
    return {"fixed": sum(r.agrees for r in fixed), "per_run": sum(r.agrees for r in per_run), "n": len(fixed),
            "fixed_range": f"{min(float(r.ours.split()[0]) for r in fixed):.1f}-{max(float(r.ours.split()[0]) for r in fixed):.0f} %",
            "constant": f"{const.ours}: {const.detail}"}


def _gaps(robot: Robot, t3: dict, pers: dict, steer: list[dict], audit_rows) -> dict:
    """The computed numbers behind each claim of the gap analysis (None where a run is missing)."""
    def cell(ctrl, cond, key):
        r = t3.get((ctrl, cond))
        return r.get(key) if r and not r["fell"] else None

    def ratio(a, b):
        return a / b if a is not None and b else None

    def srow(law, plant, robot_="nominal", setting="10 ms"):
        return next((s for s in steer if s["law"] == law and s["plant"] == plant and s["robot"] == robot_ and "IASA" in s
                     and s["mode"] == "ideal" and s["setting"] == setting), {})

    smc = [t3.get(("lmi_smc", c)) for c in CONDITIONS]
    smc = [r for r in smc if r and not r["fell"]]
    exp1 = load_scenario(resources.scenario("exp1"))

    def per_with_yaw(law, plant):
        """Per of LMI-SMC with the yaw term of another steering run (IASA and N3 from it)."""
        s = srow(law, plant)
        if not s or len(smc) < 2:
            return {k: "-" for k in RULES}
        out = {}
        for k in RULES:
            vals = []
            for r in smc:
                n1, n3 = normalisers(k, r["N1"], s["N3"], exp1.n_pitch, exp1.n_yaw)
                vals.append(cwpei(r["IATE"], r["IAPE"], s["IASA"], r["duration"], n1, n3))
            out[k] = _pct(per(vals))
        return out

    return {
        "per_yaw": {f"{law} on {plant}": per_with_yaw(law, plant)
                    for law, plant in (("steering", "derived"), ("steering", "printed"), ("steering_sgn", "printed"))},
        "audit": _audit_summary(audit_rows),
        "per": {b: {k: _pct(pers[b]["per"][k]) if b in pers else "-" for k in RULES} for b in (*BALANCE, *VARIANTS)},
        "smc_peak": _f(max((r["peak_voltage"] for r in smc), default=None), 3),
        "smc_at_limit": _f(sum(r["time_at_limit"] for r in smc), 3),
        "limit": _f(robot.actuator.limit),
        "iape_ratio": _f(ratio(cell("lmi_smc", "exp2", "IAPE"), cell("lmi_smc", "exp1", "IAPE")), 3),
        "iape_ratio_scaled": _f(ratio(cell("scale/lmi_smc", "exp2", "IAPE"), cell("scale/lmi_smc", "exp1", "IAPE")), 3),
        "iape_ratio_paper": _f(paper.TABLE3[("2", "lmi_smc")][1] / paper.TABLE3[("1", "lmi_smc")][1], 3),
        "tv": _f(cell("lmi_smc", "exp1", "tv_u1"), 3), "tv_scaled": _f(cell("scale/lmi_smc", "exp1", "tv_u1"), 3),
        "tv_ratio": _f(ratio(cell("scale/lmi_smc", "exp1", "tv_u1"), cell("lmi_smc", "exp1", "tv_u1")), 3),
        "peak_scaled": _f(cell("scale/lmi_smc", "exp1", "peak_voltage"), 3),
        "scaled_via": bool(t3.get(("scale/lmi_smc", "exp1"), {}).get("via")),
        "bPb_paper": _f(printed_bPb(linear_model(robot.plant, robot.T, robot.matrices)), 4),
        "iasa": {law: {p: _f(srow(law, p).get("IASA")) for p in STEERING_PLANTS} for law in ("steering", "steering_sgn")},
        "iasa_ct": {law: {p: _f(next((s.get("IASA") for s in steer if s["law"] == law and s["plant"] == p and s["robot"] == "nominal"
                                      and s["mode"] == "ideal" and s["setting"] != "10 ms" and "IASA" in s), None))
                          for p in STEERING_PLANTS} for law in ("steering", "steering_sgn")},
        "iasa_paper": _f(paper.TABLE3[("1", "lmi_smc")][2]),
        "iasa_ratio": _f(ratio(srow("steering", "derived").get("IASA"), paper.TABLE3[("1", "lmi_smc")][2]), 3),
        "iasa_ratio_sgn39": _f(ratio(srow("steering_sgn", "printed").get("IASA"), paper.TABLE3[("1", "lmi_smc")][2]), 3),
        "eq39_ratio": _f(abs(float(paper.EQ39_B2[1][1])) / abs(float(linear_model(robot.plant, robot.T).B2[1, 1])), 3),
        "amp": {law: {p: _f(srow(law, p).get("amplitude"), 3) for p in STEERING_PLANTS}
                for law in ("steering_pp", "steering_lqr", "steering", "steering_hinf", "steering_sgn")},
        "err": {law: {p: _f(srow(law, p).get("error_late"), 3) for p in STEERING_PLANTS}
                for law in ("steering_pp", "steering_lqr", "steering", "steering_hinf", "steering_sgn")},
        "iasa_changed": {c: _f(srow("steering", "derived", {"steering_M": "M x 1.5", "steering_H": "H x 1.43"}[c]).get("IASA"))
                         for c in STEERING_CHANGED},
    }


def claims(results: list[Result], pers: dict, ct_pers: dict, fails_at_T=(), bpb: str = "281.9") -> list[dict]:
    """The paper's claims about its comparison, each against our runs: the ranking by Per at
    each scale of P and in each setting, and Fig. 4's overshoots.  ``pers``, ``ct_pers``:
    controller -> :func:`per_table` row, 10 ms and the paper's setting; ``fails_at_T``: the
    laws that fail the check at T (ranked with the paper's four, marked, not with ours);
    ``bpb``: the paper's scale of P as printed in the rows."""
    out = []
    four = ("pp", "lqr", "lmi_smc", "lmi_hinf")

    def ranking(table, scale: str, setting: str, extra=()):
        smc = "lmi_smc" if scale == "1" else "scale/lmi_smc"
        names = [n for n in (*four, *extra) if (n if n != "lmi_smc" else smc) in table
                 and not (extra and setting == "10 ms" and n in fails_at_T)]
        vals = {n: table[n if n != "lmi_smc" else smc]["per"]["per-run"] for n in names}
        vals = {n: v for n, v in vals.items() if np.isfinite(v)}
        if "lmi_smc" not in vals:
            return
        best = min(vals, key=vals.get)
        forced = setting == "10 ms"
        shown = ", ".join(f"{ours(n)}{' (fails at T)' if forced and n in fails_at_T else ''} {_pct(v)}"
                          for n, v in sorted(vals.items(), key=lambda kv: kv[1]))
        who = "the paper's four" if not extra else "and every law that works at T (ours too)"
        out.append({"claim": "LMI-SMC has the smallest Per (Sec. 4.3, Fig. 14)", "where": f"{setting}, b1'Pb1 = {scale}, {who}",
                    "paper": "5.76 %, the smallest", "ours": shown, "holds": best == "lmi_smc"})

    for scale in ("1", bpb):
        ranking(pers, scale, "10 ms")
        ranking(pers, scale, "10 ms", ("pp_d", "dlqr", "lmi_hinf_d"))
        ranking(ct_pers, scale, "0.1 ms")
    idx = _index(results)
    for prefix, setting in (("", "10 ms"), (CT, "0.1 ms")):
        runs = {b: idx.get((prefix + b, "exp1")) for b in four}
        runs = {b: r for b, r in runs.items() if _ok(r)}
        if len(runs) < 2:
            continue
        theta = {b: float(np.max(np.abs(r.x[:, 0]))) for b, r in runs.items()}
        psi = {b: float(max(0.0, -np.min(np.sign(r.x[0, 1]) * r.x[:, 1]))) for b, r in runs.items()}  # past zero
        for what, vals, paper_says, smallest, largest in (
                ("theta", theta, "LMI-SMC the smallest, LMI-H-infinity the largest", "lmi_smc", "lmi_hinf"),
                ("psi", psi, "LMI-SMC the smallest, PP the largest", "lmi_smc", "pp")):
            order = sorted(vals, key=vals.get)
            out.append({"claim": f"Fig. 4: overshoot of {what} in experiment 1", "where": f"{setting}, the paper's four",
                        "paper": paper_says, "ours": ", ".join(f"{b} {_f(vals[b], 3)} rad" for b in order),
                        "holds": order[0] == smallest and order[-1] == largest})
    return out


def _fmt_shape(v: dict) -> dict:
    def iv(a):
        return f"{_f(a[0], 3)}..{_f(a[1], 3)}" if math.isfinite(a[1]) else f">= {_f(a[0], 3)}"

    marks = [m for m, on in (("balance", v["edge1"]), ("yaw", v["edge3"])) if on]
    verdict = "inconsistent" if not v["consistent"] else ("inside" if v["inside1"] and v["inside3"] else "outside")
    return {"row": f"{v['ctrl']} exp. {v['exp']}", "printed": f"{v['printed']:.2f} %", "rho1": iv(v["rho1"]),
            "ours_rho1": f"{_f(v['ours_rho1'], 3)} / {_f(v['ct_rho1'], 3)}", "rho3": iv(v["rho3"]),
            "ours_rho3": f"{_f(v['ours_rho3'], 3)} / {_f(v['ct_rho3'], 3)}", "needs_rho1": _f(v["needs_rho1"], 3),
            "predicted": _f(v["predicted"], 4) + " %" if v["predicted"] is not None else "-",
            "verdict": verdict + (f"; only at an edge ({', '.join(marks)})" if marks else "")}


def _fmt_readings(reads: dict) -> dict:
    def row(e):
        verdict = ("both" if e["both"] else "IATE" if e["IATE_ok"] else "IAPE" if e["IAPE_ok"] else "neither")
        return {"case": e["case"], "reading": e["reading"], "IATE": _f(e["IATE"]), "paper_IATE": _f(e["paper_IATE"], 4),
                "rel_IATE": f"{100 * e['rel_IATE']:+.0f} %", "IAPE": _f(e["IAPE"]), "paper_IAPE": _f(e["paper_IAPE"], 5),
                "rel_IAPE": f"{100 * e['rel_IAPE']:+.0f} %", "verdict": verdict}

    best = [{**row(b), "n": b["n"], "n_IATE": b["n_IATE"], "n_IAPE": b["n_IAPE"], "n_both": b["n_both"],
             "best_IATE": row(b["best_IATE"]), "best_IAPE": row(b["best_IAPE"])} for b in reads["best"]]
    return {"one": [row(e) for e in reads["one"]], "best": best, "tolerance": f"{100 * reads['tolerance']:g} %",
            "axes": reads["axes"], "n_both": sum(b["n_both"] for b in reads["best"]), "n": sum(b["n"] for b in reads["best"]),
            "n_cases": len(best),
            "mean_time": [{**m, "paper": _f(m["paper"], 3), "lo": _f(m["lo"], 3), "hi": _f(m["hi"], 3)} for m in reads["mean_time"]]}


def _ct_gaps(t3: dict, ct: dict, ct_pers: dict, pers: dict) -> dict:
    """The numbers behind the claims about the 10 ms hold (None where a run is missing)."""
    def cell(rows, ctrl, cond, key):
        r = rows.get((ctrl, cond))
        return r.get(key) if r and not r["fell"] else None

    def ratio(a, b):
        return a / b if a is not None and b else None

    def per_(table, b):
        return _pct(table[b]["per"]["per-run"]) if b in table else "-"

    return {
        "tv_scaled": _f(cell(ct, "scale/lmi_smc", "exp1", "tv_u1"), 3),
        "tv_ratio": _f(ratio(cell(t3, "scale/lmi_smc", "exp1", "tv_u1"), cell(ct, "scale/lmi_smc", "exp1", "tv_u1")), 3),
        "tv": _f(cell(ct, "lmi_smc", "exp1", "tv_u1"), 3),
        "per": {b: per_(ct_pers, b) for b in CT_BALANCE}, "per_ms": {b: per_(pers, b) for b in CT_BALANCE},
        "iape_ratio_scaled": _f(ratio(cell(ct, "scale/lmi_smc", "exp2", "IAPE"), cell(ct, "scale/lmi_smc", "exp1", "IAPE")), 3),
        "lqr_iate": _f(cell(ct, "lqr", "exp1", "IATE"), 3), "lqr_peak": _f(cell(ct, "lqr", "exp1", "peak_voltage"), 3),
        "pp_iate": _f(cell(ct, "pp", "exp1", "IATE"), 3), "hinf_iate": _f(cell(ct, "printed/lmi_hinf", "exp1", "IATE"), 3),
    }


def write_report(robot: Robot, gains: Gains, results: list[Result], out: Path, target: str, seconds: float,
                 rule: str = DEFAULT_RULE) -> Path:
    """docs/reproduction/README.md, results.json and the figures, with Table 3 and Per
    under ``rule`` in the headline and under every rule beside it.

    Raises
    ------
    ScoringError
        For an unknown rule.
    """
    check_rule(rule)
    out = Path(out)
    rows = table3(results, rule)
    variants = table3(results, rule, {k: v[1] for k, v in VARIANTS.items()})
    pers = per_table(rows)
    var_pers = per_table(variants)
    ct_rows = table3(results, rule, CT_LABELS, prefix=CT)
    ct_pers = per_table(ct_rows)
    both = settings_table(rows + variants, ct_rows)
    steer = steering_table(results)
    sw = switching_table(results, robot.design["lmi_smc"]["Delta"])
    sec5 = section5_table(results)
    drives = drive_table(results)
    reads = readings_table(results)
    exp1 = load_scenario(resources.scenario("exp1"))
    shapes, range1, range3 = cwpei_shapes(rows, ct_rows, steer, exp1.duration)
    figs = figures(results, out, gains, rule)
    limit = gains.actuator.limit
    peaks = [{"controller": r["controller"], "name": ours(r["controller"]), "condition": r["condition"], "peak": _f(r.get("peak_voltage"), 4),
              "over": "void" if r["error"] else ("fell" if r["fell"] else ("at the limit" if r.get("peak_voltage", 0) >= limit - 1e-9 else "no")),
              "fell": r["fell"]}
             for r in rows if r["condition"] in ("exp1", "exp2")]
    audit_rows = audit(robot)
    errata = [row.as_dict() for row in audit_rows if not row.agrees]
    consistent = [row.as_dict() for row in audit_rows if row.section == "Table 3" and row.agrees]
    t3 = {(r["controller"], r["condition"]): r for r in rows + variants}
    gaps = _gaps(robot, t3, {p["controller"]: p for p in pers + var_pers}, steer, audit_rows)
    gaps["ct"] = _ct_gaps(t3, {(r["controller"], r["condition"]): r for r in ct_rows}, {p["controller"]: p for p in ct_pers},
                          {p["controller"]: p for p in pers + var_pers})
    step = next((r.metrics["step"] for r in results if r.label.startswith(CT) and r.metrics), None)
    claim_rows = claims(results, {p["controller"]: p for p in pers + var_pers}, {p["controller"]: p for p in ct_pers},
                        [n for n, c in gains.controllers.items() if not c.stable_at_T], gaps["bPb_paper"])
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(resources.templates() / "reproduction")), undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True)

    def fmt_row(r):
        return {"controller": r["controller"], "name": ours(r["controller"]), "condition": r["condition"], "fell": r["fell"],
                "iasa_ours": (STEERING_OF.get(r["controller"]) or VARIANTS.get(r["controller"], (None, None))[1]) in OURS,
                "IATE": _f(r.get("IATE")), "IAPE": _f(r.get("IAPE")), "IASA": _f(r.get("IASA")),
                "N1": _f(r.get("N1")), "N3": _f(r.get("N3")),
                "CWPEI": {k: _f(r["CWPEI_by_rule"][k], 4) for k in RULES} if "CWPEI_by_rule" in r else None,
                "settling": _f(r.get("settling")), "tv_u1": _f(r.get("tv_u1"), 4), "peak": _f(r.get("peak_voltage"), 4),
                "paper": {k: _f(v, 4) for k, v in r["paper"].items()} if "paper" in r else None,
                "sensor": (r["sensor"]["outcome"] if r["sensor"]["CWPEI"] is None else _f(r["sensor"]["CWPEI"], 4) + " %")
                if "sensor" in r else "",
                "error": r["error"], "via": r["via"]}

    def fmt_both(b):
        def side(r):
            return {k: _f(r.get(k)) for k in ("IATE", "IAPE", "IASA")} | {
                "CWPEI": "fell" if r["fell"] else _f(r["CWPEI"], 4) + " %", "tv_u1": _f(r.get("tv_u1"), 4),
                "peak": _f(r.get("peak_voltage"), 3), "via": r["via"]}
        return {"controller": b["controller"], "condition": b["condition"], "ms": side(b["ms"]), "ct": side(b["ct"]),
                "iasa_ours": (STEERING_OF.get(b["controller"]) or VARIANTS.get(b["controller"], (None, None))[1]) in OURS,
                "paper": {k: _f(v, 4) for k, v in b["paper"].items()} if b["paper"] else None}

    def fmt_per(p):
        return {"controller": p["controller"], "name": ours(p["controller"]), "per": {k: _pct(p["per"][k]) for k in RULES},
                "per_exp1": {k: _pct(p["per_exp1"][k]) for k in RULES},
                "paper": _pct(p["paper"]) if p["paper"] is not None else "-", "fell": ", ".join(p["fell"]) or "none",
                "via": p["via"]}

    ctx = {
        "robot": robot.name,
        "target": target,
        "n_runs": sum(1 for r in results if not r.label.startswith(READINGS)),
        "seconds": f"{seconds:.0f}",
        "limit": _f(limit),
        "weights": " / ".join(str(w) for w in WEIGHTS),
        "rule": rule,
        "rules": list(RULES),
        "estimator": "a steady-state Kalman filter, docs/sensors.md" if gains.estimator.kind == "kalman" else "complementary filter",
        "other_rule": next(k for k in RULES if k != rule),
        "facts": _assumption_facts(robot, gains),
        "gaps": gaps,
        "rows": [fmt_row(r) for r in rows],
        "variants": [fmt_row(r) for r in variants],
        "pers": [fmt_per(p) for p in pers],
        "var_pers": [fmt_per(p) for p in var_pers],
        "step": f"{1e3 * step:g} ms" if step else None,
        "both": [fmt_both(b) for b in both],
        "both_pers": [{"controller": p["controller"], "ms": fmt_per(p), "ct": fmt_per(c)}
                      for p in pers + var_pers for c in ct_pers if c["controller"] == p["controller"]],
        "steer": [{**s, **{k: _f(s.get(k), 3) for k in ("IASA", "N3", "amplitude", "error_late", "peak_u2", "tv_u2")}} for s in steer],
        "switching": [{**s, **{k: _f(s.get(k), 4) for k in ("CWPEI", "tv_u1", "band", "Delta", "peak", "settling", "final_psi",
                                                             "ct_CWPEI", "ct_tv_u1", "ct_band")}}
                      for s in sw],
        "sec5": [{**s, **{k: _f(s.get(k), 3) for k in ("duration", "IATE", "CWPEI", "N1", "final_psi", "peak", "tv_u1",
                                                       "theta_end", "traction", "mu_static", "mu_kinetic")}} for s in sec5],
        "readings": _fmt_readings(reads) if reads else None,
        "claims": claim_rows,
        "shapes": [_fmt_shape(v) for v in shapes],
        "shape_ranges": {"rho1": f"{_f(range1[0], 3)}..{_f(range1[1], 3)}", "rho3": f"{_f(range3[0], 3)}..{_f(range3[1], 3)}"},
        "shape_counts": {"inside": sum(v["inside1"] and v["inside3"] for v in shapes), "n": len(shapes),
                         "edge": [f"{v['ctrl']} exp. {v['exp']}" for v in shapes if v["edge1"] or v["edge3"]]},
        "drive": [{**d, **{k: _f(d.get(k), 4) for k in ("distance_m", "target_m", "t_end", "at_s", "reached_m", "error_percent",
                                                        "final_m", "speed_set", "speed_peak", "speed_final", "peak_abs_psi",
                                                        "peak_abs_phi", "traction", "mu_static", "mu_kinetic", "peak")}}
                  for d in drives],
        "sec5_paper": {"mu_k": _f(paper.SEC5_MU_KINETIC), "mu_s": _f(paper.SEC5_MU_STATIC), "distance": _f(paper.SEC5_DISTANCE[0]),
                       "reached": _f(paper.SEC5_DISTANCE[1]), "duration": _f(paper.SEC5_DURATION), "roll": _f(paper.SEC5_ROLL)},
        "peaks": peaks,
        "figures": [{"key": k, "file": v} for k, v in sorted(figs.items(), key=lambda kv: (int("".join(c for c in kv[0].split("_")[0][3:] if c.isdigit())), kv[0]))],
        "errata": errata,
        "consistent": consistent,
        "paper_per_lmi_smc": _pct(paper.PER["lmi_smc"]),
        "voids": sorted({f"{r.label}: {r.error}" for r in results if r.error}),
        "vias": sorted({f"{r.label}: {r.via}" for r in results if r.via}),
    }
    text = env.get_template("README.md.j2").render(**ctx)
    write_atomic(out / "README.md", text)
    doc = {"rule": rule, "table3": rows, "variants": variants, "per": pers + var_pers, "peaks": peaks, "steering": steer,
           "switching": sw, "section5": sec5, "drive": drives, "readings": reads, "cwpei_shapes": shapes, "claims": claim_rows, "paper_setting": {"step": step, "table3": ct_rows, "per": ct_pers}}
    write_atomic(out / "results.json", json.dumps(doc, indent=2, sort_keys=True, default=lambda o: None) + "\n")
    return out / "README.md"
