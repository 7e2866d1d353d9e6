"""Batches of HIL runs on the available cores: the paper's results section
(:func:`reproduction_plan`, :func:`run_batch`).  (Sweeps are batched differently:
:mod:`twsbr.hil.sweep`.)

A batch is a list of groups; a group is one controller pair rendered and built
once, then run on several scenarios.  Groups are independent, so they go to a
process pool.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twsbr import resources
from twsbr.codegen.build import avr_firmware, host_firmware
from twsbr.codegen.quantise import quantise
from twsbr.codegen.render import render
from twsbr.contract import SWITCHING_FUNCTIONS, Gains
from twsbr.errors import QuantisationError
from twsbr.plant.robot import Robot, replace_design
from twsbr.plant.scenario import Scenario, load_scenario

from .controllers import LinkController
from .metrics import score
from .session import firmware_run, reference_run
from .simavr import SimavrTarget
from .targets import HostTarget
CONDITIONS = ("exp1", "exp2", "exp3_H", "exp3_M")  # Table 3's rows: 1, 2, 3-H, 3-M
BALANCE = ("pp", "pp_d", "lqr", "dlqr", "lmi_smc", "lmi_smc_d", "lmi_hinf", "lmi_hinf_d")
# the steering law scored with each balance family (Table 3's IASA column)
STEERING_OF = {"pp": "steering_pp", "pp_d": "steering_pp", "lqr": "steering_lqr", "dlqr": "steering_lqr",
               "lmi_smc": "steering", "lmi_smc_d": "steering_d", "lmi_hinf": "steering_hinf", "lmi_hinf_d": "steering_hinf"}


@dataclass(frozen=True)
class Group:
    """One firmware build and the scenarios it runs."""

    label: str  # e.g. "lmi_smc" or "switching/tanh"
    gains: Gains
    balance: str
    steering: str | None
    scenarios: tuple[Scenario, ...]
    target: str = "host"
    force: bool = False


@dataclass(frozen=True)
class Result:
    label: str
    scenario: str
    balance: str
    steering: str | None
    metrics: dict
    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    s: np.ndarray
    ref: np.ndarray
    error: str | None = None
    via: str | None = None  # set when the run did not go through the group's target, and why


def _void(group: Group, sc: Scenario, why: str) -> Result:
    return Result(group.label, sc.name, group.balance, group.steering, {}, np.zeros(0), np.zeros((0, 6)),
                  np.zeros((0, 2)), np.zeros(0), np.zeros((0, 3)), why)


def _pair(group: Group):
    return group.gains.pair(group.balance, group.steering or "none", force=True)


def _run_python(group: Group, via: str | None = None) -> list[Result]:
    """The double-precision law in Python instead of the firmware (quick sweeps, and
    forced controllers whose gains no fixed-point firmware can carry)."""
    pair = _pair(group)
    return [_result(group, sc, reference_run(group.gains, sc, pair), via) for sc in group.scenarios]


def _result(group: Group, sc: Scenario, run, via: str | None = None) -> Result:
    m = score(run, sc.n_pitch, sc.n_yaw, group.gains.actuator.limit)
    m["fell"] = bool(np.nanmax(np.abs(run.x[:, 1])) > group.gains.safety.tip_over) or m["diverged"]
    m["realtime_factor"] = sc.duration / run.wall_time if run.wall_time else None
    return Result(group.label, sc.name, group.balance, group.steering, m, run.t, run.x, run.v, run.s, run.ref, via=via)


def run_group(group: Group) -> list[Result]:
    """Render and build the pair once, run every scenario (picklable: runs in a worker)."""
    if group.target == "python":
        return _run_python(group)
    gains, pair = group.gains, _pair(group)
    with tempfile.TemporaryDirectory(prefix="twsbr_batch_") as tmp:
        work = Path(tmp)
        try:
            fp = quantise(gains, pair)
        except QuantisationError as exc:  # no firmware can be made
            if group.force:  # shown anyway, as the paper's law in double precision, and marked so
                return _run_python(group, via=f"python double-precision law, no fixed-point firmware: {exc}")
            return [_void(group, sc, f"no firmware: {exc}") for sc in group.scenarios]
        gen = render(gains, fp, work / "firmware").dir
        if group.target == "simavr":
            image = avr_firmware(gen)
            make = lambda: SimavrTarget(gen, gains.T, image=image)  # noqa: E731
        else:
            exe = host_firmware(gen)
            make = lambda: HostTarget(gen, exe=exe)  # noqa: E731
        out = []
        for sc in group.scenarios:
            tgt = make()
            link = tgt.start()
            try:
                ctrl = LinkController(link, gains, fp, group.target, "serial", with_reference=sc.reference != "zero")
                run, err = firmware_run(gains, sc, ctrl), None
            except Exception as exc:  # a diverging forced controller can void a run: report, do not abort the batch
                run, err = None, f"{type(exc).__name__}: {exc}"
            finally:
                link.close()
                tgt.stop()
            out.append(_void(group, sc, err) if run is None else _result(group, sc, run))
        return out


def default_workers(target: str) -> int:
    """One run per core (lockstep runs do not care how busy the machine is: a host run is two
    processes, but only one of them computes at a time)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def run_batch(groups: list[Group], workers: int | None = None, progress: bool | None = None) -> list[Result]:
    """All groups on a process pool; a progress bar on a terminal."""
    workers = workers or (default_workers(groups[0].target) if groups else 1)
    total = sum(len(g.scenarios) for g in groups)
    bar = sys.stderr.isatty() if progress is None else progress
    results: list[Result] = []
    done = 0
    with ProcessPoolExecutor(max_workers=min(workers, len(groups))) as pool:
        futures = [pool.submit(run_group, g) for g in groups]
        for fut in as_completed(futures):
            results += fut.result()
            done = len(results)
            if bar:
                pct = int(100 * done / total)
                sys.stderr.write(f"\rruns [{'#' * (pct // 4):<25s}] {done}/{total}")
                sys.stderr.flush()
    if bar:
        sys.stderr.write("\n")
    return results


def _gains(robot: Robot, names=None) -> Gains:
    from twsbr.codegen.gains import gains_of
    from twsbr.codegen.pipeline import synthesize

    return gains_of(synthesize(robot, names))


def _scenario(name: str, duration: float | None) -> Scenario:
    sc = load_scenario(resources.scenario(name))
    return dataclasses.replace(sc, duration=duration) if duration else sc


def reproduction_plan(robot: Robot, target: str = "host", controllers=None, duration: float | None = None,
                      switching: bool = True) -> tuple[Gains, list[Group]]:
    """The groups of the paper's results section: every balance law on experiments 1, 2, 3-H
    and 3-M, each family's steering law on the tracking run, and the switching functions of Fig. 3."""
    gains = _gains(robot)
    controllers = tuple(controllers or BALANCE)
    conds = tuple(_scenario(c, duration) for c in CONDITIONS)
    groups = [Group(b, gains, b, "steering", conds, target, force=True) for b in controllers]
    steer = sorted({STEERING_OF[b] for b in controllers})
    track = (_scenario("steering", duration),)
    groups += [Group(f"steering/{s}", gains, "lmi_smc", s, track, target, force=True) for s in steer]
    if switching:
        for sw in SWITCHING_FUNCTIONS:
            if sw == gains.controller("lmi_smc").law.switching:
                continue  # already among the balance runs
            r = replace_design(robot, "lmi_smc", switching=sw)
            groups.append(Group(f"switching/{sw}", _gains(r, ["lmi_smc", "steering"]), "lmi_smc", "steering",
                                (conds[0],), target, force=True))
    return gains, groups
