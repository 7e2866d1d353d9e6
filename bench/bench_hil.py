"""Benchmark (not a test): host HIL speed, lockstep over a pty and over slcan.

Runs experiment 1 (10 s of plant time) through the host-built firmware five times
per transport and reports the median real-time factor.  Writes bench/out/hil.json.

    python bench/bench_hil.py
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from codegen.fsutil import write_atomic  # noqa: E402
from codegen.gains import load_gains  # noqa: E402
from hil.scenario import load_scenario  # noqa: E402
from hil.session import hil_session  # noqa: E402


def main() -> int:
    doc = load_gains(ROOT / "firmware/generated/gains.json")
    sc = load_scenario(ROOT / "scenarios/exp1.toml")
    out = {}
    for transport, endpoint in (("serial", "pty"), ("serial", "tcp"), ("can", "pty")):
        factors = []
        for _ in range(5):
            ses = hil_session(doc, sc, "lmi_smc", "steering", None, transport=transport, endpoint=endpoint, compare=False)
            factors.append(ses.metrics["realtime_factor"])
        key = f"{transport}/{endpoint}"
        out[key] = {"median_realtime_factor": statistics.median(factors), "runs": factors,
                    "steps_per_s": statistics.median(factors) / doc["T"]}
        print(f"{key:11s} median {statistics.median(factors):6.1f}x real time ({out[key]['steps_per_s']:.0f} steps/s)")
    write_atomic(ROOT / "bench/out/hil.json", json.dumps(out, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
