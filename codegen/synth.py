"""Controller synthesis: LMI-SMC, steering LMI-SMC, PP, LQR/dLQR, LMI-H-infinity.

Each ``design_*`` function takes the linear model and one design table of the
robot file and returns a frozen :class:`Design`: the paper's quantities
(``params``), the implementable :class:`~twsbr.contract.Law` and, for LMI designs,
an :class:`~twsbr.contract.LmiCertificate` recomputed in numpy from the solution
(never the solver's own claim).  The mathematics of every design, including the principled
replacement of the paper's ``B2^-1`` and ``(P B2)^-1`` (B2 has rank 1), is in
docs/synthesis.md.
"""

from __future__ import annotations

import contextvars
import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import control
import cvxpy as cp
import numpy as np

from twsbr.contract import Law, LmiCertificate
from twsbr.errors import SynthesisError
from twsbr.plant.model import LinearModel

# the solvers an LMI is handed to, in order, until one returns a feasible solution (``synth --solver``)
SOLVERS: contextvars.ContextVar[tuple[str, ...]] = contextvars.ContextVar("SOLVERS", default=("CLARABEL", "SCS"))


@dataclass(frozen=True)
class Design:
    """A synthesised controller before verification."""

    name: str
    family: str  # pp | lqr | lmi_hinf | lmi_smc | steering
    subsystem: str  # balance | steering
    discrete: bool  # designed on the ZOH model at T
    params: dict[str, Any]  # design parameters and the paper's matrices (P, K, M, F, ...)
    law: Law
    certificate: LmiCertificate | None = None
    notes: tuple[str, ...] = field(default=())


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------
def _sym(expr):
    return (expr + expr.T) / 2


def _solve(problem: cp.Problem, what: str) -> None:
    """Solve with the first solver of :data:`SOLVERS` that returns a solution; "inaccurate"
    ones are accepted because the certificate is recomputed in numpy and checked anyway."""
    tried = []
    for solver in SOLVERS.get():
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                problem.solve(solver=solver)
        except cp.error.SolverError as exc:
            tried.append(f"{solver} failed ({str(exc).splitlines()[0]})")
            continue
        if problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return
        tried.append(f"{solver}: {problem.status}")
    raise SynthesisError(f"{what}: no feasible solution ({'; '.join(tried)}); try other solvers with --solver "
                         f"(installed: {', '.join(cp.installed_solvers())})")


def _max_eig(M: np.ndarray) -> float:
    return float(np.max(np.linalg.eigvalsh((M + M.T) / 2)))


def _min_eig(M: np.ndarray) -> float:
    return float(np.min(np.linalg.eigvalsh((M + M.T) / 2)))


def _row(K: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(K, dtype=float).ravel())


def _linear_law(subsystem: str, K: np.ndarray, ff: tuple[float, ...] = ()) -> Law:
    n = np.asarray(K).size
    return Law(subsystem, _row(K), (0.0,) * n, 0.0, "none", 1.0, ff)


def _decay_lmi_continuous(A, b, alpha, margin, what):
    """Find X > 0, L with A X + X A' - b L - L' b' + 2 alpha X < 0 (condition number of X minimised).

    Returns ``(X, L)``; the closed loop ``A - b K`` with ``K = L X^-1`` has every
    eigenvalue left of ``-alpha``.
    """
    n = A.shape[0]
    X = cp.Variable((n, n), symmetric=True)
    L = cp.Variable((1, n))
    kappa = cp.Variable()
    lmi = A @ X + X @ A.T - b @ L - L.T @ b.T + 2 * alpha * X
    cons = [X >> np.eye(n), X << kappa * np.eye(n), _sym(lmi) << -margin * np.eye(n)]
    _solve(cp.Problem(cp.Minimize(kappa), cons), what)
    return X.value, L.value


def _decay_lmi_discrete(Ad, bd, radius, margin, what):
    """Find X > 0, L with [[r X, (Ad X - bd L)'], [Ad X - bd L, r X]] > 0.

    Equivalent to ``(Ad - bd K)' P (Ad - bd K) < r^2 P`` with ``P = X^-1``,
    ``K = L X^-1``: every closed-loop eigenvalue inside the circle of radius r.
    """
    n = Ad.shape[0]
    X = cp.Variable((n, n), symmetric=True)
    L = cp.Variable((1, n))
    kappa = cp.Variable()
    acl = Ad @ X - bd @ L
    big = cp.bmat([[radius * X, acl.T], [acl, radius * X]])
    cons = [X >> np.eye(n), X << kappa * np.eye(n), _sym(big) >> margin * np.eye(2 * n)]
    _solve(cp.Problem(cp.Minimize(kappa), cons), what)
    return X.value, L.value


