"""The firmware's number formats for its input signals (docs/fixed-point.md).

Every input signal is an int16 in the finest Q-format whose range holds its
[envelope] bound, clamped to that bound on entry.  Checks that compare a
configured value with what the firmware sees (the tip-over limit against the
clamped pitch, say) are done on these integers, not on real numbers: a margin
that exists in real numbers can vanish in the quantised ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import QuantisationError

INT16_MAX = 32767
# the names of the controller's inputs, in the order of the state vector and the reference
BALANCE_STATE = ("theta", "psi", "dtheta", "dpsi")
STEERING_STATE = ("phi", "dphi")
STATE = BALANCE_STATE + STEERING_STATE
REFERENCE = ("phi_r", "dphi_r", "ddphi_r")
INPUTS = STATE + REFERENCE


@dataclass(frozen=True)
class QSignal:
    """One int16 input: ``value = q / 2^frac``, clamped to ``+-limit_q`` on entry."""

    name: str
    bound: float
    frac: int
    clamped: bool = True  # False: the full int16 range is proven safe, the step takes it as is

    @property
    def limit_q(self) -> int:
        return min(INT16_MAX, int(math.floor(self.bound * 2**self.frac)))

    def to_q(self, value: float) -> int:
        """Round to nearest, clamp to the envelope (what the harness sends)."""
        q = int(math.floor(value * 2**self.frac + 0.5))
        return max(-self.limit_q, min(self.limit_q, q))


def frac_for(bound: float, name: str) -> int:
    """Finest Q-format (<= 15 fractional bits) whose int16 range holds ``bound``.

    Raises
    ------
    QuantisationError
        If ``bound`` is not a finite value > 0 or no scaling of int16 holds it.
    """
    if not (bound > 0 and math.isfinite(bound)):
        raise QuantisationError(f"envelope bound of {name} = {bound!r}: expected a finite value > 0")
    f = min(15, int(math.floor(math.log2(INT16_MAX / bound))))
    if f < -16:
        raise QuantisationError(f"envelope bound of {name} = {bound:g} is beyond int16 with any scaling")
    return f


def signals_for(envelope) -> dict[str, QSignal]:
    """Q-formats of every input for an envelope (a mapping of its bounds).  The steering
    error ``z = phi - phi_r`` is an int16 difference, so ``phi``/``phi_r`` (and the rates)
    share a format that holds twice the bound."""
    sig = {n: QSignal(n, float(envelope[n]), frac_for(envelope[n], n)) for n in BALANCE_STATE}
    for a, b, key in (("phi", "phi_r", "phi"), ("dphi", "dphi_r", "dphi")):
        f = frac_for(2 * envelope[key], key)
        sig[a] = QSignal(a, float(envelope[key]), f)
        sig[b] = QSignal(b, float(envelope[key]), f)
    sig["ddphi_r"] = QSignal("ddphi_r", float(envelope["ddphi"]), frac_for(envelope["ddphi"], "ddphi"))
    # the tracking errors, formed in int32 and clamped to the sum of the two bounds
    sig["z0"] = QSignal("z0", 2 * sig["phi"].bound, sig["phi"].frac)
    sig["z1"] = QSignal("z1", 2 * sig["dphi"].bound, sig["dphi"].frac)
    return sig
