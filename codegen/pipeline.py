"""The synthesis stage of the pipeline: robot -> model -> designs -> checks at T."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twsbr.errors import SynthesisError, VerificationError
from twsbr.plant.model import LinearModel, linear_model
from twsbr.plant.robot import Robot

from twsbr.contract import Estimator, SensorCheck

from .observer import design_estimator
from .synth import DESIGNS, SOLVERS, Design
from .verify import Verdict, check, sensor_check

ALL_CONTROLLERS = tuple(DESIGNS)
STEERING_CONTROLLERS = tuple(n for n, spec in DESIGNS.items() if spec.subsystem == "steering")
BALANCE_CONTROLLERS = tuple(n for n in DESIGNS if n not in STEERING_CONTROLLERS)
# Which balance law holds the robot up while a steering law is checked: the first that passes.
STEERING_CHECK_BALANCE = ("lmi_smc", "lmi_smc_d", "dlqr")


@dataclass(frozen=True)
class Synthesis:
    robot: Robot
    model: LinearModel
    designs: dict[str, Design]
    checks: dict[str, Verdict]
    failed: dict[str, str]  # controllers whose design step itself failed, and why
    steering_check_balance: str | None  # name of the balance law used for steering checks
    estimator: Estimator
    sensor_checks: dict[str, SensorCheck]  # every design through the estimator, in sensor mode


def _validate_names(names) -> tuple[str, ...]:
    names = tuple(names) if names else ALL_CONTROLLERS
    for n in names:
        if n not in DESIGNS:
            raise SynthesisError(f"unknown controller {n!r}; expected one of {', '.join(DESIGNS)}")
    return names


def synthesize(robot: Robot, names=None, matrices: str | None = None, solvers: tuple[str, ...] | None = None) -> Synthesis:
    """Design and check controllers for a robot.

    Parameters
    ----------
    robot : Robot
    names : iterable of str, optional
        Controllers to design (default: all of :data:`ALL_CONTROLLERS`).
    matrices : {"derived", "printed"}, optional
        Override the robot file's ``[model] matrices``.
    solvers : tuple of str, optional
        The LMI solvers to try, in order (default: :data:`twsbr.codegen.synth.SOLVERS`).

    Raises
    ------
    SynthesisError
        For an unknown controller name.  A design that is infeasible is recorded
        in ``Synthesis.failed`` instead, so one bad design does not hide the rest.
    """
    names = _validate_names(names)
    if solvers:
        import cvxpy

        unknown = [s for s in solvers if s not in cvxpy.installed_solvers()]
        if unknown:
            raise SynthesisError(f"solver {unknown[0]!r} is not installed; expected one of {', '.join(cvxpy.installed_solvers())}")
    token = SOLVERS.set(tuple(solvers)) if solvers else None
    try:
        return _synthesize(robot, names, matrices)
    finally:
        if token is not None:
            SOLVERS.reset(token)


# a design or its check that fails numerically on an unusual (valid) robot is a failed design,
# reported as such, not a crash of the whole synthesis
NUMERIC = (SynthesisError, np.linalg.LinAlgError, ValueError, ArithmeticError)


def check_selection(robot: Robot) -> None:
    """Refuse a robot whose ``[firmware]`` pair names a controller synth does not design.

    Raises
    ------
    SynthesisError
        Naming the key, the value and the controllers of that subsystem.
    """
    fw = robot.firmware
    if fw.balance not in BALANCE_CONTROLLERS:
        raise SynthesisError(f"{robot.source}: [firmware] balance = {fw.balance!r}: synth designs no such balance controller; "
                             f"expected one of {', '.join(BALANCE_CONTROLLERS)}")
    if fw.steering != "none" and fw.steering not in STEERING_CONTROLLERS:
        raise SynthesisError(f"{robot.source}: [firmware] steering = {fw.steering!r}: synth designs no such steering "
                             f"controller; expected one of {', '.join(STEERING_CONTROLLERS)} or 'none'")


def _synthesize(robot: Robot, names: tuple[str, ...], matrices: str | None) -> Synthesis:
    check_selection(robot)
    model = linear_model(robot.plant, robot.T, matrices or robot.matrices)
    try:
        estimator = design_estimator(robot)
    except SynthesisError as exc:
        raise SynthesisError(f"{robot.source}: {exc}") from None
    wanted = list(names)
    if any(n in STEERING_CONTROLLERS for n in names):
        wanted += [n for n in STEERING_CHECK_BALANCE if n not in wanted]
    designs: dict[str, Design] = {}
    checks: dict[str, Verdict] = {}
    failed: dict[str, str] = {}

    def design(name: str) -> bool:
        spec = DESIGNS[name]
        try:
            d = spec.function(model, robot.design[spec.table])
        except NUMERIC as exc:
            failed[name] = str(exc) if isinstance(exc, SynthesisError) else f"{type(exc).__name__}: {exc}"
            return False
        cert = d.certificate
        if cert is not None and not cert.holds:
            failed[name] = (
                f"the solver's solution violates {cert.inequality}: largest eigenvalue {cert.max_eig:.3g}, "
                f"smallest eigenvalue of P {cert.P_min_eig:.3g}"
            )
            return False
        designs[name] = d
        return True

    def checked(name: str, balance=None) -> None:
        try:
            checks[name] = check(designs[name], model, robot, balance)
        except NUMERIC as exc:
            del designs[name]
            failed[name] = f"its check at T failed numerically: {type(exc).__name__}: {exc}"

    for name in [n for n in wanted if n in BALANCE_CONTROLLERS]:
        if design(name):
            checked(name)
    holder = next((n for n in STEERING_CHECK_BALANCE if n in checks and checks[n].stable_at_T), None)
    for name in [n for n in names if n in STEERING_CONTROLLERS]:
        if not design(name):
            continue
        if holder is None:
            raise VerificationError(
                f"cannot check {name}: none of {', '.join(STEERING_CHECK_BALANCE)} balances the robot at T"
            )
        checked(name, designs[holder].law)
    keep = [n for n in ALL_CONTROLLERS if n in names and n in designs]
    sensor = {}
    for n in keep:
        law = designs[n].law
        try:
            sensor[n] = sensor_check(robot, estimator, law, designs[holder].law if designs[n].subsystem == "steering" else None)
        except NUMERIC as exc:
            sensor[n] = SensorCheck(estimator.kind, None, False, (f"its sensor-mode check failed numerically: "
                                                                   f"{type(exc).__name__}: {exc}",), None)
    return Synthesis(
        robot,
        model,
        {n: designs[n] for n in keep},
        {n: checks[n] for n in keep},
        {n: failed[n] for n in ALL_CONTROLLERS if n in names and n in failed},
        holder if any(n in STEERING_CONTROLLERS for n in names) else None,
        estimator,
        sensor,
    )


def require_stable(syn: Synthesis, names, force: bool = False) -> None:
    """Refuse controllers that fail their check at T, unless ``force``.

    Raises
    ------
    SynthesisError
        If a requested controller could not be designed at all.
    VerificationError
        Naming each failing controller, why it failed, and the variants that pass.
    """
    missing = [n for n in names if n in syn.failed]
    if missing:
        raise SynthesisError("; ".join(f"{n}: {syn.failed[n]}" for n in missing))
    if force:
        return
    bad = [n for n in names if not syn.checks[n].stable_at_T]
    if bad:
        families = {syn.designs[n].family for n in bad}
        siblings = [n for n, spec in DESIGNS.items() if n not in syn.designs and spec.family in families]
        others = synthesize(syn.robot, siblings, syn.model.source) if siblings else None
        ok = [n for n, c in syn.checks.items() if c.stable_at_T]
        ok += [n for n, c in (others.checks.items() if others else ()) if c.stable_at_T]
        lines = [f"{n}: {'; '.join(syn.checks[n].reasons)}" for n in bad]
        raise VerificationError(
            f"{len(bad)} controller(s) fail at T = {syn.robot.T:g} s:\n  "
            + "\n  ".join(lines)
            + f"\n  variants of the same family that work at T: {', '.join(ok) or 'none'}"
            + "\n  (--force emits them anyway)"
        )
