"""One HIL session end to end: render the controller pair, build it for the
target, start it, run the scenario, score it, write the outputs.

The C that runs is rendered into ``OUT/firmware/`` (kept with the results), from
the same templates and gains as the flashed firmware.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codegen.errors import TwsbrError
from codegen.gains import law_of
from codegen.quantise import quantise
from codegen.render import render

from .metrics import score
from .report import write_run
from .runner import Run, run_hil, run_reference
from .scenario import Scenario
from .targets import HostTarget

TARGETS = ("host", "simavr", "board")


@dataclass(frozen=True)
class Session:
    run: Run
    metrics: dict
    reference: Run | None
    paths: list


def make_target(target: str, gen: Path, work: Path, transport: str, T: float, **kwargs):
    if target == "host":
        return HostTarget(gen, work, transport, kwargs.get("endpoint", "pty"), kwargs.get("sanitize", False))
    if target == "simavr":
        from .simavr import SimavrTarget

        return SimavrTarget(gen, work, T, transport, kwargs.get("bridge", "inprocess"), kwargs.get("use_float", False))
    if target == "board":
        from .board import BoardTarget

        return BoardTarget(kwargs.get("port"), transport)
    raise TwsbrError(f"unknown target {target!r}; expected one of {', '.join(TARGETS)}")


def hil_session(
    doc: dict,
    sc: Scenario,
    balance: str,
    steering: str | None,
    out_dir: Path | None,
    target: str = "host",
    transport: str = "serial",
    realtime: bool = False,
    force: bool = False,
    compare: bool = True,
    progress: bool | None = None,
    **target_kwargs,
) -> Session:
    """Run one scenario through the firmware on a target and (optionally) write the outputs.

    Raises
    ------
    TwsbrError
        For a controller that fails at T (unless ``force``), a build or link failure.
    """
    if target == "board":
        realtime = True  # a physical board cannot wait for the plant
    for name in [balance] + ([steering] if steering else []):
        entry = doc["controllers"].get(name)
        if entry is None:
            raise TwsbrError(f"no controller {name!r} in gains.json; it has {', '.join(doc['controllers'])}")
        if not entry["stable_at_T"] and not force:
            raise TwsbrError(f"{name} fails at T = {doc['T']:g} s ({'; '.join(entry['check']['reasons'])}); --force runs it anyway")
    work = Path(out_dir) if out_dir is not None else None
    if work is None:
        import tempfile

        work = Path(tempfile.mkdtemp(prefix="twsbr_hil_"))
    gen = work / "firmware"
    render(doc, gen, balance, steering)
    fp = quantise(doc, balance, steering)
    tgt = make_target(target, gen, work / "build", transport, doc["T"], **target_kwargs)
    link = tgt.start()
    try:
        run = run_hil(doc, sc, link, fp, target, transport, realtime=realtime, progress=progress)
    finally:
        link.close()
        tgt.stop()
    metrics = score(run, sc.n_pitch, sc.n_yaw, doc["actuator"]["limit"])
    ref = None
    extra = {
        "scenario": sc.name,
        "controller": balance,
        "steering": steering,
        "target": target,
        "transport": transport,
        "mode": sc.mode,
        "timing": "realtime" if realtime else "lockstep",
        "wall_time_s": run.wall_time,
        "realtime_factor": sc.duration / run.wall_time if run.wall_time > 0 else None,
        "link_counters": run.link,
    }
    if compare and sc.mode == "ideal" and not realtime:
        ref = run_reference(doc, sc, law_of(doc, balance), law_of(doc, steering) if steering else None, balance, steering)
        ok = np.all(np.isfinite(run.x), axis=1) & np.all(np.isfinite(ref.x), axis=1)
        extra["versus_python_double"] = {
            "max_abs_psi_diff": float(np.max(np.abs(run.x[ok, 1] - ref.x[ok, 1]))),
            "max_abs_theta_diff": float(np.max(np.abs(run.x[ok, 0] - ref.x[ok, 0]))),
            "max_abs_phi_diff": float(np.max(np.abs(run.x[ok, 4] - ref.x[ok, 4]))),
        }
    paths = write_run(work, run, metrics, extra) if out_dir is not None else []
    return Session(run, {**metrics, **extra}, ref, paths)
