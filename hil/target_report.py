"""``twsbr target-report``: timing and size of the firmware, measured by the chip itself.

Experiment 1 runs in simavr on the fixed-point and the float build of the same
controller pair; the firmware times each controller step and each ISR with
Timer1 (clk/8: 8-cycle resolution) and reports them in every command and
telemetry frame.  Flash and RAM come from avr-size.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from twsbr.codegen.quantise import quantise
from twsbr.codegen.render import render
from twsbr.contract import Gains, Pair
from twsbr.fsutil import write_atomic
from twsbr.plant.scenario import Scenario

from .controllers import LinkController
from .session import firmware_run
from .simavr import SimavrTarget


def measure(gains: Gains, sc: Scenario, pair: Pair, work: Path) -> dict:
    fp = quantise(gains, pair)
    gen = render(gains, fp, work / "firmware").dir
    period_cycles = gains.T * gains.board.f_cpu
    balance, steering = pair.names
    out = {"balance": balance, "steering": steering, "scenario": sc.name, "cpu": "ATmega328P @ 16 MHz (simavr)",
           "period_cycles": int(period_cycles), "builds": {}}
    for variant, use_float in (("fixed", False), ("float", True)):
        tgt = SimavrTarget(gen, gains.T, use_float=use_float)
        link = tgt.start()
        try:
            ctrl = LinkController(link, gains, fp, "simavr", "serial", with_reference=sc.reference != "zero")
            run = firmware_run(gains, sc, ctrl)
        finally:
            tgt.stop()
        c = run.cycles[run.cycles > 0]
        out["builds"][variant] = {
            "step_cycles": {"min": int(c.min()), "median": int(np.median(c)), "max": int(c.max())},
            "step_share_of_period": float(np.median(c) / period_cycles),
            "isr_cycles_max": int(run.isr_cycles.max()),
            "flash_bytes": tgt.image.flash,
            "ram_bytes_static": tgt.image.ram,
            "emulated_realtime_factor": sc.duration / run.wall_time,
        }
    fx, fl = out["builds"]["fixed"], out["builds"]["float"]
    out["float_over_fixed_median"] = fl["step_cycles"]["median"] / fx["step_cycles"]["median"]
    return out


def format_report(r: dict) -> str:
    lines = [f"{r['balance']} + {r['steering']} on {r['cpu']}, {r['scenario']}, period {r['period_cycles']} cycles",
             f"{'build':6s} {'step cycles min/median/max':>28s} {'share':>7s} {'ISR max':>8s} {'flash':>7s} {'RAM':>5s} {'x real time':>12s}"]
    for name, b in r["builds"].items():
        s = b["step_cycles"]
        lines.append(f"{name:6s} {s['min']:>10d} {s['median']:>8d} {s['max']:>8d} {b['step_share_of_period']:>7.2%} {b['isr_cycles_max']:>8d} "
                     f"{b['flash_bytes']:>7d} {b['ram_bytes_static']:>5d} {b['emulated_realtime_factor']:>12.1f}")
    lines.append(f"float / fixed (median): {r['float_over_fixed_median']:.1f}x")
    return "\n".join(lines)


def write_report(r: dict, path: Path) -> Path:
    return write_atomic(path, json.dumps(r, indent=2, sort_keys=True) + "\n")
