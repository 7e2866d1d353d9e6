"""The paper audit: every printed number beside ours, computed, with a verdict.

Each :class:`Row` says ``agrees`` or ``differs`` and by how much.  Nothing in a
row is typed in by hand except the paper's printed value (:mod:`codegen.paper`);
the other column and the verdict are computed from the robot file every time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from decimal import ROUND_HALF_UP, Decimal

import numpy as np

from twsbr import resources
from twsbr.plant.model import LinearModel, constants, linear_model, printed_yaw_inertia
from twsbr.plant.robot import Robot
from twsbr.plant.scenario import load_scenario

from . import paper
from .synth import design_lmi_hinf, design_lmi_smc, design_lqr, design_pp


@dataclass(frozen=True)
class Row:
    section: str
    item: str
    paper: str
    ours: str
    agrees: bool
    detail: str

    @property
    def verdict(self) -> str:
        return "agrees" if self.agrees else "differs"

    def as_dict(self) -> dict:
        return {
            "section": self.section,
            "item": self.item,
            "paper": self.paper,
            "ours": self.ours,
            "verdict": self.verdict,
            "detail": self.detail,
        }


def _fmt(v: float, digits: int = 4) -> str:
    return f"{v:.{digits}f}" if abs(v) < 1e4 else f"{v:.4g}"


def _vec(v, digits: int = 4) -> str:
    return "[" + ", ".join(_fmt(float(x), digits) for x in np.ravel(v)) + "]"


def _max_real(M: np.ndarray) -> float:
    return float(np.max(np.linalg.eigvals(M).real))


def _rho(M: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def round_half_up(value: float, decimals: int) -> Decimal:
    return Decimal(repr(float(value))).quantize(Decimal(1).scaleb(-decimals), rounding=ROUND_HALF_UP)


def printed_digits_match(printed: float, value: float, decimals: int) -> tuple[bool, str]:
    """Does ``value`` print as ``printed`` with ``decimals`` decimals?

    Accepts a single rounding, or the double rounding of a value first shown with
    one more decimal (62.79350 -> 62.7935 -> 62.794): tables copied from a
    4-decimal display are rounded twice.
    """
    target = Decimal(repr(float(printed))).quantize(Decimal(1).scaleb(-decimals))
    once = round_half_up(value, decimals)
    if once == target:
        return True, f"rounds to {once}"
    twice = round_half_up(float(round_half_up(value, decimals + 1)), decimals)
    if twice == target:
        return True, f"rounds to {once}; {round_half_up(value, decimals + 1)} rounded again gives {twice}"
    return False, f"rounds to {once}, |diff| {abs(printed - value):.1e}"


def _eq38_rows(m: LinearModel) -> list[Row]:
    rows = []
    entries = [(f"A1({i + 1},{j + 1})", paper.EQ38_A1[i, j], m.A1[i, j]) for i, j in [(2, 1), (2, 2), (2, 3), (3, 1), (3, 2), (3, 3)]]
    entries += [(f"B1({i + 1})", paper.EQ38_B1[i, 0], m.B1[i, 0]) for i in (2, 3)]
    for item, p, o in entries:
        ok, why = printed_digits_match(p, o, paper.EQ38_DECIMALS)
        rows.append(Row("Eq. 38", item, _fmt(p, 3), _fmt(o, 5), ok, why))
    return rows


def _eq39_rows(robot: Robot, m: LinearModel) -> list[Row]:
    p = robot.plant
    k = constants(p)
    rows = []
    I_alt = printed_yaw_inertia(p)  # the inertia of a steering_plant = "printed" scenario
    for item, printed, ours, alt in [
        ("A2(2,2) = -J/I", paper.EQ39_A2[1, 1], m.A2[1, 1], -k.J / I_alt),
        ("B2(2,2) = K/I", paper.EQ39_B2[1, 1], m.B2[1, 1], k.K / I_alt),
    ]:
        ok, _ = printed_digits_match(printed, ours, paper.EQ38_DECIMALS)
        rows.append(
            Row("Eq. 39", item + " (Eq. 31, Table 1)", _fmt(printed, 3), _fmt(ours, 5), ok,
                f"printed / ours = {printed / ours:.3f}")
        )
        ok, why = printed_digits_match(printed, alt, paper.EQ38_DECIMALS)
        rows.append(
            Row("Eq. 39", item + " with I = mW^2/2 + Jphi + n^2 Jm", _fmt(printed, 3), _fmt(alt, 5),
                ok, why + ": the printed value drops W^2/(2R^2) and Jw from I")
        )
    return rows


def _best_sign(printed: np.ndarray, ours: np.ndarray) -> tuple[float, float]:
    """Sign s in {+1, -1} with s*printed closest to ours, and the relative difference."""
    best = min((1.0, -1.0), key=lambda s: np.linalg.norm(s * printed - ours))
    return best, float(np.linalg.norm(best * printed - ours) / max(np.linalg.norm(ours), 1e-300))


def _stabilises(K: np.ndarray, m: LinearModel) -> tuple[str, bool, float, float]:
    """Which of u1 = -Kx, u1 = +Kx stabilises Eq. 38 (continuous), and the spectral radius at T."""
    A, b, Ad, bd = m.A1, m.b1, m.A1d, m.b1d
    out = []
    for s, label in ((1.0, "u1 = -Kx"), (-1.0, "u1 = +Kx")):
        Ks = s * K[None, :]
        out.append((label, _max_real(A - b @ Ks), _rho(Ad - bd @ Ks)))
    label, re, rho = min(out, key=lambda r: r[1])
    return label, re < 0, re, rho


def printed_gain_laws(m: LinearModel) -> dict[str, tuple[np.ndarray, str]]:
    """Table 2's printed K that stabilise ``m`` at T as ``u1 = -K_law x`` laws:
    ``{name: (K_law, sign convention)}`` (the convention that stabilises Eq. 38)."""
    out = {}
    for name, printed in paper.TABLE2_K.items():
        label, ok, _, rho = _stabilises(printed, m)
        if ok and rho < 1:
            out[name] = (printed if label == "u1 = -Kx" else -printed, label)
    return out


def _table2_rows(robot: Robot, m: LinearModel) -> list[Row]:
    ours = {
        "pp": design_pp(m, robot.design["pole_placement"]).params["K"],
        "lqr": design_lqr(m, robot.design["lqr"]).params["K"],
        "lmi_smc": design_lmi_smc(m, robot.design["lmi_smc"]).params["K"],
        "lmi_hinf": design_lmi_hinf(m, robot.design["lmi_hinf"]).params["K"],
    }
    rows = []
    tol = 0.5 * 10.0**-paper.TABLE2_DECIMALS + 1e-9
    for name, printed in paper.TABLE2_K.items():
        o = np.array(ours[name])
        s, rel = _best_sign(printed, o)
        same = bool(np.max(np.abs(s * printed - o)) <= tol)
        rows.append(
            Row("Table 2", f"K {name} (same design parameters)", _vec(printed), _vec(o), same,
                f"relative difference {rel:.2%} (printed sign x {s:+.0f})")
        )
        label, ok, re, rho = _stabilises(printed, m)
        rows.append(
            Row("Table 2", f"printed K {name} stabilises Eq. 38", "stable (implied)", f"max Re(eig) {re:+.3f} ({label})", ok,
                "best of both sign conventions")
        )
        rows.append(
            Row("Table 2", f"printed K {name} at T = {m.T:g} s", "stable (implied)", f"spectral radius {rho:.4f}", rho < 1,
                "sampled-data loop, ZOH plant")
        )
    return rows


def _sec41_rows(robot: Robot, m: LinearModel) -> list[Row]:
    P, K = paper.SEC41_P, paper.SEC41_K
    A, b = m.A1, m.b1
    rows = [Row("Sec. 4.1", "printed P > 0", "P > 0", f"min eig {np.min(np.linalg.eigvalsh(P)):.4f}", bool(np.min(np.linalg.eigvalsh(P)) > 0), "Eq. 57")]
    worst = []
    for s, label in ((1.0, "u1 = -Kx"), (-1.0, "u1 = +Kx")):
        Ab = A - b @ (s * K[None, :])
        worst.append((float(np.max(np.linalg.eigvalsh(P @ Ab + Ab.T @ P))), label))
    val, label = min(worst)
    rows.append(Row("Sec. 4.1", "printed (P, K) satisfy Eq. 52", "P A1bar + A1bar' P < 0", f"max eig {val:+.2f} ({label})", val < 0, "best of both sign conventions"))
    label, ok, re, _ = _stabilises(K, m)
    rows.append(Row("Sec. 4.1", "printed K makes A1 - b1 K Hurwitz", "Hurwitz (claimed)", f"max Re(eig) {re:+.3f} ({label})", ok, "claimed below the printed P, K"))
    bPb = float((b.T @ P @ b)[0, 0])
    rate = (abs(bPb) * paper.SEC41_DELTA_F + paper.SEC41_EPS0) / paper.SEC41_BOUNDARY  # ds/dt = -rate s in the layer
    ours = design_lmi_smc(m, robot.design["lmi_smc"])
    our_rate = ours.params["bPb"] * ours.law.kappa / ours.law.Delta
    T = m.T
    rows.append(
        Row("Sec. 4.1", "sat(s) boundary layer acts linearly at T", f"layer pole {rate:.0f} 1/s (b1'Pb1 = {bPb:.1f})",
            f"layer pole {our_rate:.1f} 1/s (b1'Pb1 = {ours.params['bPb']:g})", rate * T < 2,
            f"explicit sampling needs pole x T < 2: paper {rate * T:.1f}, ours {our_rate * T:.2f}; with the printed P the sat law switches like sgn")
    )
    c = b.T @ P
    sliding = (np.eye(4) - b @ c / float((c @ b)[0, 0])) @ A  # equivalent-control motion on s = 0
    ev = np.linalg.eigvals(sliding)
    ev = ev[np.argsort(np.abs(ev))][1:]  # the zero eigenvalue is the s direction itself
    worst = float(np.max(ev.real))
    rows.append(Row("Sec. 4.1", "printed P: sliding motion on s = b1'P x = 0", "stable (Theorem 2)", f"max Re(eig) {worst:+.3f}",
                    worst < 0, "eigenvalues of (I - b1 (c b1)^-1 c) A1, c = b1'P, but its zero one; an SMC on it cannot balance"))
    return rows


def printed_bPb(model: LinearModel) -> float:
    """``b1' P b1`` of the paper's printed P on ``model``: the paper's scale of P."""
    b = model.b1
    return float((b.T @ paper.SEC41_P @ b)[0, 0])


