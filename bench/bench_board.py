"""Benchmark (not a test): emulation speed of the AVR image with the virtual board on and off.

The HAL test program (tests/c/hal_board_avr.c) in simavr, 10 s of emulated time in
10 ms periods, each period a hal_sensors() request and both motors at 50 % (so the
Timer0 dither ISR and the PWM pins are busy):

* off: the plain harness, USART0 only (no IMU: the TWI reads go unanswered);
* on:  the virtual board (IMU, encoders at rest, PWM and direction pins measured);
* on + edges: the same with 300 encoder edges per period on each wheel.

Prints the median real-time factor of three runs each and writes bench/out/board.json.

    python bench/bench_board.py
"""

from __future__ import annotations

import ctypes
import json
import statistics
import struct
import tempfile
import time
from pathlib import Path

from twsbr.codegen.build import AVR_F_CPU, FIRMWARE, build_avr_program, build_sim_tools
from twsbr.fsutil import write_atomic
from twsbr.hil.simavr import VirtualBoard, _load

ROOT = Path(__file__).resolve().parent.parent
PERIODS = 1000  # 10 s
RUNS = 3
MOTORS = b"M" + struct.pack("<hh", 2048, -2048)


def off(elf: Path, lib_path: Path) -> float:
    lib = _load(lib_path)
    h = lib.twsbr_sim_open(str(elf).encode(), AVR_F_CPU)
    buf = ctypes.create_string_buffer(4096)
    try:
        lib.twsbr_sim_feed(h, MOTORS, len(MOTORS))
        t0 = time.perf_counter()
        for k in range(PERIODS):
            lib.twsbr_sim_feed(h, b"S", 1)
            end = (k + 1) * AVR_F_CPU // 100
            while lib.twsbr_sim_cycle(h) < end:
                lib.twsbr_sim_run(h, buf, len(buf), len(buf), end)
        return PERIODS * 0.01 / (time.perf_counter() - t0)
    finally:
        lib.twsbr_sim_close(h)


def on(elf: Path, lib_path: Path, edges: int) -> float:
    with VirtualBoard(elf, lib_path) as b:
        b.feed(MOTORS)
        t0 = time.perf_counter()
        for k in range(PERIODS):
            b.set_encoders(k * edges, -k * edges)
            b.feed(b"S")
            b.run_period()
        return PERIODS * 0.01 / (time.perf_counter() - t0)


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        srcs = [ROOT / "tests/c/hal_board_avr.c", FIRMWARE / "hal/avr/hal_avr.c"]
        elf = build_avr_program(ROOT / "firmware/generated", srcs, work / "hal_board.elf", with_float=False,
                                defines=("TWSBR_LINK_KIND=0",))
        lib, _ = build_sim_tools(work / "sim")
        cases = {"off": lambda: off(elf, lib), "on": lambda: on(elf, lib, 0), "on + edges": lambda: on(elf, lib, 300)}
        result = {}
        for name, fn in cases.items():
            runs = [fn() for _ in range(RUNS)]
            result[name] = {"runs": runs, "median": statistics.median(runs)}
            listed = ", ".join(f"{r:.1f}" for r in runs)
            print(f"board {name:10s}: {result[name]['median']:6.1f}x real time  (runs {listed})")
    out = ROOT / "bench/out/board.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, (json.dumps(result, indent=2) + "\n").encode())


if __name__ == "__main__":
    main()
