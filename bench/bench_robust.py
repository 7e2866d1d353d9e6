"""Robustness figures (docs/effects.md): the firmware where a robot really is.

For every shipped robot, through the generated C in-process (``--target sil``, the same C as
every image) in sensor mode:

* a sweep of 1000 draws over the robot's ``[uncertainty]`` (scenarios/box_sensor.toml: noise
  gyro 4, acc 30 LSB, a 60 LSB gyro bias), its balanced share and runs per second, and 20 of its
  runs again on the host build over a pty, equal run for run;
* one parameter at a time at x0.75 and x1.25 (M, H, R, m, Kt, Jpsi): the late |psi| (the run's
  last 5 s);
* a 5 % dead band, compensated (the robot file says 0.05) and not (the file says 0): late |psi| and
  the wheels' travel over the last 5 s;
* the battery at 80 %, 5 % of the periods missed, the IMU 5 ms late and tilted 2 degrees,
  experiment 3-H: balanced or not;
* the sensor-mode CWPEI of experiment 1 against the ideal state's.

Not a test: it prints a table and writes bench/out/robust.json.  ``python bench/bench_robust.py
[robot ...]``.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from twsbr.codegen.gains import gains_of  # noqa: E402
from twsbr.codegen.pipeline import synthesize  # noqa: E402
from twsbr.codegen.quantise import quantise  # noqa: E402
from twsbr.codegen.render import render  # noqa: E402
from twsbr.contract import apply_factors  # noqa: E402
from twsbr.hil.metrics import score  # noqa: E402
from twsbr.hil.session import firmware_controller, firmware_run  # noqa: E402
from twsbr.hil.sweep import sweep  # noqa: E402
from twsbr.plant.robot import parse_robot  # noqa: E402
from twsbr.plant.scenario import load_scenario  # noqa: E402

SCEN = ROOT / "scenarios"
LATE = 5.0  # s: "late" is the last 5 s of a 10 s run
SINGLES = ("M", "H", "R", "m", "Kt", "Jpsi")


def gains_for(text: str, name: str):
    return gains_of(synthesize(parse_robot(text, f"robots/{name}.toml")))


def late(run, T: float) -> tuple[float, float]:
    """max |psi| and the wheels' travel (max - min theta) over the last 5 s."""
    k = int(round(LATE / T))
    x = run.x[-k:]
    if not np.all(np.isfinite(x)):
        return float("inf"), float("inf")
    return float(np.max(np.abs(x[:, 1]))), float(np.max(x[:, 0]) - np.min(x[:, 0]))


def one_run(gains, gen: Path, sc, target: str = "sil", factors=None):
    fp = quantise(gains, gains.pair())
    plant, supply = apply_factors(gains.plant, factors or {})
    with firmware_controller(target, gains, fp, gen, sc) as ctrl:
        return firmware_run(gains, sc, ctrl, plant=plant, supply=supply)


