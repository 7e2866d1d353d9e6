"""The HIL loop: the firmware in closed loop with the nonlinear plant.

Lockstep (deterministic): each exchange sends one sample (the state at t_k,
or the raw sensors in sensor mode) and waits for the firmware's answer; then
the plant advances by T with the commanded duties held.  Real-time (for a
board): the firmware steps on its own timer with the latest sample, the plant
advances T per firmware period; deadline misses and the latency from sample to
command are recorded: the harness answers each of the
firmware's commands (sent on its own timer tick) with the next sample at once,
so the firmware's clock sets the pace and a command computed from an older
sample counts as a deadline miss.

Commanded duties arrive in Q(duty_frac) PWM steps (the firmware's HAL dithers
the 8-bit PWM inside each period, so the plant sees that average voltage).

The harness quantises exactly as the firmware expects (the Q-formats come from
:func:`codegen.quantise.quantise` of the same controller pair) and applies the
commanded duty as ``duty / pwm_top * supply_voltage`` volts.
"""

from __future__ import annotations

import gc
import math
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from codegen.errors import TwsbrError
from codegen.laws import Law
from codegen.model import linear_model, make_derivative
from codegen.protocol import FAULTS
from codegen.quantise import FixedPoint
from codegen.robot import PLANT_FIELDS, Plant

from .plant import rk4_period
from .scenario import Scenario
from .sensors import SensorModel
from .sim import simulate
from .transport import Link, LinkError

ANSWER_TIMEOUT = 2.0  # s to wait for the firmware's answer in lockstep


@contextmanager
def _collector_paused():
    """No garbage-collector pause during the exchanges: one longer than 2 T would trip
    the firmware's link-loss failsafe (it counts real periods, also in lockstep)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


@dataclass(frozen=True)
class Run:
    """A closed-loop run.  Rows of v, duty, sigma, ... apply over [t_k, t_k+1)."""

    scenario: str
    balance: str
    steering: str | None
    target: str
    transport: str
    realtime: bool
    T: float
    t: np.ndarray  # (N+1,)
    x: np.ndarray  # (N+1, 6)
    v: np.ndarray  # (N, 2) applied wheel voltages
    duty: np.ndarray  # (N, 2) commanded duty in PWM steps (fractional: Q(duty_frac) from the firmware)
    s: np.ndarray  # (N,) balance sliding variable s (V s) from telemetry; 0 for linear laws
    ref: np.ndarray  # (N+1, 3)
    cycles: np.ndarray  # (N,) step duration reported by the firmware (CPU cycles; host: ns)
    faults: np.ndarray  # (N,) telemetry fault bits
    isr_cycles: np.ndarray  # (N,) longest ISR in the period (CPU cycles; host: 0)
    latency: np.ndarray | None  # (N,) s from sample to command (real-time mode), NaN when missed
    deadline_misses: int
    link: dict  # receive counters of the harness side
    wall_time: float  # s


def plant_from(doc: dict) -> Plant:
    return Plant(**{k: doc["plant"][k] for k in PLANT_FIELDS})


def changed_plant(plant: Plant, sc: Scenario) -> tuple[float, Plant] | None:
    """The scenario's plant change: (time, plant) or None."""
    if sc.change_at is None:
        return None
    values = {k: getattr(plant, k) * f for k, f in sc.change_scale.items()}
    values.update(sc.change_set)
    return sc.change_at, plant.with_changes(**values)


@lru_cache(maxsize=32)
def auto_substeps(plant: Plant, T: float) -> int:
    """RK4 steps per period so that h |lambda_max| <= 0.25 on the linearised plant."""
    m = linear_model(plant, T)
    lam = max(np.max(np.abs(np.linalg.eigvals(m.A1))), np.max(np.abs(np.linalg.eigvals(m.A2))))
    return max(1, int(math.ceil(T * lam / 0.25)))


def _q(fp: FixedPoint, name: str, v: float) -> int:
    return fp.signals[name].to_q(v)