def _discrete_certificate(Ad, bd, X, L, radius) -> float:
    acl = Ad @ X - bd @ L
    big = np.block([[radius * X, acl.T], [acl, radius * X]])
    return -_min_eig(big)


# --------------------------------------------------------------------------
# balance: LMI-SMC (Eqs. 40-57) and its discrete-time variant
# --------------------------------------------------------------------------
def design_lmi_smc(model: LinearModel, p: dict[str, Any]) -> Design:
    """Continuous-time LMI-SMC of Eqs. 40-57.

    Solves Eq. 56 with a decay rate: ``A1 X + X A1' - b1 L - L' b1' + 2 alpha X < 0``,
    ``X > 0``; ``P = X^-1`` scaled so that ``b1' P b1 = bPb`` (the design parameter,
    default 1), ``K = L X^-1``.  The LMI fixes P only up to a positive factor; the
    factor scales ``s`` and so sets what the boundary layer ``Delta`` means: the
    layer's closed-loop pole is ``(bPb delta_f + eps0) / Delta`` (docs/synthesis.md).
    Law: ``u1 = u_eq + u_n`` with ``u_eq = -(b1'Pb1)^-1 b1'PA1 x`` (Eq. 42) and
    ``u_n = -(b1'Pb1)^-1 (|b1'Pb1| delta_f + eps0) sw(s)``, ``s = b1' P x`` (Eq. 43).
    """
    A, b = model.A1, model.b1
    X, L = _decay_lmi_continuous(A, b, p["alpha"], p["margin"], "LMI-SMC (Eq. 56)")
    P = np.linalg.inv(X)
    K = L @ P
    lmi = A @ X + X @ A.T - b @ L - L.T @ b.T + 2 * p["alpha"] * X
    scale = float((b.T @ P @ b)[0, 0])
    P = P / scale * p["bPb"]
    bPb = float((b.T @ P @ b)[0, 0])
    c = b.T @ P
    K_eq = c @ A / bPb
    kappa = (abs(bPb) * p["delta_f"] + p["eps0"]) / bPb
    cert = LmiCertificate(
        _max_eig(lmi),
        _min_eig(P),
        "A1 X + X A1' - b1 L - L' b1' + 2 alpha X < 0 (Eq. 56 with decay rate)",
    )
    params = {
        "P": P.tolist(),
        "K": _row(K),
        "K_eq": _row(K_eq),
        "bPb": bPb,
        "delta_f": p["delta_f"],
        "eps0": p["eps0"],
        "Delta": p["Delta"],
        "switching": p["switching"],
        "alpha": p["alpha"],
        "margin": p["margin"],
    }
    law = Law("balance", _row(K_eq), _row(c), kappa, p["switching"], p["Delta"])
    return Design("lmi_smc", "lmi_smc", "balance", False, params, law, cert)


