"""The reproduction report: our Table 3, Per, peak voltages and the paper's
figures, from the runs just made, beside what the paper printed.

Every number in the report is computed here from :class:`hil.experiments.Result`
objects; the paper's own numbers come from :mod:`codegen.paper`.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import jinja2
import numpy as np

from twsbr import resources
from twsbr.codegen import paper
from twsbr.codegen.audit import audit
from twsbr.contract import Gains
from twsbr.fsutil import write_atomic
from twsbr.plant.robot import Robot
from twsbr.plant.scenario import load_scenario

from .experiments import BALANCE, CONDITIONS, STEERING_OF, Result
from .metrics import WEIGHTS, per
from .report import BALANCE_PANELS, png_bytes
PAPER_ROW = {"exp1": "1", "exp2": "2", "exp3_H": "3H", "exp3_M": "3M"}
FAMILY_FIGS = {"pp": (6, "pp", "pp_d"), "lqr": (7, "lqr", "dlqr"), "lmi_smc": (8, "lmi_smc", "lmi_smc_d"),
               "lmi_hinf": (9, "lmi_hinf", "lmi_hinf_d")}
STEER_FIGS = {10: "steering_pp", 11: "steering_lqr", 12: "steering", 13: "steering_hinf"}


def cwpei(iate: float, iape: float, iasa: float, duration: float, n_pitch: float, n_yaw: float, weights=WEIGHTS) -> float:
    """Eq. 70 in percent."""
    w1, w2, w3 = weights
    return 100.0 * (w1 * iate / (n_pitch * duration) + w2 * iape / (n_pitch * duration**2) + w3 * iasa / (n_yaw * duration))


def _index(results: list[Result]) -> dict:
    return {(r.label, r.scenario): r for r in results}


def table3(results: list[Result]) -> list[dict]:
    """Rows of our Table 3: IATE, IAPE from each balance run, IASA from the family's steering run."""
    idx = _index(results)
    rows = []
    for b in BALANCE:
        steer = idx.get((f"steering/{STEERING_OF[b]}", "steering"))
        for cond in CONDITIONS:
            r = idx.get((b, cond))
            if r is None:
                continue
            m, ms = r.metrics, (steer.metrics if steer else {})
            row = {"controller": b, "condition": cond, "fell": (not m) or m.get("fell", True), "error": r.error,
                   "via": r.via}
            if m:
                iasa = ms.get("IASA", float("nan"))
                n = m["normalisers"]
                row.update({"IATE": m["IATE"], "IAPE": m["IAPE"], "IASA": iasa, "duration": m["duration"],
                            "CWPEI": cwpei(m["IATE"], m["IAPE"], iasa, m["duration"], n["n_pitch"], n["n_yaw"]),
                            "peak_voltage": m["peak_voltage"], "settling": m["settling_time_psi"]})
            pr = paper.TABLE3.get((PAPER_ROW[cond], b))
            if pr:
                row["paper"] = dict(zip(("IATE", "IAPE", "IASA", "CWPEI"), pr))
            rows.append(row)
    return rows


def per_table(rows: list[dict]) -> list[dict]:
    out = []
    for b in BALANCE:
        vals = [r["CWPEI"] for r in rows if r["controller"] == b and not r["fell"] and "CWPEI" in r]
        fell = [r["condition"] + (" (void)" if r["error"] else "") for r in rows if r["controller"] == b and r["fell"]]
        if not vals and not fell:
            continue
        out.append({"controller": b, "per": per(vals) if len(vals) > 1 else float("nan"), "n": len(vals),
                    "fell": fell, "paper": paper.PER.get(b)})
    return out