def robot_figures(name: str) -> dict:
    text = (ROOT / f"robots/{name}.toml").read_text()
    t0 = time.perf_counter()
    gains = gains_for(text, name)
    out = {"synth_seconds": time.perf_counter() - t0, "pair": list(gains.pair().names)}
    with tempfile.TemporaryDirectory() as tmp:
        gen = render(gains, quantise(gains, gains.pair()), Path(tmp) / "gen").dir
        box = load_scenario(SCEN / "box_sensor.toml")
        bal, st = gains.pair().names
        for _ in range(2):  # the second is the figure: the first pays for the build and the workers' start
            samples, names, factors, seconds = sweep(gains, bal, st, None, 1000, 1, box, "sil", progress=False)
        counts = {o: sum(s.outcome == o for s in samples) for o in ("balanced", "not settled", "fell", "cut off", "void")}
        out["sweep"] = {"runs": len(samples), **counts, "balanced_share": counts["balanced"] / len(samples),
                        "seconds": seconds, "runs_per_second": len(samples) / seconds}
        host, _, _, _ = sweep(gains, bal, st, None, 20, 1, box, "host", progress=False)
        timing = ("step_cycles",)  # the host build's step in wall-clock ns
        out["sweep"]["host_equal_20"] = all(
            {k: v for k, v in a.metrics.items() if k not in timing} == {k: v for k, v in b.metrics.items() if k not in timing}
            and a.outcome == b.outcome for a, b in zip(samples[:20], host))
        exp1 = load_scenario(SCEN / "exp1_sensor.toml")
        out["singles"] = {}
        for k in SINGLES:
            for f in (0.75, 1.25):
                out["singles"][f"{k} x{f}"] = late(one_run(gains, gen, exp1, factors={k: f}), gains.T)[0]
        for label, scen in (("sag 20 %", "exp1_sag"), ("missed 5 %", "exp1_missed"), ("IMU 5 ms, 2 deg", "exp1_imu"),
                            ("exp3-H", "exp3_H_sensor")):
            run = one_run(gains, gen, load_scenario(SCEN / f"{scen}.toml"))
            out[label] = late(run, gains.T)[0]
        ideal = one_run(gains, gen, load_scenario(SCEN / "exp1.toml"))
        sensed = one_run(gains, gen, exp1)
        cw = [score(r, 0.1, 1.0, gains.actuator.limit)["CWPEI_percent"] for r in (ideal, sensed)]
        out["cwpei"] = {"ideal": cw[0], "sensor": cw[1], "ratio": cw[1] / cw[0]}
    dead = load_scenario(SCEN / "exp1_dead_band.toml")
    for label, db in (("dead band 5 % compensated", "0.05"), ("dead band 5 % uncompensated", "0.0")):
        g = gains_for(_with_dead_band(text, db), name)
        with tempfile.TemporaryDirectory() as tmp:
            gen = render(g, quantise(g, g.pair(force=True)), Path(tmp) / "gen").dir
            fp = quantise(g, g.pair(force=True))
            with firmware_controller("sil", g, fp, gen, dead) as ctrl:
                run = firmware_run(g, dead, ctrl)
        out[label] = dict(zip(("late_psi", "travel"), late(run, g.T)))
    return out


def _with_dead_band(text: str, value: str) -> str:
    import re

    if re.search(r"^dead_band = .*$", text, flags=re.M):
        return re.sub(r"^dead_band = .*$", f"dead_band = {value}", text, flags=re.M)
    return text.replace("[actuator]\n", f"[actuator]\ndead_band = {value}\n", 1)


def main() -> None:
    robots = sys.argv[1:] or ["paper", "hoverboard", "heavy", "small"]
    results = {}
    for name in robots:
        r = results[name] = robot_figures(name)
        s = r["sweep"]
        print(f"{name}: {r['pair'][0]} + {r['pair'][1]}, synth {r['synth_seconds']:.1f} s")
        print(f"  sweep n={s['runs']} sil sensor: {100 * s['balanced_share']:.1f} % balanced ({s['fell']} fell, "
              f"{s['not settled']} not settled), {s['runs_per_second']:.0f} runs/s, host equal on 20: {s['host_equal_20']}")
        print("  singles (late |psi|, rad): " + ", ".join(f"{k} {v:.1e}" for k, v in r["singles"].items()))
        for k in ("sag 20 %", "missed 5 %", "IMU 5 ms, 2 deg", "exp3-H"):
            print(f"  {k}: late |psi| {r[k]:.1e} rad")
        for k in ("dead band 5 % compensated", "dead band 5 % uncompensated"):
            print(f"  {k}: late |psi| {r[k]['late_psi']:.1e} rad, wheels travel {r[k]['travel']:.3f} rad")
        c = r["cwpei"]
        print(f"  CWPEI exp1: ideal {c['ideal']:.2f} %, sensor {c['sensor']:.2f} % ({c['ratio']:.2f}x)")
    out = ROOT / "bench/out"
    out.mkdir(exist_ok=True)
    (out / "robust.json").write_text(json.dumps(results, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
