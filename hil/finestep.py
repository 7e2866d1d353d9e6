"""The paper's setting: the double-precision laws at a fine step (<= 0.1 ms), compiled.

The paper simulated its laws in Simulink, quasi-continuously; our firmware runs them
every 10 ms.  To show what the 10 ms hold costs each law, a scenario is also run with the
double-precision law sampled every ``h`` (0.1 ms by default): the closed loop of
:func:`twsbr.plant.loop.run_loop` with :class:`~twsbr.plant.loop.LawController`, its
semantics unchanged (the law on the state at ``t_k``, its voltages held over ``[t_k,
t_k + h)``, RK4 on the nonlinear plant, disturbances at the stage times).

At 0.1 ms a 10-s run is 10^5 periods: 7 s in Python, a few tens of ms in C.  So the
loop runs in C, but nothing of the model is written twice: the plant's derivative
(:func:`twsbr.plant.model.make_derivative`), the RK4 step (:func:`twsbr.plant.loop.
rk4_period`), the laws (:func:`twsbr.plant.laws.balance_u1`, ``steering_u2``,
``sliding_variable``) and the wheel mix (``wheel_voltages``) are *traced*: called once with
symbolic numbers (:class:`Sym`) that record every floating-point operation, in Python's
order, as one C statement each.  The C computes exactly what Python computes (the same
IEEE operations in the same order, no contraction: ``-ffp-contract=off``), so a fine run
agrees with ``run_loop`` bit for bit (``tests/test_finestep.py``), and a change to the
model or a law reaches the kernel by itself.  Hand-written here are only the driver (the
period loop, the reference ``sin t``, the divergence rule of ``run_loop``) and the
recording.

Ideal-state runs only (the estimator is the firmware's business); the reference is
``zero`` or ``sine``.
"""

from __future__ import annotations

import ctypes
import math
import re
import tempfile
from functools import lru_cache
from pathlib import Path
from types import SimpleNamespace

import jinja2
import numpy as np

from twsbr import resources
from twsbr.contract import Actuator, Law, Plant
from twsbr.errors import TwsbrError
from twsbr.fsutil import write_atomic
from twsbr.plant import laws
from twsbr.plant.loop import PSI_DIVERGED, Run, rk4_period
from twsbr.plant.model import make_derivative
from twsbr.plant.scenario import Scenario

__all__ = ["FINE_STEP", "PLANT_KINDS", "FineStepError", "fine_run", "linear_derivative", "law_kind"]

FINE_STEP = 1e-4  # s: the paper's Simulink setting, as fine as the issue asks (<= 0.1 ms)
PLANT_KINDS = ("derived", "printed", "linear")  # the nonlinear plant (yaw of Eq. 31 or of the printed Eq. 39), or a linear one
SWITCH_KINDS = ("linear", "sat", "sgn", "tanh", "cont")  # a law's form in the kernel: linear, or its switching function
REFERENCES = ("zero", "sine")
N_LINEAR = 32  # parameters of a linear plant: A1 (4x4), B1 (4x2), A2 (2x2), B2 (2x2), row-major


class FineStepError(TwsbrError):
    """A fine-step run cannot be made (a scenario or law the kernel does not take, a build failure)."""


# --------------------------------------------------------------------------
# The tracer
# --------------------------------------------------------------------------
def _lit(v) -> str:
    f = float(v)
    if not math.isfinite(f):
        raise FineStepError(f"cannot trace the constant {f!r} into C")
    return repr(f) if f >= 0 else f"({f!r})"


class _Tape:
    """The operations of one traced function: plant-constant lines (hoisted out of the
    period loop, evaluated once per run) and state lines, each ``name = expression``."""

    def __init__(self):
        self.static: list[tuple[str, str]] = []
        self.dynamic: list[tuple[str, str]] = []

    def put(self, expr: str, static: bool) -> "Sym":
        if static:
            name = f"k[{len(self.static)}]"
            self.static.append((name, expr))
        else:
            name = f"t{len(self.dynamic)}"
            self.dynamic.append((name, expr))
        return Sym(self, name, static)


