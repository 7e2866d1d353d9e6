"""The estimator in fixed point: range analysis, integer constants, proven error bounds.

Stage ``quantise`` of the estimator (docs/sensors.md, docs/fixed-point.md).  The
firmware's estimator turns raw readings into the controller's int16 state every period.

Counters (both kinds): the encoders' per-period increments ``step = dl + dr`` and
``dstep = dr - dl`` (wrapping int16 differences, clamped to what the envelope's rates
allow in one period) accumulate into ``sum`` and ``dif`` (clamped to the envelope's
angles); ``theta_enc = sum pi / cpr``, ``phi_enc = dif 2 pi R / (W cpr)``.  Every
conversion ``y = round(x m / 2^s)`` has int16 ``x`` and ``m`` (:class:`Scale`).

Kalman filter (:class:`QFilter`), for ``z[k] = M z[k-1] + G v[k]``:

* each state ``z_i`` is an int32 ``X_i`` in ``Q(h_i + 16)``, so its rounded high half
  ``hi_i = round(X_i / 2^16)`` is an int16 in ``Q(h_i)``; ``h_i`` is the finest format
  that holds the state's proven bound (below);
* row ``i`` accumulates ``acc = sum_j c_ij X_j / 2^16 + sum_k g_ik v_k`` and updates
  ``X_i += round(acc / 2^a_i)``: the identity part of ``M`` is kept in the int32 state, only
  ``M - I`` multiplies, and it multiplies the whole int32 state as two int16 x int16
  products, ``c hi_j + round(sum c lo_j / 2^16)`` with ``X_j = hi_j 2^16 + lo_j``, because
  the filter's slow modes add up any rounding of the states (by up to ``sum_k |M^k|``,
  hundreds of times) and high halves alone would cost hundreds of output LSB;
* the inputs ``v`` are integers: ``(duty_l + duty_r) >> 1`` (the balance input the motors
  got over the last period, Q(duty_frac)), ``step``, ``gyro_y``, ``acc_x`` (raw LSB); the
  steering filter takes ``(duty_r - duty_l) >> 1`` and ``dstep``.

Range: no input of the int16 ranges above (and no start from any calibration) can take a
state past its bound: ``|z| <= sup_k |M^k| |z0| + sum_k |M^k G| v_max + e`` with the
realised (quantised) ``M`` and ``G``, so the filter needs no clamp inside and cannot
overflow.  Error: with ``w_i`` the roundings of row ``i`` per period (the low halves' sum,
1/2 LSB of the accumulator, and the update, 1/2 LSB of ``Q(h_i + 16)``), the C state
differs from the exact filter over the same constants by at most ``e = sum_k |M^k| w``;
the outputs (rounded to the law's Q-formats, clamped to the envelope) by
``e 2^f + 1/2`` LSB.  Both bounds are stated in ``twsbr_est.c`` and tested.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from twsbr.contract import Filter, Gains
from twsbr.errors import QuantisationError
from twsbr.plant.estimators import still_limits, wrap_delta
from twsbr.qformat import STATE, QSignal

PSI_EXTRA = 8  # complementary filter: psi is integrated with 8 more fractional bits than its output
STATE_GUARD = 16  # int32 state = int16 high half + 16 fractional bits
INT32_MAX = 2**31 - 1
SHIFT_MAX = 30  # twsbr_rshift_round_q31 takes 0 < n < 31
NEUMANN_TOL = 1e-13  # sums over |M^k| stop once every entry is below this


@dataclass(frozen=True)
class Scale:
    """``y = round(x * m / 2^s)`` for ``|x| <= x_max``."""

    name: str
    gain: float  # the real factor y/x in the formats' units
    m: int
    s: int
    x_max: int
    what: str

    @property
    def error(self) -> float:
        """Largest |y - x gain| over ``|x| <= x_max``, output LSB (rounding included)."""
        return self.x_max * abs(self.m / 2**self.s - self.gain) + 0.5


def _scale(name: str, gain: float, x_max: int, what: str) -> Scale:
    """The finest int16 multiplier of ``gain`` (relative error below 2^-14)."""
    if gain == 0 or not math.isfinite(gain):
        raise QuantisationError(f"estimator {name}: factor {gain!r} must be finite and non-zero")
    if x_max > 32768:
        raise QuantisationError(f"estimator {name}: inputs up to {x_max} do not fit int16; narrow the [envelope] or lower encoder_cpr")
    best = None
    for s in range(1, 31):
        m = int(math.floor(abs(gain) * 2**s + 0.5))
        if m > 32767:
            break
        if m >= 1:
            best = (m if gain > 0 else -m, s)
    if best is None or abs(best[0]) < 2**13 and best[1] < 30 and abs(gain) * 2**30 >= 2**13:
        raise QuantisationError(f"estimator {name}: factor {gain:g} has no precise int16 multiplier")
    if abs(best[0]) < 64:
        raise QuantisationError(f"estimator {name}: factor {gain:g} is too large for int16 fixed point")
    return Scale(name, gain, best[0], best[1], x_max, what)


@dataclass(frozen=True)
class Counters:
    """The encoder bookkeeping both kinds share."""

    sum_lim: int
    dif_lim: int
    step_lim: int
    dstep_lim: int
    theta: Scale  # sum -> theta, Q of the state
    phi: Scale  # dif -> phi


def counters(gains: Gains, signals: dict[str, QSignal]) -> Counters:
    sens, plant, T = gains.sensors, gains.plant, gains.T
    cpr = sens.encoder_cpr
    # counters are clamped to what maps onto the envelope (+1 tick so that the clamp of the output decides)
    sum_lim = int(math.ceil(signals["theta"].bound * cpr / math.pi)) + 1
    dif_lim = int(math.ceil(signals["phi"].bound * plant.W * cpr / (2 * math.pi * plant.R))) + 1
    step_lim = int(math.ceil(signals["dtheta"].bound * T * cpr / math.pi)) + 1
    dstep_lim = int(math.ceil(signals["dphi"].bound * T * plant.W * cpr / (2 * math.pi * plant.R))) + 1
    for name, lim in (("theta", sum_lim), ("phi", dif_lim), ("dtheta", step_lim), ("dphi", dstep_lim)):
        if lim > 32767:
            raise QuantisationError(f"estimator: the {name} envelope is {lim} encoder ticks, beyond int16; narrow the "
                                    f"[envelope] or lower encoder_cpr")
    return Counters(
        sum_lim, dif_lim, step_lim, dstep_lim,
        _scale("theta", math.pi / cpr * 2 ** signals["theta"].frac, sum_lim, "ticks_l + ticks_r -> theta"),
        _scale("phi", 2 * math.pi * plant.R / (plant.W * cpr) * 2 ** signals["phi"].frac, dif_lim, "ticks_r - ticks_l -> phi"),
    )


# --------------------------------------------------------------------------
# Kalman filter
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class QInput:
    name: str  # the C variable
    unit: float  # SI value of one LSB
    bound: int  # |v| <= bound
    what: str


@dataclass(frozen=True)
class QTerm:
    source: str  # "hi<j>" (state j: its high half, and its low half two accumulators finer) or an input's name
    q: int
    real: float  # the realised coefficient (SI): M_q - I entry or G_q entry
    group: int  # the accumulator, Q(shift + 8 group)


@dataclass(frozen=True)
class QRow:
    state: str
    shift: int  # X_i += round(acc / 2^shift) (a negative shift multiplies)
    terms: tuple[QTerm, ...]
    acc_bound: int  # |acc| over every input and state in range

    @property
    def groups(self) -> tuple[int, ...]:
        """The accumulators the row uses (a state term's low half is two finer)."""
        used = {t.group for t in self.terms} | {t.group + 2 for t in self.terms if t.source.startswith("hi")}
        return tuple(sorted(used))


@dataclass(frozen=True)
class QOutput:
    state: str  # the controller's signal it feeds
    index: int  # filter state
    shift: int  # Q(h + 16) -> the signal's Q
    error_lsb: float  # proven |C - exact| of the output, LSB of the signal (before its clamp)


@dataclass(frozen=True)
class QFilter:
    tag: str  # "bal" | "st"
    states: tuple[str, ...]
    hi_frac: tuple[int, ...]
    inputs: tuple[QInput, ...]
    rows: tuple[QRow, ...]
    M_q: tuple[tuple[float, ...], ...]  # the realised filter (SI)
    G_q: tuple[tuple[float, ...], ...]
    state_bound: tuple[float, ...]  # proven |z_i| (SI)
    error_bound: tuple[float, ...]  # proven |z_C - z_exact| (SI)
    outputs: tuple[QOutput, ...]
    spectral_radius: float  # of M_q
    start: tuple[Scale | None, ...] = ()  # per state: calibration mean -> its int32 start value (None: starts at 0)

    @property
    def macs(self) -> int:
        """int16 x int16 products per period (a state term takes two: its high and low halves)."""
        return sum(2 if t.source.startswith("hi") else 1 for r in self.rows for t in r.terms)

    def as_filter(self) -> Filter:
        """The realised filter in the contract's form (its exact-arithmetic reference)."""
        return Filter(self.states, tuple(i.name for i in self.inputs), self.M_q, self.G_q, (0.0,) * len(self.states),
                      self.spectral_radius)


def _neumann(M: np.ndarray, vec: np.ndarray | None = None, mat: np.ndarray | None = None, sup: bool = False) -> np.ndarray:
    """``sum_k |M^k mat| vec`` (or ``sup_k |M^k| vec`` with ``sup``) by iteration."""
    n = M.shape[0]
    P = np.eye(n)
    base = mat if mat is not None else np.eye(n)
    acc = np.zeros(n)
    for _ in range(2_000_000):
        term = np.abs(P @ base) @ vec
        acc = np.maximum(acc, term) if sup else acc + term
        P = M @ P
        if np.max(np.abs(P)) < NEUMANN_TOL:
            return acc
    raise QuantisationError(f"estimator: the filter's powers do not die out (spectral radius "
                            f"{np.max(np.abs(np.linalg.eigvals(M))):.6f})")


def _frac_holding(bound: float) -> int:
    """Finest Q(h) with round(bound 2^h) + 1 <= 32767 (the rounded high half fits int16)."""
    if not (bound > 0 and math.isfinite(bound)):
        raise QuantisationError(f"estimator: a state bound of {bound!r}")
    return int(math.floor(math.log2(32766 / bound)))


GROUPS = 4  # a row's accumulators: Q(a), Q(a + 8), Q(a + 16), Q(a + 24) of its update


def _row(i: int, name: str, Dm: np.ndarray, G: np.ndarray, h: list[int], inputs: tuple[QInput, ...]) -> QRow:
    """Integer constants of row ``i``.

    Every term goes into the finest of the row's accumulators ``Q(a + 8 g)`` its int16
    constant fits (so small terms keep their precision next to large ones); ``a`` is the
    largest for which every accumulator's sum fits int32.  A state term multiplies the
    whole int32 state: its high half in accumulator ``g``, its low half in ``g + 2``.
    """
    n = len(h)
    want = [(f"hi{j}", Dm[i, j] * 2.0 ** (h[i] + STATE_GUARD - h[j]), 32768) for j in range(n)]
    want += [(inp.name, G[i, k] * inp.unit * 2.0 ** (h[i] + STATE_GUARD), inp.bound) for k, inp in enumerate(inputs)]
    want = [t for t in want if t[1] != 0]
    if not want:
        return QRow(name, 0, (), 0)
    a = min(SHIFT_MAX, int(math.floor(math.log2(32767 / max(abs(w) for _, w, _ in want)))))
    while True:
        terms, sums = [], [0] * GROUPS
        for src, w, b in want:
            top = 1 if src.startswith("hi") else GROUPS - 1  # a state's low half needs accumulator g + 2
            g = max((g for g in range(top + 1) if abs(math.floor(w * 2.0 ** (a + 8 * g) + 0.5)) <= 32767), default=0)
            q = int(math.floor(w * 2.0 ** (a + 8 * g) + 0.5))
            if q == 0:
                continue
            terms.append((src, q, g))
            sums[g] += abs(q) * b
            if src.startswith("hi"):
                sums[g + 2] += abs(q) * 32768
        used = [g for g in range(GROUPS) if sums[g]]
        total = sum(sums[g] / 2.0 ** (8 * g) + (1 if g else 0) for g in used) + (2 ** (a - 1) if a > 0 else 0)
        if all(v + 2 ** 23 <= INT32_MAX for v in sums) and total <= INT32_MAX:
            break
        a -= 1
    out = []
    names = [inp.name for inp in inputs]
    for src, q, g in terms:
        scale = 2.0 ** -(a + 8 * g)
        if src.startswith("hi"):
            j = int(src[2:])
            real = q * scale * 2.0 ** (h[j] - h[i] - STATE_GUARD)
        else:
            real = q * scale / (2.0 ** (h[i] + STATE_GUARD) * inputs[names.index(src)].unit)
        out.append(QTerm(src, q, real, g))
    return QRow(name, a, tuple(out), int(math.ceil(total)))


def _realised(rows: list[QRow], n: int, inputs: tuple[QInput, ...]) -> tuple[np.ndarray, np.ndarray]:
    M = np.eye(n)
    G = np.zeros((n, len(inputs)))
    names = [inp.name for inp in inputs]
    for i, row in enumerate(rows):
        for t in row.terms:
            if t.source.startswith("hi"):
                M[i, int(t.source[2:])] += t.real
            else:
                G[i, names.index(t.source)] = t.real
    return M, G


def quantise_filter(tag: str, f: Filter, inputs: tuple[QInput, ...], z0_bound: np.ndarray,
                    outputs: dict[int, QSignal]) -> QFilter:
    """Formats and constants of one filter, iterated until the bounds hold with the realised constants.

    Raises
    ------
    QuantisationError
        If the realised filter is not stable, or a state's bound leaves no int16 format.
    """
    M, G = np.array(f.M), np.array(f.G)
    n = M.shape[0]
    vmax = np.array([inp.bound * inp.unit for inp in inputs])  # SI
    bound = _neumann(M, vmax, G) + _neumann(M, z0_bound, sup=True)
    # finer than the output needs buys nothing (the arithmetic is exact to 2^-16 of it anyway)
    cap = [outputs[i].frac + SHIFT_MAX - STATE_GUARD if i in outputs else SHIFT_MAX - STATE_GUARD for i in range(n)]
    h = [min(c, _frac_holding(b)) for c, b in zip(cap, bound)]
    for _ in range(32):
        rows = [_row(i, f.states[i], M - np.eye(n), G, h, inputs) for i in range(n)]
        Mq, Gq = _realised(rows, n, inputs)
        rho = float(np.max(np.abs(np.linalg.eigvals(Mq))))
        if rho >= 1:
            raise QuantisationError(f"estimator {tag}: the quantised filter has spectral radius {rho:.6f} >= 1")
        # per period: each finer accumulator rounded once (1/2 LSB of Q(a)), then the update (1/2 LSB)
        w = np.array([(sum(1 for g in r.groups if g) * 2.0 ** (-r.shift - 1) + (0.5 if r.shift > 0 else 0.0))
                      * 2.0 ** -(h[i] + STATE_GUARD) for i, r in enumerate(rows)])
        err = _neumann(Mq, w)
        bound = _neumann(Mq, vmax, Gq) + _neumann(Mq, z0_bound, sup=True) + err
        new = [min(hh, _frac_holding(b)) for hh, b in zip(h, bound)]
        if new == h:
            break
        h = new
    else:  # pragma: no cover - the formats only ever get coarser
        raise QuantisationError(f"estimator {tag}: the state formats do not settle")
    outs = []
    for i, sig in outputs.items():
        shift = h[i] + STATE_GUARD - sig.frac
        if not 0 < shift <= SHIFT_MAX:
            raise QuantisationError(f"estimator {tag}: state {f.states[i]} in Q{h[i] + STATE_GUARD} cannot feed "
                                    f"{sig.name} in Q{sig.frac}")
        outs.append(QOutput(sig.name, i, shift, float(err[i] * 2.0**sig.frac + 0.5)))
    return QFilter(tag, f.states, tuple(h), inputs, tuple(rows), tuple(map(tuple, Mq)), tuple(map(tuple, Gq)),
                   tuple(bound), tuple(err), tuple(outs), rho)


def _start_scale(name: str, gain: float) -> Scale:
    """Calibration mean (int16) -> int32 state: ``X = mean m 2^-s`` (s may be negative: a left shift)."""
    if gain == 0:
        raise QuantisationError(f"estimator {name}: zero start factor")
    e = int(math.floor(math.log2(abs(gain)))) - 14
    m = int(math.floor(abs(gain) * 2.0**-e + 0.5))
    if m > 32767:
        m, e = m // 2, e + 1
    return Scale(name, gain, m if gain > 0 else -m, -e, 32768, f"calibration mean -> {name}")


@dataclass(frozen=True)
class QEstimator:
    """The estimator of one rendered controller pair, every constant an integer."""

    kind: str
    counters: Counters
    cal_log2: int
    cal_gyro_range: int  # LSB: max - min of the gyro while calibrating
    cal_acc_range: int
    balance: QFilter | None  # Kalman
    steering: QFilter | None
    complementary: dict | None  # the baseline's constants

    @property
    def macs(self) -> int:
        return (self.balance.macs + self.steering.macs) if self.balance else 0


def quantise_estimator(gains: Gains, signals: dict[str, QSignal], duty_frac: int, duty_limit_q: int) -> QEstimator:
    """The estimator's fixed point for the pair's signal formats (module docstring).

    Raises
    ------
    QuantisationError
        If a counter, conversion or filter state has no int16 / int32 representation.
    """
    est, sens, plant, act = gains.estimator, gains.sensors, gains.plant, gains.actuator
    cnt = counters(gains, signals)
    gyro_range, acc_range = still_limits(sens, est)
    volts = 2.0 * 2.0**-duty_frac * act.supply_voltage / act.pwm_top  # u1 per LSB of (duty_l + duty_r) >> 1
    if est.kind != "kalman":
        return QEstimator(est.kind, cnt, est.calibration_log2, gyro_range, acc_range, None, None,
                          complementary_constants(gains, signals, cnt))
    cpr = sens.encoder_cpr
    b_inputs = (
        QInput("u_bal", volts, duty_limit_q, "(duty_l + duty_r) >> 1 applied over the last period, u1 = 2 x duty"),
        QInput("step", math.pi / cpr, cnt.step_lim, "ticks_l + ticks_r this period"),
        QInput("gyro_y", 1.0 / sens.gyro_lsb_per_rad_s, 32768, "pitch-rate gyro, raw"),
        QInput("acc_x", plant.g / sens.acc_lsb_per_g, 32768, "accelerometer x, raw"),
    )
    s_inputs = (
        QInput("u_str", volts, duty_limit_q, "(duty_r - duty_l) >> 1 applied over the last period, u2 = 2 x duty"),
        QInput("dstep", 2 * math.pi * plant.R / (plant.W * cpr), cnt.dstep_lim, "ticks_r - ticks_l this period"),
    )
    psi0_max, bias0_max = 32768 / sens.acc_lsb_per_g, 32768 / sens.gyro_lsb_per_rad_s
    bal = quantise_filter("bal", est.balance, b_inputs, np.array([0.0, psi0_max, 0.0, 0.0, bias0_max]),
                          {0: signals["theta"], 1: signals["psi"], 2: signals["dtheta"], 3: signals["dpsi"]})
    st = quantise_filter("st", est.steering, s_inputs, np.zeros(2), {0: signals["phi"], 1: signals["dphi"]})
    h = bal.hi_frac
    bal = dataclasses.replace(bal, start=(None, _start_scale("psi", 2.0 ** (h[1] + STATE_GUARD) / sens.acc_lsb_per_g),
                                          None, None,
                                          _start_scale("gyro_bias", 2.0 ** (h[4] + STATE_GUARD) / sens.gyro_lsb_per_rad_s)))
    return QEstimator("kalman", cnt, est.calibration_log2, gyro_range, acc_range, bal, st, None)


# --------------------------------------------------------------------------
# The complementary filter (baseline)
# --------------------------------------------------------------------------
def complementary_constants(gains: Gains, signals: dict[str, QSignal], cnt: Counters) -> dict:
    """Every constant of the baseline filter (all integers), and the bounds that keep its
    pitch integrator inside int32."""
    sens, plant, T = gains.sensors, gains.plant, gains.T
    f = {n: signals[n].frac for n in STATE}
    psi_hi = f["psi"] + PSI_EXTRA
    cpr = sens.encoder_cpr
    scales = [
        _scale("dtheta", math.pi / cpr / T * 2 ** f["dtheta"], cnt.step_lim, "per-period ticks_l + ticks_r -> dtheta"),
        _scale("dphi", 2 * math.pi * plant.R / (plant.W * cpr) / T * 2 ** f["dphi"], cnt.dstep_lim,
               "per-period ticks_r - ticks_l -> dphi"),
        _scale("dpsi", 2 ** f["dpsi"] / sens.gyro_lsb_per_rad_s, 32768, "gyro_y - bias -> dpsi"),
        _scale("psi_step", T * 2 ** (psi_hi - f["dpsi"]), signals["dpsi"].limit_q, "dpsi -> T dpsi in the psi integrator"),
        _scale("psi_acc", 2**psi_hi / sens.acc_lsb_per_g, 32768, "acc_x -> psi_acc (sin psi ~ psi)"),
    ]
    rate_b = int(math.floor(T / (sens.rate_tau + T) * 2**15 + 0.5))
    cf_c = int(math.floor(T / sens.filter_tau * 2**15 + 0.5))
    if not (0 < rate_b < 2**15 and 0 < cf_c < 2**15):
        raise QuantisationError("estimator: rate_tau and filter_tau must be longer than about T/32768")
    # the pitch integrator is clamped to the envelope (in its own Q) after every update, so that
    # no input, however long it is held, can overflow it: the largest value it can reach before
    # the clamp, and the largest difference it forms with the accelerometer's pitch, fit int32
    by = {sc.name: sc for sc in scales}
    psi_hi_lim = signals["psi"].limit_q << PSI_EXTRA
    step_max = math.ceil(signals["dpsi"].limit_q * abs(by["psi_step"].m) / 2 ** by["psi_step"].s) + 1
    acc_max = math.ceil(32768 * abs(by["psi_acc"].m) / 2 ** by["psi_acc"].s) + 1
    cf_max = math.ceil(32767 * cf_c / 2 ** (15 - PSI_EXTRA)) + 1
    psi_hi_bound = psi_hi_lim + step_max + cf_max
    diff_bound = psi_hi_lim + step_max + acc_max
    if max(psi_hi_bound, diff_bound) >= 2**31:
        raise QuantisationError(f"estimator: the pitch integrator could reach {max(psi_hi_bound, diff_bound)}, beyond int32")
    return {
        "scales": scales,
        "psi_hi_frac": psi_hi,
        "psi_extra": PSI_EXTRA,
        "rate_b": rate_b,
        "cf_c": cf_c,
        "psi_hi_lim": psi_hi_lim,
        "psi_hi_bound": psi_hi_bound,
        "diff_bound": diff_bound,
    }


# --------------------------------------------------------------------------
# The exact reference of the fixed-point filter
# --------------------------------------------------------------------------
def _rshift_round(v: int, n: int) -> int:
    """twsbr_rshift_round_q31: floor((v + 2^(n-1)) / 2^n)."""
    return (v + (1 << (n - 1))) >> n if n > 0 else v


def _sat(v: float, lim: int) -> float:
    return -lim if v < -lim else lim if v > lim else v


class ExactKalman:
    """The realised (quantised) Kalman filters of a :class:`QEstimator` in double precision,
    over the same integer inputs as the C (counters, clamps, calibration start and duty
    halving are integer operations, done here exactly as there).  :meth:`period` returns the
    six outputs in LSB of their Q-formats, clamped, unrounded: the C's outputs must lie
    within :attr:`bounds` LSB of them."""

    def __init__(self, q: QEstimator, signals: dict[str, QSignal]):
        if q.kind != "kalman":
            raise ValueError("ExactKalman: the estimator is not a Kalman filter")
        self.q, self.c = q, q.counters
        self.bal, self.st = q.balance, q.steering
        self.Mb, self.Ms = np.array(self.bal.M_q), np.array(self.st.M_q)
        self.Gb = np.array(self.bal.G_q) * np.array([i.unit for i in self.bal.inputs])  # per input LSB
        self.Gs = np.array(self.st.G_q) * np.array([i.unit for i in self.st.inputs])
        self.out = {o.state: (f, o) for f in (self.bal, self.st) for o in f.outputs}
        self.frac = {n: signals[n].frac for n in STATE}
        self.lim = {n: signals[n].limit_q for n in STATE}
        extra = {"theta": self.c.theta.error, "phi": self.c.phi.error}
        self.bounds = {n: o.error_lsb + extra.get(n, 0.0) for n, (_, o) in self.out.items()}

    def start(self, raw, gyro_mean: int, acc_mean: int) -> None:
        self.zb = np.zeros(len(self.bal.states))
        self.zs = np.zeros(len(self.st.states))
        for i, sc in enumerate(self.bal.start):
            if sc is None:
                continue
            mean = acc_mean if self.bal.states[i] == "psi" else gyro_mean
            X = _rshift_round(mean * sc.m, sc.s) if sc.s >= 1 else mean * sc.m * 2 ** -sc.s
            self.zb[i] = X / 2.0 ** (self.bal.hi_frac[i] + STATE_GUARD)
        self.prev = (raw["enc_l"], raw["enc_r"])
        self.sum = self.dif = 0
        self.u = (0, 0)

    def period(self, raw, duty_l: int, duty_r: int) -> dict[str, float]:
        c = self.c
        u_bal, u_str = _rshift_round(duty_l + duty_r, 1), _rshift_round(duty_r - duty_l, 1)
        dl, dr = wrap_delta(raw["enc_l"], self.prev[0]), wrap_delta(raw["enc_r"], self.prev[1])
        self.prev = (raw["enc_l"], raw["enc_r"])
        step, dstep = int(_sat(dl + dr, c.step_lim)), int(_sat(dr - dl, c.dstep_lim))
        self.sum = int(_sat(self.sum + step, c.sum_lim))
        self.dif = int(_sat(self.dif + dstep, c.dif_lim))
        self.zb = self.Mb @ self.zb + self.Gb @ np.array([u_bal, step, raw["gyro_y"], raw["acc_x"]], dtype=float)
        self.zs = self.Ms @ self.zs + self.Gs @ np.array([u_str, dstep], dtype=float)
        out = {}
        for name, (f, o) in self.out.items():
            z = (self.zb if f is self.bal else self.zs)[o.index] * 2.0 ** self.frac[name]
            if name == "theta":
                z += self.sum * c.theta.gain
            elif name == "phi":
                z += self.dif * c.phi.gain
            out[name] = _sat(z, self.lim[name])
        return out
