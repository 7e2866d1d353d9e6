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
from .protocol import Frame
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


class _Sampler:
    """The frames the harness sends, quantised exactly as :meth:`codegen.quantise.QSignal.to_q`
    (round to nearest, clamp to the envelope) with the scales and limits looked up once."""

    STATE = ("theta", "psi", "dtheta", "dpsi", "phi", "dphi")
    REFERENCE = ("phi_r", "dphi_r", "ddphi_r")

    def __init__(self, fp: FixedPoint, mode: str, sensors: SensorModel | None):
        self.mode, self.sensors = mode, sensors
        scale = {n: (float(2 ** fp.signals[n].frac), fp.signals[n].limit_q) for n in self.STATE + self.REFERENCE}
        self._state = [scale[n] for n in self.STATE]
        self._ref = [scale[n] for n in self.REFERENCE]

    @staticmethod
    def _q(value: float, scale: float, limit: int) -> int:
        q = math.floor(value * scale + 0.5)
        return -limit if q < -limit else limit if q > limit else q

    def sample(self, x, xdot) -> list[tuple[str, dict]]:
        """The sample frames of state x; ``xdot`` is a callable (only sensor mode needs the accelerations)."""
        if self.mode == "ideal":
            q = self._q
            (s0, l0), (s1, l1), (s2, l2), (s3, l3), (s4, l4), (s5, l5) = self._state
            return [
                ("state_a", {"theta": q(x[0], s0, l0), "psi": q(x[1], s1, l1), "dtheta": q(x[2], s2, l2)}),
                ("state_b", {"dpsi": q(x[3], s3, l3), "phi": q(x[4], s4, l4), "dphi": q(x[5], s5, l5)}),
            ]
        r = self.sensors.read(x, xdot())
        return [
            ("raw_a", {"enc_l": r["enc_l"], "enc_r": r["enc_r"], "gyro_y": r["gyro_y"]}),
            ("raw_b", {"acc_x": r["acc_x"], "acc_z": r["acc_z"]}),
        ]

    def reference(self, r) -> tuple[str, dict]:
        q = self._q
        (s0, l0), (s1, l1), (s2, l2) = self._ref
        return ("reference", {"phi_r": q(r[0], s0, l0), "dphi_r": q(r[1], s1, l1), "ddphi_r": q(r[2], s2, l2)})