def _eq70(iate: float, iape: float, iasa: float, t: float, n1: float, n3: float) -> float:
    """Eq. 70 in percent with the paper's weights (the same formula as hil/metrics.py cwpei)."""
    w1, w2, w3 = paper.CWPEI_WEIGHTS
    return 100.0 * (w1 * iate / (n1 * t) + w2 * iape / (n1 * t**2) + w3 * iasa / (n3 * t))


def _table3_rows(duration: float, n_pitch: float, n_yaw: float) -> list[Row]:
    """Eq. 70 applied to the printed IATE, IAPE, IASA of every Table 3 row, under each
    normalisation rule (hil/metrics.py), against the printed CWPEI.

    ``fixed``: the printed inputs span +-half a unit of their last digit, so their CWPEI
    spans an interval (Eq. 70 is increasing in each); it agrees if that interval meets the
    printed CWPEI +- half a unit.  ``per-run``: the paper does not print the maxima, so
    the row is tested for consistency: normalisers that a run's own maxima could be.
    A run's N1 is at least the initial max(|theta|, |psi|), its mean IATE/(2t) and
    IAPE/t^2; each controller's IASA comes from one steering run (the same in every row),
    whose term ``Y = w3 IASA / (N3 t)`` is in (0, w3] because N3 >= IASA/t.  The
    controller's rows are consistent if one Y leaves every row an N1 above its bound.
    """
    w1, w2, w3 = paper.CWPEI_WEIGHTS
    t = duration
    h = 0.5 * 10.0**-paper.TABLE3_DECIMALS
    hc = 0.5 * 10.0**-paper.TABLE3_CWPEI_DECIMALS
    n0 = max(abs(paper.SEC41_X0[0]), abs(paper.SEC41_X0[1]))
    rows = []
    for (exp, ctrl), (iate, iape, iasa, printed) in paper.TABLE3.items():
        lo = _eq70(iate - h, iape - h, iasa - h, t, n_pitch, n_yaw)
        hi = _eq70(iate + h, iape + h, iasa + h, t, n_pitch, n_yaw)
        ok = lo <= printed + hc and hi >= printed - hc
        rows.append(Row("Table 3", f"CWPEI {ctrl} exp. {exp} from printed IATE/IAPE/IASA, rule fixed", f"{printed:.2f} %",
                        f"{_eq70(iate, iape, iasa, t, n_pitch, n_yaw):.2f} %", ok,
                        f"N1 = {n_pitch:g} rad, N3 = {n_yaw:g} rad, t = {t:g} s; with input rounding {lo:.2f}..{hi:.2f} %"))
    for v in per_run_intervals(duration):
        iasa, ok = paper.TABLE3[(v["exp"], v["ctrl"])][2], v["consistent"]
        n3 = (f"N3 {v['rho3'][0] * iasa / t:.3g}..{v['rho3'][1] * iasa / t:.3g} rad" if math.isfinite(v["rho3"][1])
              else f"N3 >= {v['rho3'][0] * iasa / t:.3g} rad")
        n1 = f"N1 {v['N1'][0]:.3g}..{v['N1'][1]:.3g} rad" if ok else "no N1"
        rows.append(Row("Table 3", f"CWPEI {v['ctrl']} exp. {v['exp']} from printed IATE/IAPE/IASA, rule per-run",
                        f"{v['printed']:.2f} %", f"consistent: {n1}, {n3}" if ok else "inconsistent", ok,
                        f"maxima not printed: N1 >= {v['n1_min']:.3g} rad (initial pitch, mean error), "
                        f"yaw term {100 * v['Y'][0]:.2f}..{100 * v['Y'][1]:.2f} %"))
    rows.append(_constant_fit_row())
    return rows


