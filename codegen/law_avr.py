"""The fixed-point law on the AVR as straight-line assembly: the same integers as
``twsbr_ctrl_step_q`` in C (templates/twsbr_ctrl_q.c.j2), bit for bit, in fewer cycles.

Every product of the law is an int16 input times an int16 constant, summed exactly in int32
(codegen/quantise.py proves the sums inside int32).  Here each input enters with an offset,
``x + 2^15`` (its top bit flipped), so that the products are unsigned byte products (the plain
MUL): each nonzero byte ("digit") of ``|q|`` times the input's two bytes forms a three-byte row
(codegen/rows.py) that is added to (``q < 0``: subtracted from) a four-byte accumulator at the
digit's position, and the offsets' share ``-q 2^15`` is the accumulator's initial value (modulo
2^32, which is exact: the true sum is inside int32).  The linear part ``u`` and the sliding
variable ``sigma`` of a law are two accumulators that share each input's load.  The switching
value (``sat`` or ``sgn``) enters the same way, times ``-kappa``.  The roundings are the C's,
``floor((v + 2^(n-1)) / 2^n)``, as an add and an arithmetic shift; the clamps compare and
replace, and set the C's flags.

A law with ``tanh`` or ``cont`` switching has no such code (:func:`law_lines` returns None):
its C, with the table or the division, is what the AVR runs.
"""

from __future__ import annotations

from .quantise import FixedPoint, QLaw
from .rows import DIGIT, ZERO, digits_of

STATE_AT = {"theta": 0, "psi": 2, "dtheta": 4, "dpsi": 6, "phi": 8, "dphi": 10}  # twsbr_state_q_t, from Y
REF_AT = {"phi_r": 0, "dphi_r": 2, "ddphi_r": 4}  # twsbr_ref_q_t, from Z
Z_OF = {"z0": ("phi", "phi_r"), "z1": ("dphi", "dphi_r")}
Z_PARTS = ("phi", "phi_r", "dphi", "dphi_r")  # inputs of the steering errors: always clamped
# registers: u in r18..r21 (upper: LDI), sigma in r2..r5; an input is loaded (and clamped) into r24:r25
# (a steering error's second part into r22:r23) just before its products; Y = x, Z = r, X = out
ACC_U = ("r18", "r19", "r20", "r21")
ACC_S = ("r2", "r3", "r4", "r5")
WORK = ("r22", "r23", "r24", "r25")  # sigma's copy for the switching and its output, the duties at the end
FLAGS = "r28"  # once the inputs are in (Y is free then)
SAVED = ("r2", "r3", "r4", "r5", "r16", "r17", "r28", "r29")


class _Labels:
    """Numeric local labels, each used once."""

    def __init__(self):
        self.n = 20

    def take(self, k: int) -> int:
        self.n += k
        return self.n - k


def _clamp16(lo: str, hi: str, lim: int, lab: _Labels, flag: int = 0) -> list[str]:
    """An int16 in upper registers clamped to +-lim (twsbr_clamp_i16); with ``flag``, ORed into
    the flags when it clamps (twsbr_sat_flag_i16)."""
    a = lab.take(2)
    m = (-lim) & 0xFFFF
    mark = [f"ori {FLAGS}, {flag}"] if flag else []
    return ([f"cpi {lo}, {(lim + 1) & 0xFF}", f"ldi {DIGIT}, {((lim + 1) >> 8) & 0xFF}", f"cpc {hi}, {DIGIT}",
             f"brlt {a}f", f"ldi {lo}, {lim & 0xFF}", f"ldi {hi}, {lim >> 8}"] + mark +
            [f"rjmp {a + 1}f", f"{a}:", f"cpi {lo}, {m & 0xFF}", f"ldi {DIGIT}, {m >> 8}", f"cpc {hi}, {DIGIT}",
             f"brge {a + 1}f", f"ldi {lo}, {m & 0xFF}", f"ldi {hi}, {m >> 8}"] + mark + [f"{a + 1}:"])


def _clamp32(regs: tuple[str, ...], lim: int, lab: _Labels, flag: int = 0) -> list[str]:
    """An int32 (upper registers) clamped to +-lim (lim <= 32767: twsbr_sat_i32_i16); with
    ``flag``, ORed into the flags when it clamps (twsbr_sat_flag_q)."""
    a, b, c, d = regs
    x = lab.take(2)
    hi, lo = lim + 1, (-lim) & 0xFFFFFFFF
    mark = [f"ori {FLAGS}, {flag}"] if flag else []
    return ([f"cpi {a}, {hi & 0xFF}", f"ldi {DIGIT}, {hi >> 8}", f"cpc {b}, {DIGIT}", f"cpc {c}, {ZERO}",
             f"cpc {d}, {ZERO}", f"brlt {x}f", f"ldi {a}, {lim & 0xFF}", f"ldi {b}, {lim >> 8}"] + mark +
            [f"rjmp {x + 1}f", f"{x}:", f"cpi {a}, {lo & 0xFF}", f"ldi {DIGIT}, {(lo >> 8) & 0xFF}", f"cpc {b}, {DIGIT}",
             f"ldi {DIGIT}, 0xFF", f"cpc {c}, {DIGIT}", f"cpc {d}, {DIGIT}", f"brge {x + 1}f", f"ldi {a}, {lo & 0xFF}",
             f"ldi {b}, {(lo >> 8) & 0xFF}"] + mark + [f"{x + 1}:"])


