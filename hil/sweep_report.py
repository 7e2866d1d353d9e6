"""Outputs of ``twsbr sweep``: sweep.json, samples.csv and the CWPEI histogram."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from twsbr.fsutil import write_atomic

from .report import png_bytes

BALANCED_PSI = 0.01  # rad: final |psi| of a run that stayed balanced


def summarise(results, draws: np.ndarray, names: list[str], seconds: float, controller: str, target: str) -> dict:
    n = len(results)
    balanced = np.array([bool(r.metrics) and not r.metrics["fell"] and r.metrics["final_abs_psi"] < BALANCED_PSI for r in results])
    cw = np.array([r.metrics.get("CWPEI_percent", np.nan) if r.metrics else np.nan for r in results])
    ok = balanced & np.isfinite(cw)
    worst = int(np.nanargmax(np.where(ok, cw, -np.inf))) if ok.any() else None
    failed = [int(i) for i in np.nonzero(~balanced)[0]]
    return {
        "controller": controller,
        "target": target,
        "runs": n,
        "balanced_share": float(balanced.mean()) if n else 0.0,
        "cwpei_percent": {
            "mean": float(np.mean(cw[ok])) if ok.any() else None,
            "median": float(np.median(cw[ok])) if ok.any() else None,
            "p5": float(np.percentile(cw[ok], 5)) if ok.any() else None,
            "p95": float(np.percentile(cw[ok], 95)) if ok.any() else None,
            "max": float(cw[worst]) if worst is not None else None,
        },
        "worst_case": {"run": worst, "factors": dict(zip(names, map(float, draws[worst])))} if worst is not None else None,
        "not_balanced": [{"run": i, "factors": dict(zip(names, map(float, draws[i]))),
                          "why": results[i].error or ("fell" if results[i].metrics.get("fell") else "not settled")}
                         for i in failed[:20]],
        "seconds": seconds,
        "runs_per_second": n / seconds if seconds else None,
    }


def write_sweep(out: Path, summary: dict, results, draws: np.ndarray, names: list[str]) -> list[Path]:
    out = Path(out)
    buf = io.StringIO()
    buf.write("run," + ",".join(names) + ",balanced,CWPEI_percent,peak_voltage\n")
    for i, (r, row) in enumerate(zip(results, draws)):
        m = r.metrics
        bal = bool(m) and not m["fell"] and m["final_abs_psi"] < BALANCED_PSI
        buf.write(f"{i}," + ",".join(f"{v:.6g}" for v in row) +
                  f",{int(bal)},{m.get('CWPEI_percent', float('nan')):.6g},{m.get('peak_voltage', float('nan')):.6g}\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cw = np.array([r.metrics.get("CWPEI_percent", np.nan) for r in results if r.metrics and not r.metrics["fell"]])
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.hist(cw[np.isfinite(cw)], bins=40)
    ax.set_xlabel("CWPEI [%]")
    ax.set_ylabel("runs")
    ax.set_title(f"{summary['controller']}: {summary['runs']} runs, {100 * summary['balanced_share']:.1f} % balanced")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return [
        write_atomic(out / "sweep.json", json.dumps(summary, indent=2, sort_keys=True) + "\n"),
        write_atomic(out / "samples.csv", buf.getvalue()),
        write_atomic(out / "cwpei_hist.png", png_bytes(fig)),
    ]
