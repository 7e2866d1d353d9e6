"""Outputs of ``twsbr sweep``: sweep.json (the summary), samples.csv (one row per run) and
the CWPEI histogram.  Void runs are counted apart: the balanced share is over the runs that
completed."""

from __future__ import annotations

import io
import json
from collections import Counter
from pathlib import Path

import numpy as np

from twsbr.fsutil import write_atomic

from .metrics import OUTCOMES
from .report import png_bytes


def summarise(samples, seconds: float, controller: str, target: str, seed: int) -> dict:
    """The sweep's summary; every number but ``seconds`` and ``runs_per_second`` is a function
    of the runs alone (the same seed gives the same summary on any machine, at any load)."""
    n = len(samples)
    counts = Counter(s.outcome for s in samples)
    completed = n - counts["void"]
    ok = [s for s in samples if s.outcome == "balanced" and np.isfinite(s.metrics.get("CWPEI_percent", np.nan))]
    cw = np.array([s.metrics["CWPEI_percent"] for s in ok])
    worst = max(ok, key=lambda s: s.metrics["CWPEI_percent"]) if ok else None
    stats = ({"mean": float(cw.mean()), "median": float(np.median(cw)), "p5": float(np.percentile(cw, 5)),
              "p95": float(np.percentile(cw, 95)), "max": float(cw.max())} if ok else
             {"mean": None, "median": None, "p5": None, "p95": None, "max": None})
    return {
        "controller": controller,
        "target": target,
        "seed": seed,
        "runs": n,
        "outcomes": {o: counts[o] for o in OUTCOMES},
        "completed": completed,
        "balanced_share": counts["balanced"] / completed if completed else None,
        "cwpei_percent": stats,
        "worst_case": {"run": worst.index, "factors": worst.factors} if worst else None,
        "not_balanced": [{"run": s.index, "factors": s.factors, "outcome": s.outcome}
                         for s in samples if s.outcome not in ("balanced", "void")][:20],
        "void": [{"run": s.index, "factors": s.factors, "why": s.error} for s in samples if s.outcome == "void"][:20],
        "seconds": seconds,
        "runs_per_second": n / seconds if seconds else None,
    }


def samples_csv(samples, names) -> str:
    buf = io.StringIO()
    buf.write("run," + ",".join(names) + ",outcome,CWPEI_percent,peak_voltage\n")
    for s in samples:
        m = s.metrics
        buf.write(f"{s.index}," + ",".join(f"{s.factors[k]:.6g}" for k in names) +
                  f",{s.outcome},{m.get('CWPEI_percent', float('nan')):.6g},{m.get('peak_voltage', float('nan')):.6g}\n")
    return buf.getvalue()


def histogram_png(samples, summary: dict) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cw = np.array([s.metrics["CWPEI_percent"] for s in samples if s.outcome == "balanced"])
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.hist(cw[np.isfinite(cw)], bins=40)
    ax.set_xlabel("CWPEI [%]")
    ax.set_ylabel("runs")
    share = summary["balanced_share"]
    ax.set_title(f"{summary['controller']}: {summary['runs']} runs, "
                 + (f"{100 * share:.1f} % of the completed ones balanced" if share is not None else "none completed"))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return png_bytes(fig)


def write_sweep(out: Path, summary: dict, samples, names, plot: bool = True) -> list[Path]:
    out = Path(out)
    paths = [write_atomic(out / "sweep.json", json.dumps(summary, indent=2, sort_keys=True) + "\n"),
             write_atomic(out / "samples.csv", samples_csv(samples, names))]
    if plot:
        paths.append(write_atomic(out / "cwpei_hist.png", histogram_png(samples, summary)))
    return paths
