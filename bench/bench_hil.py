"""Benchmark (not a test): host HIL speed, lockstep over a pty, over TCP and over slcan.

Builds the host firmware of the default robot once, then runs experiment 1 (10 s of
plant time) through it seven times per transport and reports the median real-time
factor of the loop.  Each run also records the CPU time the hypervisor took from
this machine meanwhile (``steal`` in /proc/stat): on a shared VM that, not the code,
is what makes single runs slow, so the median over runs with little steal is
reported beside the plain one.  Writes bench/out/hil.json.

    python bench/bench_hil.py
"""

from __future__ import annotations

import json
import statistics
import sys
import tempfile
from pathlib import Path

from twsbr.codegen.build import build_host_firmware
from twsbr.codegen.quantise import quantise
from twsbr.codegen.render import render
from twsbr.contract import load_gains
from twsbr.fsutil import write_atomic
from twsbr.hil.controllers import LinkController
from twsbr.hil.session import firmware_run
from twsbr.hil.targets import HostTarget
from twsbr.hil.transport import LinkError
from twsbr.plant.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent

RUNS = 7
LOW_STEAL = 0.05  # a run counts as uncontended when the hypervisor took under 5 % of the CPU time


def cpu_ticks() -> tuple[int, int] | None:
    """(steal, total) jiffies of all CPUs, or None where /proc/stat has no steal column."""
    try:
        fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    except (OSError, ValueError):
        return None
    return (fields[7], sum(fields)) if len(fields) == 8 else None


def main() -> int:
    doc = load_gains(ROOT / "firmware/generated/gains.json")
    sc = load_scenario(ROOT / "scenarios/exp1.toml")
    fp = quantise(doc, doc.pair("lmi_smc", "steering"))
    work = Path(tempfile.mkdtemp(prefix="twsbr_bench_hil_"))
    render(doc, fp, work / "firmware")
    exe = build_host_firmware(work / "firmware", work / "build")
    out = {}
    for transport, endpoint in (("serial", "pty"), ("serial", "tcp"), ("can", "pty")):
        runs, void = [], []
        for _ in range(RUNS):
            target = HostTarget(work / "firmware", transport, endpoint, exe=exe)
            link = target.start()
            before = cpu_ticks()
            try:
                run = firmware_run(doc, sc, LinkController(link, doc, fp, "host", transport, with_reference=False))
            except LinkError as exc:  # the host stalled past the firmware's link timeout: a void run
                void.append(str(exc))
                continue
            finally:
                after = cpu_ticks()
                link.close()
                target.stop()
            steal = (after[0] - before[0]) / max(1, after[1] - before[1]) if before and after else None
            runs.append({"realtime_factor": sc.duration / run.wall_time, "steal": steal})
        factors = [r["realtime_factor"] for r in runs]
        calm = [r["realtime_factor"] for r in runs if r["steal"] is not None and r["steal"] < LOW_STEAL]
        key = f"{transport}/{endpoint}"
        out[key] = {
            "median_realtime_factor": statistics.median(factors) if factors else None,
            "median_realtime_factor_low_steal": statistics.median(calm) if calm else None,
            "runs": runs,
            "void_runs": void,
        }
        spread = f"runs {min(factors):.0f}-{max(factors):.0f}x" if factors else "no valid run"
        calm_s = f"{statistics.median(calm):.1f}x over the {len(calm)} runs with steal < {LOW_STEAL:.0%}" if calm else "no run with low steal"
        print(f"{key:11s} median {statistics.median(factors) if factors else 0:6.1f}x real time ({spread}; {len(void)} void); "
              f"{calm_s}")
    write_atomic(ROOT / "bench/out/hil.json", json.dumps(out, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