def _load(name: str, fp: FixedPoint, regs: tuple[str, str], lab: _Labels) -> list[str]:
    """An input into upper registers, clamped if the C clamps it."""
    base, off = ("Y", STATE_AT[name]) if name in STATE_AT else ("Z", REF_AT[name])
    out = [f"ldd {regs[0]}, {base}+{off}", f"ldd {regs[1]}, {base}+{off + 1}"]
    if fp.signals[name].clamped or name in Z_PARTS:
        out += _clamp16(regs[0], regs[1], fp.signals[name].limit_q, lab)
    return out


def _operand(name: str, fp: FixedPoint, lab: _Labels) -> list[str]:
    """A law's input (or steering error) + 2^15 in r24:r25."""
    if name in Z_OF:
        a, b = Z_OF[name]
        out = _load(a, fp, ("r24", "r25"), lab) + _load(b, fp, ("r22", "r23"), lab)
        out += ["sub r24, r22", "sbc r25, r23"]  # both clamped: the difference fits int16
    else:
        out = _load(name, fp, ("r24", "r25"), lab)
    return out + ["subi r25, 0x80"]


def _mac(acc: tuple[str, ...], regs: tuple[str, str], q: int) -> list[str]:
    """acc (four bytes) +-= |q| * regs (unsigned, two bytes), modulo 2^32: each digit times each
    byte added at its column, the carry taken to the top."""
    op, chain = ("sub", "sbc") if q < 0 else ("add", "adc")
    out = []
    for pos, d in digits_of(q):
        if d != 1:
            out.append(f"ldi {DIGIT}, {d}")
        for b, reg in enumerate(regs):
            col = pos + b
            if col > 3:
                continue
            if d == 1:
                out.append(f"{op} {acc[col]}, {reg}")
                out += [f"{chain} {acc[c]}, {ZERO}" for c in range(col + 1, 4)]
                continue
            out.append(f"mul {reg}, {DIGIT}")
            out.append(f"{op} {acc[col]}, r0")
            if col + 1 <= 3:
                out.append(f"{chain} {acc[col + 1]}, r1")
            out += [f"{chain} {acc[c]}, {ZERO}" for c in range(col + 2, 4)]
    return out


def _init(acc: tuple[str, ...], value: int) -> list[str]:
    out = []
    for i, r in enumerate(acc):
        v = (value >> (8 * i)) & 0xFF
        if int(r[1:]) >= 16:
            out.append(f"ldi {r}, {v}")
        elif v == 0:
            out.append(f"clr {r}")
        else:
            out += [f"ldi {DIGIT}, {v}", f"mov {r}, {DIGIT}"]
    return out


def _round_shift(regs: tuple[str, ...], n: int) -> list[str]:
    """regs (an int32, upper registers) = floor((v + 2^(n-1)) / 2^n), in place (twsbr_rshift_round_q31)."""
    if n == 0:
        return []
    neg = (-(1 << (n - 1))) & 0xFFFFFFFF
    out = [f"{'subi' if i == 0 else 'sbci'} {r}, {(neg >> (8 * i)) & 0xFF}" for i, r in enumerate(regs)]
    by, bits = divmod(n, 8)
    k = 4 - by
    if by:
        out += [f"mov {regs[i]}, {regs[i + by]}" for i in range(k)]
    for _ in range(bits):
        out += [f"asr {regs[k - 1]}"] + [f"ror {regs[i]}" for i in range(k - 2, -1, -1)]
    if by:
        fill = regs[k:]
        out += [f"clr {fill[0]}", f"sbrc {regs[k - 1]}, 7", f"com {fill[0]}"] + [f"mov {r}, {fill[0]}" for r in fill[1:]]
    return out


