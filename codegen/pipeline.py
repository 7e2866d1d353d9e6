"""The synthesis stage of the pipeline: robot -> model -> designs -> checks at T."""

from __future__ import annotations

from dataclasses import dataclass

from twsbr.errors import SynthesisError, VerificationError
from twsbr.plant.model import LinearModel, linear_model
from twsbr.plant.robot import Robot

from .synth import DESIGNS, Design
from .verify import Verdict, check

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


def _validate_names(names) -> tuple[str, ...]:
    names = tuple(names) if names else ALL_CONTROLLERS
    for n in names:
        if n not in DESIGNS:
            raise SynthesisError(f"unknown controller {n!r}; expected one of {', '.join(DESIGNS)}")
    return names


def synthesize(robot: Robot, names=None, matrices: str | None = None) -> Synthesis:
    """Design and check controllers for a robot.

    Parameters
    ----------
    robot : Robot
    names : iterable of str, optional
        Controllers to design (default: all of :data:`ALL_CONTROLLERS`).
    matrices : {"derived", "printed"}, optional
        Override the robot file's ``[model] matrices``.

    Raises
    ------
    SynthesisError
        For an unknown controller name.  A design that is infeasible is recorded
        in ``Synthesis.failed`` instead, so one bad design does not hide the rest.
    """
    names = _validate_names(names)
    model = linear_model(robot.plant, robot.T, matrices or robot.matrices)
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
        except SynthesisError as exc:
            failed[name] = str(exc)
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

    for name in [n for n in wanted if n in BALANCE_CONTROLLERS]:
        if design(name):
            checks[name] = check(designs[name], model, robot)
    holder = next((n for n in STEERING_CHECK_BALANCE if n in checks and checks[n].stable_at_T), None)
    for name in [n for n in names if n in STEERING_CONTROLLERS]:
        if not design(name):
            continue
        if holder is None:
            raise VerificationError(
                f"cannot check {name}: none of {', '.join(STEERING_CHECK_BALANCE)} balances the robot at T"
            )
        checks[name] = check(designs[name], model, robot, designs[holder].law)
    keep = [n for n in ALL_CONTROLLERS if n in names and n in designs]
    return Synthesis(
        robot,
        model,
        {n: designs[n] for n in keep},
        {n: checks[n] for n in keep},
        {n: failed[n] for n in ALL_CONTROLLERS if n in names and n in failed},
        holder if any(n in STEERING_CONTROLLERS for n in names) else None,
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