def design_lmi_smc_d(model: LinearModel, p: dict[str, Any]) -> Design:
    """Discrete-time LMI-SMC on the ZOH model (docs/synthesis.md).

    Discrete LMI with radius ``r = exp(-alpha T)`` gives ``P``; ``s = b1d' P x`` with
    ``P`` scaled so that ``b1d' P b1d = T``.  The equivalent control of the ZOH model
    plus Gao's reaching law ``s[k+1] = (1 - qT) s[k] - (delta_f + eps0) T sw(s[k])``::

        u1 = -(b1d'Pb1d)^-1 [ b1d'P A1d x - (1 - qT) s + (delta_f + eps0) T sw(s) ]
    """
    T = model.T
    Ad, bd = model.A1d, model.b1d
    r = math.exp(-p["alpha"] * T)
    if not 0 < 1 - p["q"] * T < 1:
        raise SynthesisError(f"[lmi_smc_d] q = {p['q']}: expected 0 < q T < 1 (q < {1 / T:g} 1/s)")
    X, L = _decay_lmi_discrete(Ad, bd, r, p["margin"], "discrete LMI-SMC")
    P = np.linalg.inv(X)
    K = L @ P
    cert_val = _discrete_certificate(Ad, bd, X, L, r)
    P = P * (T / float((bd.T @ P @ bd)[0, 0]))
    bPb = float((bd.T @ P @ bd)[0, 0])
    c = bd.T @ P
    K_lin = (c @ Ad - (1 - p["q"] * T) * c) / bPb
    kappa = (p["delta_f"] + p["eps0"]) * T / bPb
    cert = LmiCertificate(
        cert_val,
        _min_eig(P),
        "-[[r X, (A1d X - b1d L)'], [A1d X - b1d L, r X]] < 0, r = exp(-alpha T)",
    )
    params = {
        "P": P.tolist(),
        "K": _row(K),
        "bPb": bPb,
        "delta_f": p["delta_f"],
        "eps0": p["eps0"],
        "q": p["q"],
        "radius": r,
        "Delta": p["Delta"],
        "switching": p["switching"],
        "alpha": p["alpha"],
        "margin": p["margin"],
    }
    law = Law("balance", _row(K_lin), _row(c), kappa, p["switching"], p["Delta"])
    return Design("lmi_smc_d", "lmi_smc", "balance", True, params, law, cert)


# --------------------------------------------------------------------------
# steering: LMI-SMC tracking (Eqs. 58-66), principled for rank-1 B2
# --------------------------------------------------------------------------
def _feedforward(model: LinearModel) -> tuple[float, float, float]:
    """``u_r = b2^+ (dx_r - A2 x_r)`` as coefficients on ``[phi_r, dphi_r, ddphi_r]``.

    For a consistent reference ``x_r = [phi_r, dphi_r]`` the vector ``dx_r - A2 x_r``
    is ``[0, ddphi_r - a21 phi_r - a22 dphi_r]``: it lies in the range of ``b2``, so
    the pseudo-inverse cancels it exactly.
    """
    A2, b2 = model.A2, model.b2
    if abs(A2[0, 0]) > 0 or abs(A2[0, 1] - 1.0) > 0 or b2[0, 0] != 0:
        raise SynthesisError("steering model: expected A2 = [[0, 1], [a21, a22]] and b2 = [0, b]")
    g = float(b2[1, 0])
    return (-float(A2[1, 0]) / g, -float(A2[1, 1]) / g, 1.0 / g)


def design_steering(model: LinearModel, p: dict[str, Any]) -> Design:
    """Steering tracking LMI-SMC, the rank-1 version of Eqs. 58-66.

    With ``z = x2 - x_r``: ``u2 = F z + u_r + u_s``, ``u_r = b2^+ (dx_r - A2 x_r)``,
    ``u_s = -eta_u sw(sigma)``, ``sigma = b2' P z``, ``eta_u = eta / |b2[1]|``.
    The LMI (Eq. 65 after the change of variables ``X = P^-1``, ``Y = F X``, which
    needs no inverse of B2)::

        A2 X + X A2' + b2 Y + Y' b2' + 2 alpha X < 0,   X > 0

    V = z'Pz gives dV/dt <= z' Omega z + 2 sigma (u_s + d_u) < 0 for any matched
    disturbance ``d = b2 d_u`` with ``|d_u| <= eta_u`` (docs/synthesis.md).
    """
    A2, b2 = model.A2, model.b2
    X, L = _decay_lmi_continuous(A2, -b2, p["alpha"], p["margin"], "steering LMI (Eq. 66)")
    Y = L  # A2 X + X A2' - (-b2) L - ... : the helper's "-b L" is "+b2 Y" here
    P = np.linalg.inv(X)
    F = Y @ P
    lmi = A2 @ X + X @ A2.T + b2 @ Y + Y.T @ b2.T + 2 * p["alpha"] * X
    P = P / float((b2.T @ P @ b2)[0, 0])
    c = b2.T @ P
    M = P @ b2 @ F
    eta_u = p["eta"] / abs(float(b2[1, 0]))
    cert = LmiCertificate(_max_eig(lmi), _min_eig(P), "A2 X + X A2' + b2 Y + Y' b2' + 2 alpha X < 0 (Eq. 66)")
    params = {
        "P": P.tolist(),
        "M": M.tolist(),
        "F": _row(F),
        "eta": p["eta"],
        "eta_u": eta_u,
        "Delta": p["Delta"],
        "switching": p["switching"],
        "alpha": p["alpha"],
        "margin": p["margin"],
    }
    law = Law("steering", _row(-F), _row(c), eta_u, p["switching"], p["Delta"], _feedforward(model))
    return Design("steering", "steering", "steering", False, params, law, cert)