def _expect(link: Link, name: str, k: int) -> Frame:
    got = link.receive(1, ANSWER_TIMEOUT)
    if not got or got[0].name != name:
        raise LinkError(f"step {k}: expected {name} from the firmware, got {got[0].name if got else 'nothing'}")
    return got[0]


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

    # rows are kept in Python lists of floats while running (numpy scalars would make the
    # plant's arithmetic several times slower) and become arrays at the end
    X: list = [None] * (steps + 1)
    V: list = [(0.0, 0.0)] * steps
    D: list = [(0.0, 0.0)] * steps
    S, C, F, I = [0.0] * steps, [0] * steps, [0] * steps, [0] * steps
    R: list = [(0.0, 0.0, 0.0)] * (steps + 1)
    lat = np.full(steps, np.nan) if realtime else None
    x = tuple(float(v) for v in sc.x0)
    X[0] = x
    v = (0.0, 0.0)
    bar = _Progress(steps, f"{sc.name} {fp.balance_name}", progress if sc.duration >= 5 else False)

    def xdot_of(xs, vs, tt):
        return f_plant(xs, vs[0], vs[1], *sc.disturbance(tt))

    sampler = _Sampler(fp, sc.mode, sensors)
    with_reference = sc.reference != "zero"

    def frames(k: int, x, v) -> list[tuple[str, dict]]:
        tk = k * T
        r = R[k] = sc.ref(tk)
        return ([sampler.reference(r)] if with_reference else []) + sampler.sample(x, lambda: xdot_of(x, v, tk))

    # hello: mode, one sample (the firmware needs a fresh one to arm), arm
    link.send([("mode", {"mode": 1 if realtime else 0}), sampler.reference(sc.ref(0.0))] + sampler.sample(x, lambda: xdot_of(x, v, 0.0)))
    if not realtime and len(link.receive(2, ANSWER_TIMEOUT)) < 2:
        raise LinkError(f"the firmware on {target} did not answer its first sample")
    link.send([("arm", {"arm": 1})])
    misses = 0
    t_wall = time.perf_counter()
    sent_at: dict[int, float] = {}
    end_period = getattr(link, "end_period", None)  # emulated targets: lockstep in emulated time
    cycle0 = link.cycle() if end_period else 0
    link_timeout = doc["safety"]["link_timeout"]

    def telemetry(k: int, tel: Frame) -> None:
        S[k] = tel["sigma"] * sigma_scale
        F[k] = tel["faults"]
        I[k] = tel["isr_cycles"]
        if not realtime and tel["faults"] & FAULTS["link_loss"]:
            raise LinkError(f"step {k}: the firmware's link-loss failsafe fired (the harness stalled for more "
                            f"than {link_timeout} periods of real time); the run is void")

    def advance(k: int, x, cmd: Frame):
        """Hold the commanded duty over period k and integrate the plant; None once it diverged."""
        D[k] = d = (cmd["duty_l"] * duty_unit, cmd["duty_r"] * duty_unit)
        C[k] = cmd["cycles"]
        V[k] = v = (d[0] * volts_per_step, d[1] * volts_per_step)
        tk = k * T
        p = plant if change is None or tk < change[0] else change[1]
        X[k + 1] = x = rk4_period(p, x, v[0], v[1], tk, T, substeps, sc.disturbance)
        bar.update(k + 1)
        if not all(math.isfinite(c) for c in x) or abs(x[1]) > 100:
            for j in range(k + 1, steps + 1):
                X[j] = (math.nan,) * 6
            return None, v
        return x, v

    with _collector_paused():
        if realtime:
            for k in range(steps):
                # the firmware's timer sets the pace: each command (sent on its tick) is answered
                # at once with the next sample; a command for an older sample is a deadline miss
                seqs = link.send(frames(k, x, v))
                sent_at[seqs[-1]] = time.perf_counter()
                cmd = None
                while cmd is None:
                    got = link.receive(1, 2 * T + 0.05)
                    if not got:
                        raise LinkError(f"step {k}: no command from the firmware for {2 * T + 0.05:.3f} s")
                    if got[0].name == "command":
                        cmd = got[0]
                tel = (link.receive(1, T) or [None])[0]
                if cmd["ack"] == seqs[-1]:
                    lat[k] = time.perf_counter() - sent_at[seqs[-1]]
                else:
                    misses += 1
                if tel is not None:
                    telemetry(k, tel)
                x, v = advance(k, x, cmd)
                if x is None:
                    break
        elif steps:
            # pipelined lockstep: the sample of step k goes out first, and the telemetry of
            # step k-1 is taken in while the firmware computes the command of step k
            seq = link.send(frames(0, x, v))[-1]
            for k in range(steps):
                if k:
                    telemetry(k - 1, _expect(link, "telemetry", k - 1))
                cmd = _expect(link, "command", k)
                if cmd["ack"] != seq:
                    # a link-loss report repeats the last ack: its telemetry says why
                    telemetry(k, _expect(link, "telemetry", k))
                    raise LinkError(f"step {k}: the firmware answered sample {cmd['ack']}, expected {seq}")
                if end_period is not None:
                    end_period(k, cycle0)
                x, v = advance(k, x, cmd)
                if x is None:
                    break
                if k + 1 < steps:
                    seq = link.send(frames(k + 1, x, v))[-1]
            telemetry(k, _expect(link, "telemetry", k))
    R[steps] = sc.ref(steps * T)
    bar.done()
    wall = time.perf_counter() - t_wall
    return Run(
        sc.name, fp.balance_name, fp.steering_name, target, transport, realtime, T, np.arange(steps + 1) * T,
        np.array(X, dtype=float).reshape(steps + 1, 6), np.array(V, dtype=float).reshape(steps, 2),
        np.array(D, dtype=float).reshape(steps, 2), np.array(S, dtype=float), np.array(R, dtype=float).reshape(steps + 1, 3),
        np.array(C, dtype=np.int64), np.array(F, dtype=np.int64), np.array(I, dtype=np.int64), lat, misses,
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