def per_run_intervals(duration: float) -> list[dict]:
    """For every printed Table 3 row, the normalisers of Eq. 70 under the ``per-run`` rule
    that are consistent with its printed IATE, IAPE, IASA and CWPEI (the module's
    :func:`_table3_rows` has the argument), also as shape ratios ``max / mean``:

    * ``rho1 = N1 t / IATE``: the largest ``max(|theta|, |psi|)`` over the mean of
      ``|theta| + |psi|`` (at least ``n1_min t / IATE``, a hard bound);
    * ``rho3 = N3 t / IASA``: the largest yaw error over its mean (at least 1: a constant error).

    ``Y`` is the yaw term's interval (shared by a controller's rows), ``N1`` and ``rho1`` the
    balance normaliser's for that ``Y``; ``consistent`` is False when no ``Y`` fits every row.
    """
    w1, w2, w3 = paper.CWPEI_WEIGHTS
    t = duration
    n0 = max(abs(paper.SEC41_X0[0]), abs(paper.SEC41_X0[1]))
    out = []
    for ctrl in dict.fromkeys(c for _, c in paper.TABLE3):
        mine = [(e, v) for (e, c), v in paper.TABLE3.items() if c == ctrl]
        y_lo, y_hi = 0.0, min(w3, min(v[3] / 100 for _, v in mine))
        bounds = {}
        for e, (iate, iape, iasa, printed) in mine:
            B = w1 * iate / t + w2 * iape / t**2  # the balance terms are B / N1
            n1_min = max(n0, iate / (2 * t), iape / t**2)
            bounds[e] = (B, n1_min)
            y_lo = max(y_lo, printed / 100 - B / n1_min)
        ok = y_lo < y_hi
        for e, (iate, iape, iasa, printed) in mine:
            B, n1_min = bounds[e]
            c = printed / 100
            n1 = (B / (c - y_lo), B / (c - y_hi) if c > y_hi else math.inf)  # Y -> CWPEI: N1 unbounded
            out.append({"ctrl": ctrl, "exp": e, "printed": printed, "consistent": ok, "Y": (y_lo, y_hi), "B": B,
                        "n1_min": n1_min, "N1": n1, "rho1": (n1[0] * t / iate, n1[1] * t / iate), "rho1_bound": n1_min * t / iate,
                        "rho3": (w3 / y_hi, w3 / y_lo if y_lo > 0 else math.inf), "rho3_bound": 1.0})
    return out


