"""Fixed-point constants of the firmware's state estimator (docs/sensors.md).

The estimator turns raw sensors into the controller's state each period:

* wheel angle and yaw from the encoder counters,
  ``theta = (ticks_l + ticks_r) pi / cpr``, ``phi = (ticks_r - ticks_l) 2 pi R / (W cpr)``;
* their rates from the per-period count differences, low-passed with time
  constant ``rate_tau``;
* pitch rate from the gyro, ``dpsi = gyro_y / gyro_lsb_per_rad_s``;
* pitch from a complementary filter: integrate ``dpsi`` and pull towards the
  accelerometer's ``psi_acc = acc_x / acc_lsb_per_g`` (sin psi ~ psi) with time
  constant ``filter_tau``.

Each conversion is ``y = round(x * M / 2^S)`` with int16 ``x`` and ``M``: the
product of two int16 always fits int32, so the estimator cannot overflow; the
tick counters are int16, clamped to what maps onto the envelope.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from twsbr.contract import Gains
from twsbr.errors import QuantisationError
from twsbr.qformat import STATE

from .quantise import FixedPoint

PSI_EXTRA = 8  # psi is integrated with 8 more fractional bits than its output format


@dataclass(frozen=True)
class Scale:
    """``y = round(x * m / 2^s)`` for ``|x| <= x_max``."""

    name: str
    gain: float  # the real factor y/x in the formats' units
    m: int
    s: int
    x_max: int
    what: str


def _scale(name: str, gain: float, x_max: int, what: str) -> Scale:
    """The finest int16 multiplier of ``gain`` (relative error below 2^-14)."""
    if gain == 0 or not math.isfinite(gain):
        raise QuantisationError(f"estimator {name}: factor {gain!r} must be finite and non-zero")
    if x_max > 32767:
        raise QuantisationError(f"estimator {name}: inputs up to {x_max} do not fit int16; narrow the [envelope] or lower encoder_cpr")
    best = None
    for s in range(0, 31):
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


def estimator_scales(gains: Gains, fp: FixedPoint) -> dict:
    """Every constant of the estimator, for the params header (all integers)."""
    sens, plant, T = gains.sensors, gains.plant, gains.T
    sig = fp.signals
    cpr = sens.encoder_cpr
    f = {n: sig[n].frac for n in STATE}
    # counters are clamped to what maps onto the envelope (+1 tick so the clamp of the output decides)
    sum_lim = int(math.ceil(sig["theta"].bound * cpr / math.pi)) + 1
    dif_lim = int(math.ceil(sig["phi"].bound * plant.W * cpr / (2 * math.pi * plant.R))) + 1
    step_lim = int(math.ceil(sig["dtheta"].bound * T * cpr / math.pi)) + 1
    dstep_lim = int(math.ceil(sig["dphi"].bound * T * plant.W * cpr / (2 * math.pi * plant.R))) + 1
    psi_hi = f["psi"] + PSI_EXTRA
    scales = [
        _scale("theta", math.pi / cpr * 2 ** f["theta"], sum_lim, "ticks_l + ticks_r -> theta"),
        _scale("phi", 2 * math.pi * plant.R / (plant.W * cpr) * 2 ** f["phi"], dif_lim, "ticks_r - ticks_l -> phi"),
        _scale("dtheta", math.pi / cpr / T * 2 ** f["dtheta"], step_lim, "per-period ticks_l + ticks_r -> dtheta"),
        _scale("dphi", 2 * math.pi * plant.R / (plant.W * cpr) / T * 2 ** f["dphi"], dstep_lim, "per-period ticks_r - ticks_l -> dphi"),
        _scale("dpsi", 2 ** f["dpsi"] / sens.gyro_lsb_per_rad_s, 32767, "gyro_y -> dpsi"),
        _scale("psi_step", T * 2 ** (psi_hi - f["dpsi"]), sig["dpsi"].limit_q, "dpsi -> T dpsi in the psi integrator"),
        _scale("psi_acc", 2**psi_hi / sens.acc_lsb_per_g, 32767, "acc_x -> psi_acc (sin psi ~ psi)"),
    ]
    rate_b = int(math.floor(T / (sens.rate_tau + T) * 2**15 + 0.5))
    cf_c = int(math.floor(T / sens.filter_tau * 2**15 + 0.5))
    if not (0 < rate_b < 2**15 and 0 < cf_c < 2**15):
        raise QuantisationError("estimator: rate_tau and filter_tau must be longer than about T/32768")
    # the pitch integrator is clamped to the envelope (in its own Q) after every update, so that
    # no input, however long it is held, can overflow it: the largest value it can reach before
    # the clamp, and the largest difference it forms with the accelerometer's pitch, fit int32
    by = {sc.name: sc for sc in scales}
    psi_hi_lim = sig["psi"].limit_q << PSI_EXTRA
    step_max = math.ceil(sig["dpsi"].limit_q * abs(by["psi_step"].m) / 2 ** by["psi_step"].s) + 1
    acc_max = math.ceil(32768 * abs(by["psi_acc"].m) / 2 ** by["psi_acc"].s) + 1
    cf_max = math.ceil(32767 * cf_c / 2 ** (15 - PSI_EXTRA)) + 1
    psi_hi_bound = psi_hi_lim + step_max + cf_max
    diff_bound = psi_hi_lim + step_max + acc_max
    if max(psi_hi_bound, diff_bound) >= 2**31:
        raise QuantisationError(f"estimator: the pitch integrator could reach {max(psi_hi_bound, diff_bound)}, beyond int32")
    return {
        "scales": scales,
        "sum_lim": sum_lim,
        "dif_lim": dif_lim,
        "step_lim": step_lim,
        "dstep_lim": dstep_lim,
        "psi_hi_frac": psi_hi,
        "psi_extra": PSI_EXTRA,
        "rate_b": rate_b,
        "cf_c": cf_c,
        "psi_hi_lim": psi_hi_lim,
        "psi_hi_bound": psi_hi_bound,
        "diff_bound": diff_bound,
    }