def design_steering_d(model: LinearModel, p: dict[str, Any]) -> Design:
    """Discrete-time steering SMC: ZOH equivalent control plus a Gao reaching law.

    ``sigma = b2d' P z`` (``b2d' P b2d = T``), with the continuous feedforward ``u_r``::

        u2 = u_r - (b2d'Pb2d)^-1 [ b2d'P A2d z - (1 - qT) sigma + eta_u T sw(sigma) ]
    """
    T = model.T
    Ad, bd = model.A2d, model.b2d
    if not 0 < 1 - p["q"] * T < 1:
        raise SynthesisError(f"[steering_d] q = {p['q']}: expected 0 < q T < 1 (q < {1 / T:g} 1/s)")
    r = math.exp(-p["alpha"] * T)
    X, L = _decay_lmi_discrete(Ad, bd, r, p["margin"], "discrete steering LMI")
    P = np.linalg.inv(X)
    cert_val = _discrete_certificate(Ad, bd, X, L, r)
    P = P * (T / float((bd.T @ P @ bd)[0, 0]))
    bPb = float((bd.T @ P @ bd)[0, 0])
    c = bd.T @ P
    K_lin = (c @ Ad - (1 - p["q"] * T) * c) / bPb
    eta_u = p["eta"] / abs(float(model.b2[1, 0]))
    cert = LmiCertificate(cert_val, _min_eig(P), "-[[r X, (A2d X - b2d L)'], [A2d X - b2d L, r X]] < 0")
    params = {
        "P": P.tolist(),
        "M": (P @ bd @ -K_lin).tolist(),
        "F": _row(-K_lin),
        "eta": p["eta"],
        "eta_u": eta_u,
        "q": p["q"],
        "radius": r,
        "Delta": p["Delta"],
        "switching": p["switching"],
        "alpha": p["alpha"],
        "margin": p["margin"],
    }
    law = Law("steering", _row(K_lin), _row(c), eta_u * T / bPb, p["switching"], p["Delta"], _feedforward(model))
    return Design("steering_d", "steering", "steering", True, params, law, cert)


# --------------------------------------------------------------------------
# balance baselines
# --------------------------------------------------------------------------
def design_pp(model: LinearModel, p: dict[str, Any]) -> Design:
    """Pole placement of ``A1 - b1 K`` at the poles of Table 2."""
    poles = np.array(p["poles"])
    K = control.place(model.A1, model.b1, poles)
    params = {"poles": [[z.real, z.imag] for z in poles], "K": _row(K)}
    return Design("pp", "pp", "balance", False, params, _linear_law("balance", K))


def design_pp_d(model: LinearModel, p: dict[str, Any]) -> Design:
    """Pole placement of ``A1d - b1d K`` at ``exp(p T)`` for the poles of Table 2."""
    poles = np.array(p["poles"])
    K = control.place(model.A1d, model.b1d, np.exp(poles * model.T))
    params = {"poles": [[z.real, z.imag] for z in poles], "K": _row(K)}
    return Design("pp_d", "pp", "balance", True, params, _linear_law("balance", K))


def design_lqr(model: LinearModel, p: dict[str, Any]) -> Design:
    """Continuous LQR with Table 2's weights."""
    K, _, _ = control.lqr(model.A1, model.b1, np.diag(p["Q"]), np.array([[p["R"]]]))
    params = {"Q": list(p["Q"]), "R": p["R"], "K": _row(K)}
    return Design("lqr", "lqr", "balance", False, params, _linear_law("balance", K))


def design_dlqr(model: LinearModel, p: dict[str, Any]) -> Design:
    """Discrete LQR on the ZOH model (per-sample weights Q, R)."""
    K, _, _ = control.dlqr(model.A1d, model.b1d, np.diag(p["Q"]), np.array([[p["R"]]]))
    params = {"Q": list(p["Q"]), "R": p["R"], "K": _row(K)}
    return Design("dlqr", "lqr", "balance", True, params, _linear_law("balance", K))