def _constant_fit_row() -> Row:
    """Can any constant normalisers (N1, N3) and duration t give all 16 printed rows?

    With constants, Eq. 70 is linear in (IATE, IAPE, IASA) with nonnegative
    coefficients, so for any two rows ``CWPEI_i >= min_k(in_ik / in_jk) CWPEI_j``.
    The pair that violates this bound the most decides.
    """
    rows = list(paper.TABLE3.items())
    worst = None
    for (ki, vi) in rows:
        for (kj, vj) in rows:
            bound = min(a / b for a, b in zip(vi[:3], vj[:3])) * vj[3]
            if worst is None or bound / vi[3] > worst[0]:
                worst = (bound / vi[3], ki, kj, bound)
    ratio, (ei, ci), (ej, cj), bound = worst
    return Row("Table 3", "one constant (N1, N3, t) for all 16 printed rows", "16 printed CWPEI",
               f"{ci} exp. {ei} >= {bound:.1f} % (printed {paper.TABLE3[(ei, ci)][3]:.2f} %)", ratio <= 1,
               f"every input of {ci} exp. {ei} is at least {bound / paper.TABLE3[(ej, cj)][3]:.2f}x that of {cj} exp. {ej}, "
               "and with constants Eq. 70 is linear with nonnegative weights")