class Sym:
    """A traced double: arithmetic on it records a C statement instead of computing.

    ``static`` marks a value that depends on the plant's parameters only.  Supports what
    the model, the RK4 step and the laws use: + - * / ** with numbers or other symbols,
    unary minus, :func:`math`-like ``sin``/``cos`` (:data:`XP`), numpy's ``sign``,
    ``tanh`` and ``absolute`` ufuncs and ``np.clip``.  A comparison (a branch on a traced
    value) cannot be traced and raises :class:`FineStepError`.
    """

    __slots__ = ("tape", "name", "static")

    def __init__(self, tape: _Tape, name: str, static: bool):
        self.tape, self.name, self.static = tape, name, static

    def _bin(self, other, op: str, swap: bool = False):
        if isinstance(other, Sym):
            o, st = other.name, self.static and other.static
        elif isinstance(other, (int, float, np.floating, np.integer)):
            o, st = _lit(other), self.static
            if op == "*" and float(other) == 1.0 or op == "/" and not swap and float(other) == 1.0:
                return self  # exact in IEEE arithmetic
            if op == "+" and float(other) == 0.0 and isinstance(other, (int, np.integer)):
                return self  # sum()'s integer start: 0 + x is x
        else:
            return NotImplemented
        a, b = (o, self.name) if swap else (self.name, o)
        return self.tape.put(f"{a} {op} {b}", st)

    def __add__(self, o):
        return self._bin(o, "+")

    def __radd__(self, o):
        return self._bin(o, "+", True)

    def __sub__(self, o):
        return self._bin(o, "-")

    def __rsub__(self, o):
        return self._bin(o, "-", True)

    def __mul__(self, o):
        return self._bin(o, "*")

    def __rmul__(self, o):
        return self._bin(o, "*", True)

    def __truediv__(self, o):
        return self._bin(o, "/")

    def __rtruediv__(self, o):
        return self._bin(o, "/", True)

    def __pow__(self, o):
        if isinstance(o, Sym) or not isinstance(o, (int, float)):
            return NotImplemented
        return self.tape.put(f"pow({self.name}, {_lit(o)})", self.static)  # what CPython's float ** calls

    def __neg__(self):
        return self.tape.put(f"-{self.name}", self.static)

    def _branch(self, *_):
        raise FineStepError("the traced function branches on a traced value; the fine-step kernel cannot follow it")

    __lt__ = __le__ = __gt__ = __ge__ = __bool__ = _branch

    def _call(self, c_function: str):
        return self.tape.put(f"{c_function}({self.name})", self.static)

    def clip(self, lo, hi, out=None, **_):
        """``np.clip`` (numpy calls the method): NaN passes, as numpy's does."""
        lo_, hi_ = _name(lo), _name(hi)
        return self.tape.put(f"({self.name} < {lo_} ? {lo_} : ({self.name} > {hi_} ? {hi_} : {self.name}))", self.static)

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        if method != "__call__" or len(inputs) != 1 or kwargs:
            return NotImplemented
        if ufunc is np.sign:  # 0 at 0, NaN passes
            n = self.name
            return self.tape.put(f"({n} > 0.0 ? 1.0 : ({n} < 0.0 ? -1.0 : {n}))", self.static)
        c = {np.tanh: "tanh", np.absolute: "fabs", np.sin: "sin", np.cos: "cos"}.get(ufunc)
        return self._call(c) if c else NotImplemented


# ``xp`` of make_derivative: math's sin and cos on symbols (C's sin and cos are math's: libm)
XP = SimpleNamespace(sin=lambda v: v._call("sin") if isinstance(v, Sym) else math.sin(v),
                     cos=lambda v: v._call("cos") if isinstance(v, Sym) else math.cos(v))


def _inputs(tape: _Tape, array: str, n: int, static: bool = False) -> list[Sym]:
    return [Sym(tape, f"{array}[{i}]", static) for i in range(n)]


def _name(v) -> str:
    return v.name if isinstance(v, Sym) else _lit(v)


_TEMP = re.compile(r"\bt\d+\b")


def _live(lines: list[tuple[str, str]], outputs) -> list[tuple[str, str]]:
    """The lines an output depends on, in order (what Python computed and dropped goes)."""
    need = {n for o in outputs for n in _TEMP.findall(o)}
    kept = []
    for name, expr in reversed(lines):
        if name in need:
            kept.append((name, expr))
            need.update(_TEMP.findall(expr))
    return kept[::-1]