def _effort_bound(X, L):
    """``[[X, L'], [L, t]] >= 0``: ``t >= K X K'``, the largest ``u1^2`` on the ellipsoid ``x' X^-1 x <= 1``."""
    t = cp.Variable()
    return t, cp.bmat([[X, L.T], [L, cp.reshape(t, (1, 1), order="C")]]) >> 0


def _hinf_blocks_continuous(A, b, Cz, X, L, gamma, lib, T):
    nz = Cz.shape[0]
    z = np.zeros
    return lib(
        [
            [A @ X + X @ A.T - b @ L - L.T @ b.T, b, (Cz @ X).T],
            [b.T, -gamma * np.eye(1), z((1, nz))],
            [Cz @ X, z((nz, 1)), -gamma * np.eye(nz)],
        ]
    )


def _hinf_blocks_discrete(Ad, bd, Cz, X, L, gamma, lib, T):
    # w -> w / sqrt(T), z -> z sqrt(T) leaves the norm unchanged; without it the
    # disturbance column (~T b) is so small that the solver cannot resolve X.
    n, nz = Ad.shape[0], Cz.shape[0]
    z = np.zeros
    acl = Ad @ X - bd @ L
    bw = bd / math.sqrt(T)
    cx = math.sqrt(T) * Cz @ X
    return lib(
        [
            [X, acl, bw, z((n, nz))],
            [acl.T, X, z((n, 1)), cx.T],
            [bw.T, z((1, n)), gamma * np.eye(1), z((1, nz))],
            [z((nz, n)), cx, z((nz, 1)), gamma * np.eye(nz)],
        ]
    )


def _design_hinf(model: LinearModel, p: dict[str, Any], discrete: bool, subsystem: str = "balance") -> Design:
    if subsystem == "balance":
        A, b = (model.A1d, model.b1d) if discrete else (model.A1, model.b1)
    else:
        A, b = (model.A2d, model.b2d) if discrete else (model.A2, model.b2)
    n = A.shape[0]
    Cz = np.diag(p["q"])
    gamma = p["rho"]
    blocks = _hinf_blocks_discrete if discrete else _hinf_blocks_continuous
    X = cp.Variable((n, n), symmetric=True)
    L = cp.Variable((1, n))
    t, effort = _effort_bound(X, L)
    big = blocks(A, b, Cz, X, L, gamma, cp.bmat, model.T)
    eps = 1e-5 * max(1.0, gamma)
    size = big.shape[0]
    brl = _sym(big) >> eps * np.eye(size) if discrete else _sym(big) << -eps * np.eye(size)
    what = ("discrete " if discrete else "") + f"LMI-H-infinity at gamma = rho = {gamma:g}"
    _solve(cp.Problem(cp.Minimize(t), [X >> eps * np.eye(n), brl, effort]), what)
    Xv, Lv = X.value, L.value
    K = Lv @ np.linalg.inv(Xv)
    value = blocks(A, b, Cz, Xv, Lv, gamma, np.block, model.T)
    worst = -_min_eig(value) if discrete else _max_eig(value)
    cert = LmiCertificate(worst, _min_eig(np.linalg.inv(Xv)), ("discrete" if discrete else "continuous") + " bounded real lemma at gamma = rho")
    params = {"q": list(p["q"]), "rho": gamma, "K": _row(K), "P": np.linalg.inv(Xv).tolist(), "effort_bound": float(t.value)}
    if subsystem == "steering":
        return Design("steering_hinf", "lmi_hinf", "steering", discrete, params, _linear_law("steering", K, _feedforward(model)), cert)
    name = "lmi_hinf_d" if discrete else "lmi_hinf"
    return Design(name, "lmi_hinf", "balance", discrete, params, _linear_law("balance", K), cert)


def design_lmi_hinf(model: LinearModel, p: dict[str, Any]) -> Design:
    """State-feedback H-infinity by the bounded real lemma (docs/synthesis.md).

    Plant ``dx = A1 x + b1 (u1 + w)`` (matched disturbance), performance output
    ``z = diag(q) x``, ``u1 = -K x``, ``K = L X^-1``.  The paper's ``rho`` is read as
    the attenuation level gamma.  Among all X > 0, L with::

        [[A1 X + X A1' - b1 L - L' b1',  b1,      X diag(q)],
         [b1',                          -gamma,   0        ],
         [diag(q) X,                     0,      -gamma I  ]] < 0

    (closed-loop H-infinity norm from w to z below gamma) take the one minimising
    ``t >= K X K'``, the largest control effort on the Lyapunov ellipsoid.  Minimising
    gamma instead drives K to infinity (the disturbance is matched), so gamma is fixed.
    """
    return _design_hinf(model, p, discrete=False)