def _sample(fp: FixedPoint, mode: str, x, sensors: SensorModel | None, xdot) -> list[tuple[str, dict]]:
    """The sample frames of state x; ``xdot`` is a callable (only sensor mode needs the accelerations)."""
    if mode == "ideal":
        return [
            ("state_a", {"theta": _q(fp, "theta", x[0]), "psi": _q(fp, "psi", x[1]), "dtheta": _q(fp, "dtheta", x[2])}),
            ("state_b", {"dpsi": _q(fp, "dpsi", x[3]), "phi": _q(fp, "phi", x[4]), "dphi": _q(fp, "dphi", x[5])}),
        ]
    r = sensors.read(x, xdot())
    return [
        ("raw_a", {"enc_l": r["enc_l"], "enc_r": r["enc_r"], "gyro_y": r["gyro_y"]}),
        ("raw_b", {"acc_x": r["acc_x"], "acc_z": r["acc_z"]}),
    ]


def _reference_msg(fp: FixedPoint, r) -> tuple[str, dict]:
    return ("reference", {"phi_r": _q(fp, "phi_r", r[0]), "dphi_r": _q(fp, "dphi_r", r[1]), "ddphi_r": _q(fp, "ddphi_r", r[2])})


class _Progress:
    """A progress bar on stderr for long runs (only when stderr is a terminal)."""

    def __init__(self, total: int, label: str, enabled: bool | None = None):
        self.total, self.label = total, label
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.last = -1

    def update(self, k: int) -> None:
        if not self.enabled:
            return
        pct = int(100 * k / max(1, self.total))
        if pct != self.last:
            self.last = pct
            bar = "#" * (pct // 4)
            sys.stderr.write(f"\r{self.label} [{bar:<25s}] {pct:3d}%")
            sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def run_hil(
    doc: dict,
    sc: Scenario,
    link: Link,
    fp: FixedPoint,
    target: str,
    transport: str,
    realtime: bool = False,
    progress: bool | None = None,
) -> Run:
    """Run a scenario against a firmware on ``link``.

    Raises
    ------
    LinkError
        If the firmware stops answering (lockstep) or answers out of step.
    """
    T = sc.T or doc["T"]
    if abs(T - doc["T"]) > 1e-12:
        raise TwsbrError(f"scenario {sc.name}: T = {T} but the firmware was built for T = {doc['T']}")
    plant = plant_from(doc)
    change = changed_plant(plant, sc)
    substeps = sc.substeps or auto_substeps(plant, T)
    act = doc["actuator"]
    volts_per_step = act["supply_voltage"] / act["pwm_top"]
    duty_unit = 2.0**-fp.duty_frac  # commands arrive in Q(duty_frac) PWM steps
    steps = int(round(sc.duration / T))
    sensors = SensorModel(plant, doc["sensors"], sc.noise_gyro, sc.noise_acc, sc.noise_seed) if sc.mode == "sensor" else None
    f_plant = make_derivative(plant)
    sigma_scale = fp.balance.Delta / 2.0**fp.sigma_out_frac if fp.balance.sigma is not None else 0.0

    t = np.arange(steps + 1) * T
    X = np.empty((steps + 1, 6))
    V = np.zeros((steps, 2))
    D = np.zeros((steps, 2))
    S = np.zeros(steps)
    R = np.zeros((steps + 1, 3))
    C = np.zeros(steps, dtype=np.int64)
    F = np.zeros(steps, dtype=np.int64)
    I = np.zeros(steps, dtype=np.int64)
    lat = np.full(steps, np.nan) if realtime else None
    x = tuple(float(v) for v in sc.x0)
    X[0] = x
    v = (0.0, 0.0)
    bar = _Progress(steps, f"{sc.name} {fp.balance_name}", progress if sc.duration >= 5 else False)

    def xdot_of(xs, vs, tt):
        return f_plant(xs, vs[0], vs[1], *sc.disturbance(tt))

    # hello: mode, one sample (the firmware needs a fresh one to arm), arm
    mode = 1 if realtime else 0
    r0 = sc.ref(0.0)
    link.send([("mode", {"mode": mode}), _reference_msg(fp, r0)] + _sample(fp, sc.mode, x, sensors, lambda: xdot_of(x, v, 0.0)))
    if not realtime and len(link.receive(2, ANSWER_TIMEOUT)) < 2:
        raise LinkError(f"the firmware on {target} did not answer its first sample")
    link.send([("arm", {"arm": 1})])
    misses = 0
    t_wall = time.perf_counter()
    sent_at: dict[int, float] = {}
    end_period = getattr(link, "end_period", None)  # emulated targets: lockstep in emulated time
    cycle0 = link.cycle() if end_period else 0
    with _collector_paused():
        for k in range(steps):
            tk = k * T
            r = sc.ref(tk)
            R[k] = r
            msgs = ([_reference_msg(fp, r)] if sc.reference != "zero" else []) + _sample(
                fp, sc.mode, x, sensors, lambda: xdot_of(x, v, tk)
            )
            if realtime:
                # the firmware's timer sets the pace: each command (sent on its tick) is answered
                # at once with the next sample; a command for an older sample is a deadline miss
                seqs = link.send(msgs)
                sent_at[seqs[-1]] = time.perf_counter()
                cmd = tel = None
                while cmd is None:
                    got = link.receive(1, 2 * T + 0.05)
                    if not got:
                        raise LinkError(f"step {k}: no command from the firmware for {2 * T + 0.05:.3f} s")
                    f = got[0]
                    if f.name == "command":
                        cmd = f
                tel = (link.receive(1, T) or [None])[0]
                if cmd["ack"] == seqs[-1]:
                    lat[k] = time.perf_counter() - sent_at[seqs[-1]]
                else:
                    misses += 1
            else:
                seqs = link.send(msgs)
                got = link.receive(2, ANSWER_TIMEOUT)
                names = [f.name for f in got]
                if names != ["command", "telemetry"]:
                    raise LinkError(f"step {k}: expected command + telemetry from the firmware, got {names or 'nothing'}")
                cmd, tel = got
                if tel["faults"] & FAULTS["link_loss"]:
                    raise LinkError(f"step {k}: the firmware's link-loss failsafe fired (the harness stalled for more "
                                    f"than {doc['safety']['link_timeout']} periods of real time); the run is void")
                if cmd["ack"] != seqs[-1]:
                    raise LinkError(f"step {k}: the firmware answered sample {cmd['ack']}, expected {seqs[-1]}")
                if end_period is not None:
                    end_period(k, cycle0)
            if cmd is not None:
                D[k] = (cmd["duty_l"] * duty_unit, cmd["duty_r"] * duty_unit)
                C[k] = cmd["cycles"]
            elif k:
                D[k] = D[k - 1]
            if tel is not None:
                S[k] = tel["sigma"] * sigma_scale
                F[k] = tel["faults"]
                I[k] = tel["isr_cycles"]
            v = (D[k, 0] * volts_per_step, D[k, 1] * volts_per_step)
            V[k] = v
            p = plant if change is None or tk < change[0] else change[1]
            x = rk4_period(p, x, v[0], v[1], tk, T, substeps, sc.disturbance)
            X[k + 1] = x
            bar.update(k + 1)
            if not all(math.isfinite(c) for c in x) or abs(x[1]) > 100:
                X[k + 1 :] = np.nan
                break
    R[steps] = sc.ref(steps * T)
    bar.done()
    wall = time.perf_counter() - t_wall
    return Run(
        sc.name, fp.balance_name, fp.steering_name, target, transport, realtime, T, t, X, V, D, S, R, C, F, I, lat, misses,
        link.counters.as_dict(), wall,
    )


def run_reference(doc: dict, sc: Scenario, balance: Law, steering: Law | None, name: str, steering_name: str | None) -> Run:
    """The same scenario with the double-precision law in Python (no firmware, ideal state)."""
    T = sc.T or doc["T"]
    plant = plant_from(doc)
    traj = simulate(
        plant, balance, steering, sc.x0, sc.duration, T, sc.substeps or auto_substeps(plant, T), doc["actuator"]["limit"],
        reference=sc.ref, disturbance=sc.disturbance, plant_change=changed_plant(plant, sc),
    )
    n = len(traj.v)
    act = doc["actuator"]
    duty = traj.v / act["supply_voltage"] * act["pwm_top"]
    return Run(
        sc.name, name, steering_name, "python", "none", False, T, traj.t, traj.x, traj.v, duty, traj.s, traj.ref,
        np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64), None, 0, {}, 0.0,
    )
