"""Benchmark (not a test): the in-process target, batched sweeps and the command's overhead,
each beside the way it was done before (one run at a time over a pty).

* one run of experiment 1 (10 s of plant time): the SIL library in-process, and the host
  build over a pty, in x real time of the loop;
* sweep throughput of 10-s runs: ``--target sil`` (batched, every core) and ``--target host``
  (one run at a time over a pty, as every sweep ran before), in runs per second;
* ``twsbr hil`` as a whole command (interpreter start, imports, render, build, run, outputs):
  the first time with an empty build cache, then with the cache warm, with and without plots.

Each figure records the CPU time the hypervisor took meanwhile (``steal``), which is what
makes single figures on a shared VM vary.  Writes bench/out/sweep.json.

    python bench/bench_sweep.py
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from twsbr.codegen.quantise import quantise
from twsbr.contract import load_gains
from twsbr.fsutil import write_atomic
from twsbr.hil.session import firmware_controller, firmware_run
from twsbr.hil.sweep import sweep
from twsbr.plant.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
GAINS = ROOT / "firmware/generated/gains.json"
RANGES = {"M": (0.7, 1.5), "H": (0.8, 1.45), "m": (0.9, 1.3), "Rm": (0.85, 1.15), "Kt": (0.9, 1.1), "Kb": (0.9, 1.1),
          "fm": (0.5, 2.0)}


def cpu_ticks() -> tuple[int, int] | None:
    try:
        fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    except (OSError, ValueError):
        return None
    return (fields[7], sum(fields)) if len(fields) == 8 else None


def measured(fn):
    """(value of fn(), seconds, steal share)."""
    before, t0 = cpu_ticks(), time.perf_counter()
    value = fn()
    seconds, after = time.perf_counter() - t0, cpu_ticks()
    steal = (after[0] - before[0]) / max(1, after[1] - before[1]) if before and after else None
    return value, seconds, steal


def single_runs(doc, sc, target: str, n: int = 7) -> dict:
    fp = quantise(doc, doc.pair())
    factors = []
    for _ in range(n):
        with firmware_controller(target, doc, fp, ROOT / "firmware/generated", sc) as ctrl:
            run = firmware_run(doc, sc, ctrl)
        factors.append(sc.duration / run.wall_time)
    return {"median_x_realtime": statistics.median(factors), "runs": factors}


def sweeps(doc, sc) -> dict:
    out = {}
    for target, n in (("sil", 2000), ("host", 40)):
        samples, seconds, steal = measured(lambda: sweep(doc, "lmi_smc", "steering", RANGES, n, 1, sc, target, progress=False)[0])
        out[target] = {"runs": n, "seconds": seconds, "runs_per_second": n / seconds, "steal": steal,
                       "balanced": sum(s.outcome == "balanced" for s in samples)}
    return out


def commands() -> dict:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "XDG_CACHE_HOME": str(Path(tmp) / "cache")}  # an empty build cache
        twsbr = [sys.executable, "-m", "twsbr.cli"]
        for label, target, extra in (("host, first build", "host", []), ("host", "host", []), ("host --no-plot", "host", ["--no-plot"]),
                                     ("sil, first build", "sil", []), ("sil", "sil", []), ("sil --no-plot", "sil", ["--no-plot"])):
            argv = twsbr + ["hil", "--scenario", str(ROOT / "scenarios/exp1.toml"), "--gains", str(GAINS), "--target", target,
                            "-o", str(Path(tmp) / label.replace(" ", "_"))] + extra
            times = []
            for _ in range(1 if "first" in label else 5):
                _, seconds, _ = measured(lambda: subprocess.run(argv, check=True, capture_output=True, env=env))
                times.append(seconds)
            out[label] = {"median_s": statistics.median(times), "runs_s": times}
    return out


def main() -> int:
    doc = load_gains(GAINS)
    sc = load_scenario(ROOT / "scenarios/exp1.toml")
    result = {
        "single_run": {"sil": single_runs(doc, sc, "sil"), "host_pty": single_runs(doc, sc, "host")},
        "sweep": sweeps(doc, sc),
        "hil_command": commands(),
        "cores": len(os.sched_getaffinity(0)),
    }
    s, sw = result["single_run"], result["sweep"]
    print(f"one run of exp1 (10 s): sil {s['sil']['median_x_realtime']:.0f}x real time, "
          f"host over a pty {s['host_pty']['median_x_realtime']:.0f}x")
    print(f"sweep of 10-s runs: sil {sw['sil']['runs_per_second']:.0f} runs/s ({sw['sil']['runs']} runs, steal "
          f"{sw['sil']['steal'] or 0:.0%}); host over a pty, one at a time: {sw['host']['runs_per_second']:.1f} runs/s")
    for label, c in result["hil_command"].items():
        print(f"twsbr hil, {label:18s} {c['median_s']:.2f} s")
    write_atomic(ROOT / "bench/out/sweep.json", json.dumps(result, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