def _law(law: QLaw, fp: FixedPoint, tag: str, lab: _Labels) -> list[str]:
    """One law: u (and sigma) in ACC_U (ACC_S); the balance sigma's output stored; u rounded to the
    duty's Q in ACC_U."""
    names: list[str] = []
    for t in law.lin.terms + (law.sigma.terms if law.sigma else ()):
        if t.signal not in names:
            names.append(t.signal)
    lin = {t.signal: t.q for t in law.lin.terms}
    sig = {t.signal: t.q for t in law.sigma.terms} if law.sigma else {}
    kappa = -law.kappa_q if law.sigma else 0  # u += -kappa sw
    out = [f"; {tag}: u and sigma, from the offsets' share"]
    out += _init(ACC_U, (-sum(q << 15 for q in lin.values()) - (kappa << 15)) & 0xFFFFFFFF)
    if law.sigma:
        out += _init(ACC_S, (-sum(q << 15 for q in sig.values())) & 0xFFFFFFFF)
    held = None  # the input r22:r23 holds, clamped, after a steering error (its second part)
    for n in names:
        out += [f"; {tag}: {n} + 2^15"]
        if n == held:  # loaded and clamped for the error already
            out += ["movw r24, r22", "subi r25, 0x80"]
        else:
            out += _operand(n, fp, lab)
        held = Z_OF[n][1] if n in Z_OF else None
        out += _mac(ACC_U, ("r24", "r25"), lin.get(n, 0)) + _mac(ACC_S, ("r24", "r25"), sig.get(n, 0))
    if law.sigma:
        w = WORK
        out += [f"movw {w[0]}, {ACC_S[0]}", f"movw {w[2]}, {ACC_S[2]}"]
        one = 1 << law.sw_frac
        if law.switching == "sat":
            out += [f"; {tag}: sat(sigma): rounded to Q{law.sw_frac}, clamped to +-1"]
            out += _round_shift(w, law.sigma.acc_frac - law.sw_frac) + _clamp32(w, one, lab)
        else:  # sgn
            x = lab.take(1)
            out += [f"; {tag}: sgn(sigma)", f"mov {DIGIT}, r22", f"or {DIGIT}, r23", f"or {DIGIT}, r24", f"or {DIGIT}, r25",
                    f"breq {x}f", f"ldi r22, {one & 0xFF}", f"ldi r23, {one >> 8}", "sbrs r25, 7", f"rjmp {x}f",
                    f"ldi r22, {(-one) & 0xFF}", f"ldi r23, {((-one) >> 8) & 0xFF}", f"{x}:"]
        out += ["subi r23, 0x80"] + _mac(ACC_U, ("r22", "r23"), kappa)  # sw + 2^15, times -kappa
        if tag == "bal":
            out += [f"; {tag}: sigma's output", f"movw r22, {ACC_S[0]}", f"movw r24, {ACC_S[2]}"]
            out += _round_shift(w, law.sigma.acc_frac - fp.sigma_out_frac) + _clamp32(w, 32767, lab)
            out += ["adiw r26, 4", "st X+, r22", "st X, r23", "sbiw r26, 5"]
    elif tag == "bal":
        out += ["adiw r26, 4", f"st X+, {ZERO}", f"st X, {ZERO}", "sbiw r26, 5"]
    return out + [f"; {tag}: u in the duty's Q{fp.duty_frac}"] + _round_shift(ACC_U, law.acc_frac - fp.duty_frac)


def law_lines(fp: FixedPoint) -> list[str] | None:
    """The body of ``twsbr_ctrl_step_q(x, r, out)`` (avr-gcc's ABI: r24:r25, r22:r23, r20:r21;
    r2..r17, r28:r29 saved), or None for a law this code does not cover (tanh, cont)."""
    laws = [fp.balance] + ([fp.steering] if fp.steering else [])
    if any(law.sigma is not None and law.switching not in ("sat", "sgn") for law in laws):
        return None
    mix16 = fp.mix_bound <= 32767
    lab = _Labels()
    lim = fp.duty_limit * 2**fp.duty_frac
    out = [f"push {r}" for r in SAVED] + ["movw r28, r24", "movw r30, r22", "movw r26, r20", f"clr {ZERO}"]
    out += _law(fp.balance, fp, "bal", lab)
    duty_l, duty_r = ("r22", "r23", "r24", "r25"), ("r18", "r19", "r20", "r21")
    if fp.steering is not None:
        out += ["push r18", "push r19"] + (["push r20", "push r21"] if not mix16 else [])  # d1
        out += _law(fp.steering, fp, "st", lab)  # d2 in r18..
        out += ["; the duties: l = d1 - d2, r = d1 + d2, clamped, the flags", f"clr {FLAGS}"]
        if mix16:
            out += ["pop r25", "pop r24", "movw r22, r24", "sub r22, r18", "sbc r23, r19", "add r24, r18", "adc r25, r19"]
            out += _clamp16("r22", "r23", lim, lab, 0x01) + _clamp16("r24", "r25", lim, lab, 0x02)
            duty_l, duty_r = ("r22", "r23"), ("r24", "r25")
        else:
            out += ["pop r25", "pop r24", "pop r23", "pop r22", "movw r2, r22", "movw r4, r24"]
            out += ["sub r22, r18", "sbc r23, r19", "sbc r24, r20", "sbc r25, r21"]
            out += ["add r18, r2", "adc r19, r3", "adc r20, r4", "adc r21, r5"]  # r2..r5: sigma's, done
            out += _clamp32(duty_l, lim, lab, 0x01) + _clamp32(duty_r, lim, lab, 0x02)
    else:
        out += ["; the duties: both d1, clamped, the flags", f"clr {FLAGS}"]
        if mix16:
            out += _clamp16("r18", "r19", lim, lab, 0x03)
        else:
            out += _clamp32(("r18", "r19", "r20", "r21"), lim, lab, 0x03)
        duty_l = duty_r = ("r18", "r19")
    out += [f"st X+, {duty_l[0]}", f"st X+, {duty_l[1]}", f"st X+, {duty_r[0]}", f"st X+, {duty_r[1]}", "adiw r26, 2",
            f"st X, {FLAGS}"]
    return out + ["clr r1"] + [f"pop {r}" for r in reversed(SAVED)] + ["ret"]