# --------------------------------------------------------------------------
# What is traced
# --------------------------------------------------------------------------
def linear_derivative(A1, B1, A2, B2):
    """A linear plant with the signature of :func:`~twsbr.plant.model.make_derivative`'s
    ``f(x, v_l, v_r, f_u1=0, d_phi=0)``: ``dx1 = A1 x1 + B1 [v_l + f_u1/2, v_r + f_u1/2]``,
    ``dx2 = A2 x2 + B2 [v_l, v_r] + [0, d_phi]`` (the matched disturbances enter as in
    the nonlinear plant).  The matrices are nested sequences of numbers (or symbols)."""
    A1, B1, A2, B2 = ([list(r) for r in M] for M in (A1, B1, A2, B2))

    def f(x, v_l, v_r, f_u1=0.0, d_phi=0.0):
        vl, vr = v_l + 0.5 * f_u1, v_r + 0.5 * f_u1
        x1 = x[:4]
        d1 = [A1[i][0] * x1[0] + A1[i][1] * x1[1] + A1[i][2] * x1[2] + A1[i][3] * x1[3] + B1[i][0] * vl + B1[i][1] * vr
              for i in range(4)]
        d2 = [A2[i][0] * x[4] + A2[i][1] * x[5] + B2[i][0] * v_l + B2[i][1] * v_r for i in range(2)]
        return (d1[0], d1[1], d1[2], d1[3], d2[0], d2[1] + d_phi)

    return f


def linear_parameters(A1, B1, A2, B2) -> list[float]:
    """The :data:`N_LINEAR` numbers of a linear plant, in the kernel's order."""
    out = [float(v) for M in (A1, B1, A2, B2) for v in np.ravel(np.asarray(M, dtype=float))]
    if len(out) != N_LINEAR:
        raise FineStepError(f"a linear plant has {N_LINEAR} numbers (A1 4x4, B1 4x2, A2 2x2, B2 2x2); found {len(out)}")
    return out


PLANT_FIELDS = tuple(Plant.__dataclass_fields__)
# beyond Table 1: the paper's plant has none of them (its friction, a given centre of mass or inertia),
# and the kernel is the paper's setting; they enter it as the zeros they are there
PAPER_ZEROS = ("fc", "fs", "com_height", "pitch_inertia")


def _symbolic_plant(tape: _Tape) -> Plant:
    """A Plant whose fields are the kernel's parameters ``p[i]`` (its properties then trace too),
    but for :data:`PAPER_ZEROS`, which are 0."""
    p = object.__new__(Plant)
    for i, name in enumerate(PLANT_FIELDS):
        object.__setattr__(p, name, 0.0 if name in PAPER_ZEROS else Sym(tape, f"p[{i}]", True))
    return p


def _derivative(kind: str, tape: _Tape):
    if kind == "linear":
        ps = _inputs(tape, "p", N_LINEAR, static=True)
        return linear_derivative([ps[0:4], ps[4:8], ps[8:12], ps[12:16]], [ps[16:18], ps[18:20], ps[20:22], ps[22:24]],
                                 [ps[24:26], ps[26:28]], [ps[28:30], ps[30:32]])
    return make_derivative(_symbolic_plant(tape), XP, kind)


def _trace_plant(kind: str) -> dict:
    """One RK4 substep of the plant of ``kind``, traced from rk4_period (substeps = 1,
    the driver repeats it) with the scenario's two sine disturbances ``d = [A_b, w_b, A_y, w_y]``."""
    tape = _Tape()
    f = _derivative(kind, tape)
    x = _inputs(tape, "x", 6)
    v_l, v_r, t, h = (Sym(tape, n, False) for n in ("vl", "vr", "t", "h"))
    d = _inputs(tape, "d", 4)

    def disturbance(ts):  # Scenario.disturbance: A sin(omega t), balance then yaw
        return d[0] * XP.sin(d[1] * ts), d[2] * XP.sin(d[3] * ts)

    out = [_name(v) for v in rk4_period(f, tuple(x), v_l, v_r, t, h, 1, disturbance)]
    return {"kind": kind, "static": tape.static, "dynamic": _live(tape.dynamic, out), "out": out,
            "n_static": max(1, len(tape.static))}


def law_kind(law: Law | None) -> str | None:
    """The kernel's form of a law: ``linear`` or its switching function (None: no law)."""
    if law is None:
        return None
    return "linear" if law.is_linear else law.switching