# --------------------------------------------------------------------------
# figures
# --------------------------------------------------------------------------
def _fig(panels: list[tuple[str, callable]], runs: dict, title: str, ncols: int = 2):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nrows = (len(panels) + ncols - 1) // ncols
    fig, ax = plt.subplots(nrows, ncols, figsize=(11, 3 * nrows), squeeze=False)
    for a, (label, get) in zip(ax.ravel(), panels):
        for name, r in runs.items():
            if len(r.t) == 0:
                continue
            tt, yy = get(r)
            a.plot(tt, yy, label=name, lw=1)
        a.set_title(label, fontsize=9)
        a.set_xlabel("t [s]", fontsize=8)
        a.grid(alpha=0.3)
    for a in ax.ravel()[len(panels):]:
        a.axis("off")
    ax[0, 0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return png_bytes(fig)


STEER_PANELS = [
    ("(a) yaw phi and phi_r = sin t [rad]", lambda r: (r.t, r.x[:, 4])),
    ("(b) yaw rate dphi and dphi_r = cos t [rad/s]", lambda r: (r.t, r.x[:, 5])),
]


def figures(results: list[Result], out: Path) -> dict[str, str]:
    """The paper's Figs. 3-14 as PNG files; returns {figure: file name}."""
    idx = _index(results)
    files = {}

    def put(name: str, data: bytes) -> None:
        write_atomic(out / name, data)
        files[name.split("_")[0]] = name

    sw = {"sat (default)" if lbl == "lmi_smc" else lbl.split("/")[1]: r for (lbl, sc), r in idx.items()
          if sc == "exp1" and (lbl == "lmi_smc" or lbl.startswith("switching/"))}
    if sw:
        put("fig3_switching.png", _fig(BALANCE_PANELS, dict(sorted(sw.items())), "Fig. 3: switching functions of LMI-SMC, experiment 1"))
    for num, cond, title in ((4, "exp1", "experiment 1"), (5, "exp2", "experiment 2, f = 0.3 sin t")):
        runs = {b: idx[(b, cond)] for b in BALANCE if (b, cond) in idx and not idx[(b, cond)].metrics.get("fell", True)}
        if runs:
            put(f"fig{num}_{cond}.png", _fig(BALANCE_PANELS, runs, f"Fig. {num}: controllers, {title} (runs that fell are left out)"))
    for fam, (num, cont, disc) in FAMILY_FIGS.items():
        runs = {}
        for name in (cont, disc):
            for cond, lab in (("exp1", "N"), ("exp3_M", "M"), ("exp3_H", "H")):
                r = idx.get((name, cond))
                if r is not None and not r.metrics.get("fell", True):
                    runs[f"{name} {lab}"] = r
        if runs:
            put(f"fig{num}_{fam}.png", _fig(BALANCE_PANELS[:5], runs, f"Fig. {num}: {fam} after the robot's parameters change"))
    for num, s in STEER_FIGS.items():
        r = idx.get((f"steering/{s}", "steering"))
        if r is not None and len(r.t):
            ref = SimpleNamespace(t=r.t, x=np.column_stack([np.zeros((len(r.t), 4)), r.ref[:, :2]]))
            put(f"fig{num}_{s}.png", _fig(STEER_PANELS, {s: r, "reference": ref}, f"Fig. {num}: trajectory tracking, {s}"))
    rows = table3(results)
    if rows:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(11, 4))
        ctrls = [b for b in BALANCE if any(r["controller"] == b for r in rows)]
        w = 0.8 / len(CONDITIONS)
        for j, cond in enumerate(CONDITIONS):
            vals = []
            for b in ctrls:
                r = next((r for r in rows if r["controller"] == b and r["condition"] == cond), None)
                vals.append(r["CWPEI"] if r and not r["fell"] else 0.0)
            ax.bar(np.arange(len(ctrls)) + j * w, vals, w, label=cond)
        ax.set_xticks(np.arange(len(ctrls)) + 0.4 - w / 2)
        ax.set_xticklabels(ctrls, fontsize=8)
        ax.set_ylabel("CWPEI [%]")
        ax.set_title("Fig. 14: CWPEI in the robustness test (0 = the robot fell)")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, axis="y")
        fig.tight_layout()
        put("fig14_cwpei.png", png_bytes(fig))
    return files


# --------------------------------------------------------------------------
# the report
# --------------------------------------------------------------------------
def _f(v, digits=3):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.3e}"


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
    }


def write_report(robot: Robot, gains: Gains, results: list[Result], out: Path, target: str, seconds: float) -> Path:
    """docs/reproduction/README.md, results.json and the figures."""
    out = Path(out)
    rows = table3(results)
    pers = per_table(rows)
    figs = figures(results, out)
    limit = gains.actuator.limit
    peaks = [{"controller": r["controller"], "condition": r["condition"], "peak": _f(r.get("peak_voltage"), 4),
              "over": "void" if r["error"] else ("fell" if r["fell"] else ("at the limit" if r.get("peak_voltage", 0) >= limit - 1e-9 else "no")),
              "fell": r["fell"]}
             for r in rows if r["condition"] in ("exp1", "exp2")]
    errata = [row.as_dict() for row in audit(robot) if not row.agrees]
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(resources.templates() / "reproduction")), undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True)
    ctx = {
        "robot": robot.name,
        "target": target,
        "n_runs": len(results),
        "seconds": f"{seconds:.0f}",
        "limit": _f(limit),
        "weights": " / ".join(str(w) for w in WEIGHTS),
        "facts": _assumption_facts(robot, gains),
        "rows": [
            {"controller": r["controller"], "condition": r["condition"], "fell": r["fell"],
             "IATE": _f(r.get("IATE")), "IAPE": _f(r.get("IAPE")), "IASA": _f(r.get("IASA")),
             "CWPEI": _f(r.get("CWPEI"), 4), "settling": _f(r.get("settling")),
             "paper": {k: _f(v, 4) for k, v in r["paper"].items()} if "paper" in r else None,
             "error": r["error"], "via": r["via"]}
            for r in rows
        ],
        "pers": [{"controller": p["controller"], "per": f"{100 * p['per']:.2f} %" if np.isfinite(p["per"]) else "-",
                  "paper": f"{100 * p['paper']:.2f} %" if p["paper"] is not None else "-",
                  "fell": ", ".join(p["fell"]) or "none"} for p in pers],
        "peaks": peaks,
        "figures": [{"key": k, "file": v} for k, v in sorted(figs.items(), key=lambda kv: int(kv[0][3:]))],
        "errata": errata,
        "paper_per_lmi_smc": f"{100 * paper.PER['lmi_smc']:.2f} %",
        "voids": sorted({f"{r.label}: {r.error}" for r in results if r.error}),
        "vias": sorted({f"{r.label}: {r.via}" for r in results if r.via}),
    }
    text = env.get_template("README.md.j2").render(**ctx)
    write_atomic(out / "README.md", text)
    write_atomic(out / "results.json", json.dumps({"table3": rows, "per": pers, "peaks": peaks}, indent=2, sort_keys=True,
                                                  default=lambda o: None) + "\n")
    return out / "README.md"
