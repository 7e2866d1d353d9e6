"""Benchmark (not a test): cycles of one controller step on the ATmega328P in simavr.

For every controller pair that works at T it renders the C, builds
bench/avr_step_bench.c for the ATmega328P, runs it in our libsimavr harness
(cycle-accurate; Timer1 at clk/1 read around the call) and reports the fixed-point
and float cycles of the law, their ratio, the estimator's period and the estimator
and law together (what a standalone robot runs every period), and the whole HIL
firmware's flash and RAM (avr-size).
Writes bench/out/step_cycles.json and prints a table.

    python bench/bench_step.py [--gains build/gains.json]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from twsbr.codegen.build import build_avr_firmware, build_avr_program, build_sim_tools
from twsbr.codegen.quantise import quantise
from twsbr.codegen.render import render
from twsbr.contract import load_gains
from twsbr.fsutil import write_atomic

ROOT = Path(__file__).resolve().parent.parent


def measure(doc, balance, steering, work: Path, runner: Path) -> dict:
    gen = work / f"gen_{balance}_{steering}"
    render(doc, quantise(doc, doc.pair(balance, steering)), gen)
    elf = build_avr_program(gen, [ROOT / "bench/avr_step_bench.c"], work / f"bench_{balance}_{steering}.elf")
    out = subprocess.run([str(runner), str(elf), "1"], capture_output=True, text=True, check=True).stdout
    res = {}
    for variant, lo, hi in re.findall(r"^([a-z+]+) min (\d+) max (\d+)", out, re.M):
        res[variant] = {"min": int(lo), "max": int(hi)}
    img = build_avr_firmware(gen, work / f"fw_{balance}_{steering}")
    res["ratio"] = res["float"]["min"] / res["fixed"]["max"]
    res["firmware_flash"] = img.flash
    res["firmware_ram"] = img.ram
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains", type=Path, default=ROOT / "firmware/generated/gains.json")
    ap.add_argument("-o", "--output", type=Path, default=ROOT / "bench/out/step_cycles.json")
    args = ap.parse_args()
    doc = load_gains(args.gains)
    ok = [c for c in doc.controllers.values() if c.stable_at_T]
    balance = [c.name for c in ok if c.subsystem == "balance"]
    steering = [c.name for c in ok if c.subsystem == "steering"]
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        _, runner = build_sim_tools(work / "sim")
        print(f"{'balance':11s} {'steering':11s} {'fixed':>11s} {'float':>11s} {'ratio':>6s} {'estimator':>11s} "
              f"{'est+law':>11s} {'flash':>6s} {'RAM':>4s}")
        for b in balance:
            for s in steering:
                r = measure(doc, b, s, work, runner)
                results[f"{b}+{s}"] = r
                e, el = r["estimator"], r["estimator+law"]
                print(f"{b:11s} {s:11s} {r['fixed']['min']:5d}-{r['fixed']['max']:<5d} {r['float']['min']:5d}-{r['float']['max']:<5d} "
                      f"{r['ratio']:6.1f} {e['min']:5d}-{e['max']:<5d} {el['min']:5d}-{el['max']:<5d} "
                      f"{r['firmware_flash']:6d} {r['firmware_ram']:4d}")
    write_atomic(args.output, json.dumps({"robot": doc.robot.name, "cpu": "ATmega328P @ 16 MHz (simavr)", "results": results}, indent=2, sort_keys=True) + "\n")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