def _symbolic_law(tape: _Tape, subsystem: str, kind: str):
    n = 4 if subsystem == "balance" else 2
    q = _inputs(tape, "q", 2 * n + 2 + (3 if subsystem == "steering" else 0))
    return SimpleNamespace(subsystem=subsystem, K=tuple(q[:n]), c=tuple(q[n:2 * n]), kappa=q[2 * n], Delta=q[2 * n + 1],
                           ff=tuple(q[2 * n + 2:]), switching="sat" if kind == "linear" else kind,
                           is_linear=kind == "linear")


def law_parameters(law: Law) -> list[float]:
    """The numbers ``q`` of a law, in the kernel's order: K, c, kappa, Delta (then ff)."""
    return [*map(float, law.K), *map(float, law.c), float(law.kappa), float(law.Delta), *map(float, law.ff)]


def _trace_balance(kind: str) -> dict:
    tape = _Tape()
    law = _symbolic_law(tape, "balance", kind)
    x = tuple(_inputs(tape, "x", 4))
    s = 0.0 if law.is_linear else laws.sliding_variable(law, x)  # LawController's record
    u1 = laws.balance_u1(law, x)
    return {"kind": kind, "dynamic": _live(tape.dynamic, [_name(u1), _name(s)]), "u": _name(u1), "s": _name(s)}


def _trace_steering(kind: str) -> dict:
    tape = _Tape()
    law = _symbolic_law(tape, "steering", kind)
    x = _inputs(tape, "x", 6)
    r = tuple(_inputs(tape, "r", 3))
    u2 = laws.steering_u2(law, x[4], x[5], r)
    return {"kind": kind, "dynamic": _live(tape.dynamic, [_name(u2)]), "u": _name(u2)}


def _trace_mix() -> dict:
    tape = _Tape()
    u1, u2, limit = (Sym(tape, n, False) for n in ("u1", "u2", "limit"))
    out = [_name(v) for v in laws.wheel_voltages(u1, u2, limit)]
    return {"dynamic": _live(tape.dynamic, out), "out": out}


@lru_cache(maxsize=1)
def kernel_source() -> str:
    """The kernel's C, rendered from templates/fine/twsbr_fine.c.j2 with every traced function."""
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(resources.templates() / "fine")),
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True)
    plants = [_trace_plant(k) for k in PLANT_KINDS]
    return env.get_template("twsbr_fine.c.j2").render(
        plants=plants, n_static=max(p["n_static"] for p in plants), n_plant=len(PLANT_FIELDS), n_linear=N_LINEAR,
        balance=[_trace_balance(k) for k in SWITCH_KINDS], steering=[_trace_steering(k) for k in SWITCH_KINDS],
        mix=_trace_mix(), psi_diverged=_lit(PSI_DIVERGED))


# --------------------------------------------------------------------------
# Build and run
# --------------------------------------------------------------------------
_D = ctypes.POINTER(ctypes.c_double)


@lru_cache(maxsize=1)
def _library():
    from twsbr.codegen.build import fine_library

    with tempfile.TemporaryDirectory(prefix="twsbr_fine_") as tmp:
        write_atomic(Path(tmp) / "twsbr_fine.c", kernel_source())
        path = fine_library(Path(tmp))
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as exc:
        raise FineStepError(f"cannot load the fine-step kernel {path}: {exc}") from None
    lib.twsbr_fine_run.restype = ctypes.c_long
    lib.twsbr_fine_run.argtypes = [ctypes.c_int, _D, _D, ctypes.c_double, ctypes.c_int, _D, ctypes.c_int, _D, ctypes.c_int, _D,
                                   ctypes.c_double, ctypes.c_double, ctypes.c_int, ctypes.c_long, _D, _D, _D, _D, _D, _D]
    return lib


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_D)