def _sec42_rows(m_printed: LinearModel) -> list[Row]:
    A2, B2 = paper.EQ39_A2, paper.EQ39_B2
    P, F = paper.SEC42_P, paper.SEC42_F
    Acl = A2 + B2 @ F
    omega = Acl.T @ P + P @ Acl
    rows = [
        Row("Sec. 4.2", "printed F, P = 1e5 I satisfy Eq. 65", "Omega < 0", f"max eig {np.max(np.linalg.eigvalsh(omega)):+.3g}",
            bool(np.max(np.linalg.eigvalsh(omega)) < 0), "on the printed Eq. 39"),
        Row("Sec. 4.2", "P = p I can satisfy Eq. 66 strictly", "yes (used)", f"Omega(1,1) = {omega[0, 0]:.3g} for every F",
            False, "B2's first row is zero, so (P B2 F)(1,1) = 0 and A2(1,1) = 0: Omega cannot be negative definite"),
    ]
    ev = np.linalg.eigvals(Acl)
    slow = float(np.max(ev.real))
    rows.append(Row("Sec. 4.2", "tracking-error poles of A2 + B2 F", "fast, no overshoot (Fig. 12)", _vec(np.sort(ev.real), 5), slow < -0.1,
                    f"slowest time constant {(-1 / slow if slow < 0 else float('inf')):.3g} s"))
    Ad, Bd = m_printed.A2d, m_printed.B2d
    rho = _rho(Ad + Bd @ F)
    rows.append(Row("Sec. 4.2", f"printed F at T = {m_printed.T:g} s", "works (implied)", f"spectral radius {rho:.4g}", rho < 1, "sampled-data loop on the printed Eq. 39"))
    rows.append(Row("Sec. 4.2", "B2^-1 and (P B2)^-1 exist", "used in Eqs. 59-66", f"rank B2 = {np.linalg.matrix_rank(B2)}", False,
                    "B2 = [[0, 0], [-k, k]]; we use b2 with u2 = v_r - v_l and the pseudo-inverse (docs/synthesis.md)"))
    return rows


