"""Benchmark (not a test): the estimator's two forms and the law on the ATmega328P, per robot.

For every bundled robot (synthesised from its robot file) and its default controller pair:
the cycles of one period of the estimator in its speed form (straight-line assembly) and its
size form (one loop over a table), of the law, and of both (bench/avr_step_bench.c in our
libsimavr harness, Timer1 at clk/1 around the calls); the flash and static RAM of the
standalone image (sensors -> estimator -> law -> PWM) with each form, of the
standalone+telemetry image (size form) and the HIL image (speed form); and the proven bounds
against the designed filter.
Writes bench/out/estimator.json and prints a table.

    python bench/bench_estimator.py [--robot robots/paper.toml ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from twsbr.codegen.build import build_avr_firmware, build_avr_program, build_sim_tools
from twsbr.codegen.gains import gains_of
from twsbr.codegen.pipeline import synthesize
from twsbr.codegen.quantise import quantise
from twsbr.codegen.render import render
from twsbr.fsutil import write_atomic
from twsbr.plant.robot import load_robot

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = ("robots/paper.toml", "robots/hoverboard.toml", "robots/heavy.toml")


def _cycles(runner: Path, elf: Path) -> dict:
    out = subprocess.run([str(runner), str(elf), "1"], capture_output=True, text=True, check=True).stdout
    return {v: {"min": int(lo), "max": int(hi)} for v, lo, hi in re.findall(r"^([a-z+]+) min (\d+) max (\d+)", out, re.M)}


def with_emit(gains, emit: str):
    settings = dataclasses.replace(gains.estimator.settings, emit=emit)
    return dataclasses.replace(gains, estimator=dataclasses.replace(gains.estimator, settings=settings))


def measure(robot_file: Path, work: Path, runner: Path) -> dict:
    robot = load_robot(robot_file)
    gains = gains_of(synthesize(robot, [robot.firmware.balance] + ([robot.firmware.steering] if robot.firmware.steering else [])))
    pair = gains.pair()
    res = {"pair": list(pair.names)}
    for form in ("speed", "size"):
        g = with_emit(gains, form)
        fp = quantise(g, pair)
        gen = render(g, fp, work / f"{robot.name}_{form}").dir
        elf = build_avr_program(gen, [ROOT / "bench/avr_step_bench.c"], work / f"{robot.name}_{form}.elf")
        c = _cycles(runner, elf)
        res[form] = {"estimator": c["estimator"], "estimator+law": c["estimator+law"],
                     "standalone": dataclasses.asdict(build_avr_firmware(gen, work / f"sa_{robot.name}_{form}",
                                                                         profile="standalone"))}
        res["law"] = c["fixed"]
        if form == "speed":
            res["hil"] = dataclasses.asdict(build_avr_firmware(gen, work / f"hil_{robot.name}"))
        else:
            res["telemetry"] = dataclasses.asdict(build_avr_firmware(gen, work / f"tl_{robot.name}",
                                                                     profile="standalone+telemetry"))
            res["bound_lsb"] = {o.signal: o.error_lsb for f in (fp.estimator.balance, fp.estimator.steering)
                                for o in f.outputs}
            res["byte_products"] = fp.estimator.muls
    for k in ("hil", "telemetry"):
        res[k] = {"flash": res[k]["flash"], "ram": res[k]["ram"]}
    for form in ("speed", "size"):
        res[form]["standalone"] = {"flash": res[form]["standalone"]["flash"], "ram": res[form]["standalone"]["ram"]}
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", type=Path, action="append", help="robot file (repeatable; default: the bundled three)")
    ap.add_argument("-o", "--output", type=Path, default=ROOT / "bench/out/estimator.json")
    args = ap.parse_args()
    robots = args.robot or [ROOT / r for r in ROBOTS]
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        _, runner = build_sim_tools(work / "sim")
        print(f"{'robot':11s} {'pair':22s} {'est speed':>10s} {'est size':>9s} {'law':>9s} {'standalone speed':>17s} "
              f"{'standalone size':>16s} {'telemetry':>10s} {'hil':>10s}")
        for rf in robots:
            r = measure(rf, work, runner)
            name = load_robot(rf).name
            results[name] = r
            print(f"{name:11s} {'+'.join(n for n in r['pair'] if n):22s} {r['speed']['estimator']['max']:>10d} "
                  f"{r['size']['estimator']['max']:>9d} {r['law']['min']:>4d}-{r['law']['max']:<4d} "
                  f"{r['speed']['standalone']['flash']:>11d} B {r['speed']['standalone']['ram']:>3d} "
                  f"{r['size']['standalone']['flash']:>10d} B {r['size']['standalone']['ram']:>3d} "
                  f"{r['telemetry']['flash']:>8d} B {r['hil']['flash']:>8d} B")
    write_atomic(args.output, json.dumps({"cpu": "ATmega328P @ 16 MHz (simavr)", "results": results}, indent=2,
                                         sort_keys=True) + "\n")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