def fine_run(plant: Plant, scenario: Scenario, balance: Law, steering: Law | None, actuator: Actuator, h: float = FINE_STEP,
             substeps: int = 1, linear=None, names: tuple[str, str | None] = ("", None)) -> Run:
    """``scenario`` with the double-precision laws sampled every ``h``: the run
    ``run_loop(plant, scenario, LawController(balance, steering, actuator), h, substeps)``
    would make, computed in C.

    Parameters
    ----------
    plant : Plant
        The nominal plant; the scenario's ``[plant_change]`` applies from its time on.
    scenario : Scenario
        Ideal-state mode, reference ``zero`` or ``sine``.
    balance, steering : Law
        The laws (steering may be None: ``u2 = 0``).
    actuator : Actuator
        Its voltage limit clamps each wheel.
    h : float
        The law's period, s (the RK4 step is ``h / substeps``).
    linear : tuple of 4 matrices, optional
        ``(A1, B1, A2, B2)``: run on this linear plant instead of the nonlinear one
        (:func:`linear_derivative`; ``plant`` and ``[plant_change]`` are then unused).

    Raises
    ------
    FineStepError
        For a sensor-mode scenario, another reference, a balance law in the steering slot
        (or the reverse), a scenario shorter than ``h``, or a kernel that cannot be built.
    """
    if scenario.mode != "ideal":
        raise FineStepError(f"scenario {scenario.name}: mode {scenario.mode!r}; the fine-step setting runs the ideal state only")
    if scenario.reference not in REFERENCES:
        raise FineStepError(f"scenario {scenario.name}: reference {scenario.reference!r}; expected one of {', '.join(REFERENCES)}")
    if balance.subsystem != "balance" or (steering is not None and steering.subsystem != "steering"):
        raise FineStepError("fine_run takes a balance law and a steering law (or None), in that order")
    if not (h > 0 and substeps >= 1):
        raise FineStepError(f"h = {h}, substeps = {substeps}: expected h > 0 and substeps >= 1")
    steps = int(round(scenario.duration / h))
    if steps < 1:
        raise FineStepError(f"duration = {scenario.duration} s: expected at least one period h = {h} s")
    if linear is not None:
        kind, p_nom, p_chg, t_change = 2, linear_parameters(*linear), None, 0.0
    else:
        kind = PLANT_KINDS.index(scenario.steering_plant)
        given = [n for n in PAPER_ZEROS if getattr(plant, n)]
        if given:
            raise FineStepError(f"the paper's setting runs the paper's plant: this one gives {', '.join(given)} "
                                "(the fine-step kernel holds them at 0)")
        if scenario.effects or scenario.missed or scenario.jitter:
            raise FineStepError(f"scenario {scenario.name}: the paper's setting has no [effects] or [timing]")
        p_nom = [float(getattr(plant, n)) for n in PLANT_FIELDS]
        change = scenario.changed_plant(plant)
        p_chg = [float(getattr(change[1], n)) for n in PLANT_FIELDS] if change else None
        t_change = change[0] if change else 0.0
    qb = np.array(law_parameters(balance))
    qs = np.array(law_parameters(steering)) if steering is not None else np.zeros(1)
    sk = -1 if steering is None else SWITCH_KINDS.index(law_kind(steering))
    dist = np.array([scenario.balance_disturbance.amplitude, scenario.balance_disturbance.omega,
                     scenario.yaw_disturbance.amplitude, scenario.yaw_disturbance.omega], dtype=float) \
        if scenario.disturbed else np.zeros(4)
    pn = np.array(p_nom, dtype=float)
    pc = np.array(p_chg, dtype=float) if p_chg is not None else None
    x0 = np.array(scenario.x0, dtype=float)
    X, R = np.empty((steps + 1, 6)), np.empty((steps + 1, 3))
    V, VC, S = np.empty((steps, 2)), np.empty((steps, 2)), np.empty(steps)
    last = _library().twsbr_fine_run(kind, _ptr(pn), _ptr(pc) if pc is not None else None, t_change,
                                     SWITCH_KINDS.index(law_kind(balance)), _ptr(qb), sk, _ptr(qs), REFERENCES.index(scenario.reference),
                                     _ptr(dist), float(actuator.limit), float(h), substeps, steps, _ptr(x0), _ptr(X), _ptr(V),
                                     _ptr(VC), _ptr(S), _ptr(R))
    last = None if last < 0 else int(last)
    if last is not None:  # as run_loop records a divergence: nothing after the period it happened in
        X[last + 1:], R[last + 1:], V[last + 1:], VC[last + 1:], S[last + 1:] = np.nan, np.nan, np.nan, np.nan, np.nan
    per_volt = actuator.pwm_top / actuator.supply_voltage
    zeros = np.zeros(steps, dtype=np.int64)
    return Run(scenario.name, names[0], names[1], "fine", "none", False, h, np.arange(steps + 1) * h, X, V, VC, V * per_volt,
               S, R, zeros, zeros, zeros, zeros, None, 0, {}, 0.0, last)