def _text_rows() -> list[Row]:
    rows = [
        Row("Sec. 2.1", "steering input", "u2 = v_l - v_r", "u2 = v_r - v_l", False, "Eqs. 25 and 31 use v_r - v_l; we follow the equations"),
    ]
    for name, printed in paper.PER.items():
        vals = [v[3] for (e, c), v in paper.TABLE3.items() if c == name]
        per = (max(vals) - min(vals)) / max(vals)
        rows.append(Row("Eq. 71", f"Per {name} from Table 3's CWPEI", f"{printed:.2%}", f"{per:.2%}", abs(per - printed) < 5e-5,
                        f"over {len(vals)} printed CWPEI values"))
    rows += [_per_reference_row(name, printed) for name, printed in paper.PER.items()]
    nominal = {}
    for name, printed in paper.PER.items():
        mine = {e: v[3] for (e, c), v in paper.TABLE3.items() if c == name}
        nominal[name] = abs((max(mine.values()) - mine["1"]) / max(mine.values()) - printed) < 5e-5
    rows.append(Row("Eq. 71", "Per of every controller with experiment 1 as the reference", "4 printed Per",
                    f"reproduces {sum(nominal.values())} of {len(nominal)}", all(nominal.values()),
                    "(max CWPEI - CWPEI of exp. 1) / max CWPEI: the fluctuation from the nominal run reads every printed Per"))
    rows.append(Row("Sec. 4.1.3", "experiment 3 wheel mass", f"m = {paper.EXP3['m']} kg", "m = 0.051 kg (Table 1)", False, "experiment 3's text contradicts Table 1"))
    rows.append(Row("Sec. 4.1.3", "experiment 3 payload", f"M {paper.EXP3['M'][0]} -> {paper.EXP3['M'][1]} kg", "M = 0.703 kg (Table 1)", False, "docs/assumptions.md: how our experiment 3 applies the change"))
    rows.append(Row("Sec. 4.1.3", "experiment 3 height", f"H {paper.EXP3['H'][0]} -> {paper.EXP3['H'][1]} m", "H = 0.112 m (Table 1)", False, "docs/assumptions.md"))
    return rows


def _per_reference_row(name: str, printed: float) -> Row:
    """Which printed CWPEI the printed Per is measured from: Eq. 71 takes the minimum; a
    printed Per that another row reproduces (to its two decimals) took that row instead."""
    mine = {e: v[3] for (e, c), v in paper.TABLE3.items() if c == name}
    top = max(mine.values())
    low = min(mine, key=mine.get)
    fits = [e for e, v in mine.items() if abs((top - v) / top - printed) < 5e-5]
    ours = ", ".join(f"exp. {e} ({mine[e]:.2f} %)" for e in fits) or "no row"
    agrees = low in fits
    detail = (f"Eq. 71's minimum, exp. {low} ({mine[low]:.2f} %)" if agrees else
              f"Eq. 71's minimum is exp. {low} ({mine[low]:.2f} %), which gives {(top - mine[low]) / top:.2%}: "
              f"the printed Per is measured from {ours} instead")
    return Row("Eq. 71", f"Per {name}: the CWPEI it is measured from", f"{printed:.2%} (min over the 4 rows)",
               f"{ours} reproduces it" if fits else "no printed row reproduces it", agrees, detail)


def audit(robot: Robot) -> list[Row]:
    """All audit rows for a robot (the paper's numbers concern its Table 1 robot)."""
    m = linear_model(robot.plant, robot.T, "derived")
    m_printed = linear_model(robot.plant, robot.T, "printed")
    exp1 = load_scenario(resources.scenario("exp1"))  # the duration and the fixed normalisers of our runs
    return (
        _eq38_rows(m)
        + _eq39_rows(robot, m)
        + _table2_rows(robot, m)
        + _sec41_rows(robot, m)
        + _sec42_rows(m_printed)
        + _table3_rows(exp1.duration, exp1.n_pitch, exp1.n_yaw)
        + _text_rows()
    )


def format_audit(rows: list[Row]) -> str:
    """A fixed-width text table of the audit."""
    head = ("section", "item", "paper", "ours", "verdict", "by how much / why")
    table = [head] + [(r.section, r.item, r.paper, r.ours, r.verdict, r.detail) for r in rows]
    widths = [max(len(t[i]) for t in table) for i in range(5)]
    lines = []
    for t in table:
        lines.append("  ".join(t[i].ljust(widths[i]) for i in range(5)) + "  " + t[5])
    lines.insert(1, "-" * min(200, sum(widths) + 12 + 20))
    agree = sum(r.agrees for r in rows)
    lines.append(f"\n{agree} of {len(rows)} rows agree; {len(rows) - agree} differ")
    return "\n".join(lines)