def design_lmi_hinf_d(model: LinearModel, p: dict[str, Any]) -> Design:
    """Discrete-time version of :func:`design_lmi_hinf` on the ZOH model::

        [[X,                A1d X - b1d L,  b1d,    0        ],
         [(A1d X - b1d L)', X,              0,      X diag(q)],
         [b1d',             0,              gamma,  0        ],
         [0,                diag(q) X,      0,      gamma I  ]] > 0
    """
    return _design_hinf(model, p, discrete=True)


def design_steering_pp(model: LinearModel, p: dict[str, Any]) -> Design:
    """Yaw tracking baseline: ``u2 = -K z + u_r`` with ``A2 - b2 K`` at the given poles."""
    poles = np.array(p["poles"])
    K = control.place(model.A2, model.b2, poles)
    params = {"poles": [[z.real, z.imag] for z in poles], "K": _row(K)}
    return Design("steering_pp", "pp", "steering", False, params, _linear_law("steering", K, _feedforward(model)))


def design_steering_lqr(model: LinearModel, p: dict[str, Any]) -> Design:
    """Yaw tracking baseline: continuous LQR on the tracking error, ``u2 = -K z + u_r``."""
    K, _, _ = control.lqr(model.A2, model.b2, np.diag(p["Q"]), np.array([[p["R"]]]))
    params = {"Q": list(p["Q"]), "R": p["R"], "K": _row(K)}
    return Design("steering_lqr", "lqr", "steering", False, params, _linear_law("steering", K, _feedforward(model)))


def design_steering_hinf(model: LinearModel, p: dict[str, Any]) -> Design:
    """Yaw tracking baseline: the LMI-H-infinity of :func:`design_lmi_hinf` on the
    steering subsystem (matched yaw disturbance, z = diag(q) z), ``u2 = -K z + u_r``."""
    return _design_hinf(model, p, discrete=False, subsystem="steering")


@dataclass(frozen=True)
class DesignSpec:
    """How to make one named controller: its design function, robot table and family.
    ``box``: designed over the robot's [uncertainty] (codegen/robust.py), not at the point."""

    function: Any
    table: str
    family: str
    subsystem: str = "balance"
    box: bool = False


DESIGNS: dict[str, DesignSpec] = {
    "lmi_smc": DesignSpec(design_lmi_smc, "lmi_smc", "lmi_smc"),
    "lmi_smc_d": DesignSpec(design_lmi_smc_d, "lmi_smc_d", "lmi_smc"),
    # over the box: codegen/robust.py designs it (from the robot, not the model)
    "lmi_smc_r": DesignSpec(None, "lmi_smc_r", "lmi_smc", "balance", box=True),
    "pp": DesignSpec(design_pp, "pole_placement", "pp"),
    "pp_d": DesignSpec(design_pp_d, "pole_placement", "pp"),
    "lqr": DesignSpec(design_lqr, "lqr", "lqr"),
    "dlqr": DesignSpec(design_dlqr, "dlqr", "lqr"),
    "lmi_hinf": DesignSpec(design_lmi_hinf, "lmi_hinf", "lmi_hinf"),
    "lmi_hinf_d": DesignSpec(design_lmi_hinf_d, "lmi_hinf", "lmi_hinf"),
    "steering": DesignSpec(design_steering, "steering", "steering", "steering"),
    "steering_d": DesignSpec(design_steering_d, "steering_d", "steering", "steering"),
    "steering_r": DesignSpec(None, "steering_r", "steering", "steering", box=True),
    "steering_pp": DesignSpec(design_steering_pp, "steering_pp", "pp", "steering"),
    "steering_lqr": DesignSpec(design_steering_lqr, "steering_lqr", "lqr", "steering"),
    "steering_hinf": DesignSpec(design_steering_hinf, "steering_hinf", "lmi_hinf", "steering"),
}
