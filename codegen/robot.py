"""Robot files: TOML in, frozen, validated dataclasses out.

A robot file holds the physical parameters of Table 1 of the paper (``[plant]``,
SI units, the paper's symbols as keys), the sample period, the actuator, the
design parameters of each controller (defaults are the paper's Table 2 and
section 4) and the fixed-point operating envelope.  Only ``[plant]`` is
required; every other table falls back to its documented defaults key by key.

Every problem is reported as :class:`~codegen.errors.RobotFileError` naming the
file, the table, the key, what was found and what was expected.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from .errors import RobotFileError

SWITCHING_FUNCTIONS = ("sgn", "sat", "tanh", "cont")
MODEL_MATRICES = ("derived", "printed")

DEFAULT_ROBOT = Path(__file__).resolve().parent.parent / "robots" / "paper.toml"


# --------------------------------------------------------------------------
# Field rules
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class _Field:
    """One key of a table: its meaning, default and validity rule."""

    what: str
    default: Any = None  # None: required
    rule: str = "any"  # see _check: text, positive, nonnegative, any, int_positive, choice, list_*, poles
    choices: tuple[str, ...] = ()
    length: int = 0


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check(where: str, key: str, field: _Field, value: Any) -> Any:
    """Validate one value against its rule and return it normalised."""

    def fail(expected: str) -> RobotFileError:
        return RobotFileError(f"{where} {key} = {value!r}: expected {expected} ({field.what})")

    rule = field.rule
    if rule == "text":
        if not isinstance(value, str):
            raise fail("a string")
        return value
    if rule in ("positive", "nonnegative", "any"):
        if not _is_number(value) or not math.isfinite(value):
            raise fail("a finite number")
        value = float(value)
        if rule == "positive" and value <= 0:
            raise fail("a value > 0")
        if rule == "nonnegative" and value < 0:
            raise fail("a value >= 0")
        return value
    if rule == "int_positive":
        if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
            raise fail("an integer > 0")
        return value
    if rule == "choice":
        if value not in field.choices:
            raise fail("one of " + ", ".join(repr(c) for c in field.choices))
        return value
    if rule in ("list_positive", "list_nonnegative", "list_any"):
        ok = isinstance(value, list) and len(value) == field.length
        ok = ok and all(_is_number(v) and math.isfinite(v) for v in value)
        if ok and rule == "list_positive":
            ok = all(v > 0 for v in value)
        if ok and rule == "list_nonnegative":
            ok = all(v >= 0 for v in value)
        if not ok:
            sign = {"list_positive": " > 0", "list_nonnegative": " >= 0"}.get(rule, "")
            raise fail(f"a list of {field.length} finite numbers{sign}")
        return tuple(float(v) for v in value)
    if rule == "poles":
        ok = isinstance(value, list) and len(value) == field.length
        ok = ok and all(
            isinstance(p, list) and len(p) == 2 and all(_is_number(c) for c in p) for p in value
        )
        if not ok:
            raise fail(f"a list of {field.length} [re, im] pairs")
        poles = [complex(float(p[0]), float(p[1])) for p in value]
        if any(p.real >= 0 for p in poles):
            raise fail("poles with negative real parts")
        for p in poles:
            if p.imag != 0 and not any(abs(q - p.conjugate()) < 1e-12 for q in poles):
                raise fail("complex poles in conjugate pairs")
        return tuple(poles)
    raise AssertionError(f"unknown rule {rule}")  # pragma: no cover - schema bug


# --------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------
PLANT_FIELDS: dict[str, _Field] = {
    "g": _Field("gravity acceleration, m/s^2", rule="positive"),
    "m": _Field("wheel mass, kg", rule="positive"),
    "R": _Field("wheel radius, m", rule="positive"),
    "M": _Field("body mass, kg", rule="positive"),
    "W": _Field("body width, m", rule="positive"),
    "D": _Field("body depth, m", rule="positive"),
    "H": _Field("body height, m", rule="positive"),
    "Jm": _Field("DC motor inertia moment, kg m^2", rule="nonnegative"),
    "Rm": _Field("DC motor resistance, ohm", rule="positive"),
    "Kb": _Field("DC motor back-EMF constant, V s/rad", rule="positive"),
    "Kt": _Field("DC motor torque constant, N m/A", rule="positive"),
    "n": _Field("gear ratio", rule="positive"),
    "fm": _Field("friction coefficient between body and DC motor", rule="nonnegative"),
    "fw": _Field("friction coefficient between wheel and floor", rule="nonnegative"),
}

TABLES: dict[str, dict[str, _Field]] = {
    "robot": {
        "name": _Field("robot name", "robot", "text"),
        "description": _Field("free text", "", "text"),
    },
    "plant": PLANT_FIELDS,
    "sampling": {"T": _Field("controller sample period, s", default=0.01, rule="positive")},
    "actuator": {
        "supply_voltage": _Field("motor supply voltage at 100 % PWM duty, V", 24.0, "positive"),
        "limit": _Field("largest wheel voltage the controller may command, V", 24.0, "positive"),
        "pwm_top": _Field("PWM counter TOP: duty resolution in steps", 255, "int_positive"),
    },
    "model": {
        "matrices": _Field(
            "linear model used for design: 'derived' from [plant], or the paper's "
            "'printed' Eq. 38/39",
            "derived",
            "choice",
            MODEL_MATRICES,
        ),
    },
    "lmi_smc": {
        "delta_f": _Field("bound on the matched disturbance, V", 0.90, "nonnegative"),
        "eps0": _Field("reaching margin epsilon_0", 0.10, "positive"),
        "Delta": _Field("boundary layer of sat/tanh/cont, V s", 0.05, "positive"),
        "switching": _Field("switching function", "sat", "choice", SWITCHING_FUNCTIONS),
        "alpha": _Field("decay rate of the sliding dynamics, 1/s", 2.0, "nonnegative"),
        "margin": _Field("strictness margin of the LMI", 1e-3, "positive"),
    },
    "lmi_smc_d": {
        "delta_f": _Field("bound on the matched disturbance, V", 0.90, "nonnegative"),
        "eps0": _Field("reaching margin epsilon_0, V", 0.10, "positive"),
        "q": _Field("linear rate of the discrete reaching law, 1/s", 10.0, "positive"),
        "Delta": _Field("boundary layer, V s", 0.05, "positive"),
        "switching": _Field("switching function", "sat", "choice", SWITCHING_FUNCTIONS),
        "alpha": _Field("decay rate of the sliding dynamics, 1/s", 2.0, "nonnegative"),
        "margin": _Field("strictness margin of the LMI", 1e-6, "positive"),
    },
    "steering": {
        "eta": _Field("bound on the matched yaw disturbance, rad/s^2", 50.0, "nonnegative"),
        "Delta": _Field("boundary layer, V s", 0.13, "positive"),
        "switching": _Field("switching function", "sat", "choice", SWITCHING_FUNCTIONS),
        "alpha": _Field("decay rate of the tracking error, 1/s", 3.0, "nonnegative"),
        "margin": _Field("strictness margin of the LMI", 1e-3, "positive"),
    },
    "steering_d": {
        "eta": _Field("bound on the matched yaw disturbance, rad/s^2", 50.0, "nonnegative"),
        "q": _Field("linear rate of the discrete reaching law, 1/s", 10.0, "positive"),
        "Delta": _Field("boundary layer, V s", 0.13, "positive"),
        "switching": _Field("switching function", "sat", "choice", SWITCHING_FUNCTIONS),
        "alpha": _Field("decay rate of the tracking error, 1/s", 3.0, "nonnegative"),
        "margin": _Field("strictness margin of the LMI", 1e-6, "positive"),
    },
    "steering_pp": {
        "poles": _Field("closed-loop poles of the yaw tracking error, [re, im] pairs", [[-4.0, 0.0], [-6.0, 0.0]], "poles", length=2),
    },
    "steering_lqr": {
        "Q": _Field("diagonal of the tracking-error weight", [100.0, 1.0], "list_nonnegative", length=2),
        "R": _Field("input weight", 1.0, "positive"),
    },
    "steering_hinf": {
        "q": _Field("performance-output weights on the tracking error", [1.0, 1.0], "list_nonnegative", length=2),
        "rho": _Field("attenuation level gamma", 1.0, "positive"),
    },
    "pole_placement": {
        "poles": _Field(
            "closed-loop poles as [re, im] pairs",
            [[-1.5, 2.6], [-1.5, -2.6], [-8.0, 0.0], [-10.0, 0.0]],
            "poles",
            length=4,
        ),
    },
    "lqr": {
        "Q": _Field("diagonal of the state weight", [1e4, 1.0, 1e4, 1.0], "list_nonnegative", length=4),
        "R": _Field("input weight", 1.0, "positive"),
    },
    "dlqr": {
        "Q": _Field("diagonal of the state weight", [1e4, 1.0, 1e4, 1.0], "list_nonnegative", length=4),
        "R": _Field("input weight", 1.0, "positive"),
    },
    "lmi_hinf": {
        "q": _Field("performance-output weights on the state", [1.0, 1.0, 1.0, 1.0], "list_nonnegative", length=4),
        "rho": _Field("performance-output weight on the input", 1.0, "positive"),
    },
    "envelope": {
        "theta": _Field("bound on |theta|, rad", 50.0, "positive"),
        "psi": _Field("bound on |psi|, rad", 0.8, "positive"),
        "dtheta": _Field("bound on |dtheta|, rad/s", 60.0, "positive"),
        "dpsi": _Field("bound on |dpsi|, rad/s", 10.0, "positive"),
        "phi": _Field("bound on |phi| and |phi_r|, rad", 10.0, "positive"),
        "dphi": _Field("bound on |dphi| and |dphi_r|, rad/s", 10.0, "positive"),
        "ddphi": _Field("bound on |ddphi_r|, rad/s^2", 10.0, "positive"),
    },
    "firmware": {
        "balance": _Field("balance controller that `make firmware` renders", "lmi_smc", "text"),
        "steering": _Field("steering controller that `make firmware` renders, or 'none'", "steering", "text"),
    },
    "safety": {
        "tip_over": _Field("|psi| beyond which the motors are cut and the robot disarms, rad", 0.7, "positive"),
        "arm_max_pitch": _Field("largest |psi| at which arming is accepted, rad", 0.3, "positive"),
        "link_timeout": _Field("periods without a sensor frame before the HIL failsafe cuts the motors", 2, "int_positive"),
    },
    "sensors": {
        "encoder_cpr": _Field("encoder ticks per wheel revolution (after the gearbox)", 1320, "int_positive"),
        "gyro_lsb_per_rad_s": _Field("gyro scale, LSB per rad/s (MPU-6050 at +-250 deg/s: 7505.75)", 7505.747, "positive"),
        "acc_lsb_per_g": _Field("accelerometer scale, LSB per g (MPU-6050 at +-2 g: 16384)", 16384.0, "positive"),
        "filter_tau": _Field("complementary filter time constant for psi, s", 0.5, "positive"),
        "rate_tau": _Field("low-pass time constant of the encoder rates, s", 0.03, "positive"),
    },
    "verify": {
        "x0": _Field(
            "initial balance state [theta, psi, dtheta, dpsi] of the sampled check",
            [0.0, 0.1, 0.3, 0.3],
            "list_any",
            length=4,
        ),
        "duration": _Field("length of the sampled nonlinear check, s", 5.0, "positive"),
        "psi_tol": _Field("|psi| the balance law must reach within duration, rad", 1e-3, "positive"),
        "substeps": _Field("RK4 sub-steps per period T", 10, "int_positive"),
    },
}


# --------------------------------------------------------------------------
# Dataclasses
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Plant:
    """Physical parameters of Table 1 (SI units) and the derived constants."""

    g: float
    m: float
    R: float
    M: float
    W: float
    D: float
    H: float
    Jm: float
    Rm: float
    Kb: float
    Kt: float
    n: float
    fm: float
    fw: float

    @property
    def L(self) -> float:
        """Distance of the body's centre of mass from the axle, H/2."""
        return self.H / 2.0

    @property
    def Jw(self) -> float:
        """Wheel inertia moment, m R^2 / 2."""
        return self.m * self.R**2 / 2.0

    @property
    def Jpsi(self) -> float:
        """Body pitch inertia moment, M L^2 / 3."""
        return self.M * self.L**2 / 3.0

    @property
    def Jphi(self) -> float:
        """Body yaw inertia moment, M (W^2 + D^2) / 12."""
        return self.M * (self.W**2 + self.D**2) / 12.0

    @property
    def alpha(self) -> float:
        """Eq. 26: torque per volt at the wheel, n Kt / Rm."""
        return self.n * self.Kt / self.Rm

    @property
    def beta(self) -> float:
        """Eq. 26: back-EMF plus friction damping, n Kt Kb / Rm + fm."""
        return self.n * self.Kt * self.Kb / self.Rm + self.fm

    def with_changes(self, **changes: float) -> "Plant":
        """A copy with some parameters replaced (validated like a file)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        for key, value in changes.items():
            if key not in PLANT_FIELDS:
                raise RobotFileError(
                    f"unknown plant parameter {key!r}; expected one of {', '.join(PLANT_FIELDS)}"
                )
            values[key] = _check("[plant]", key, PLANT_FIELDS[key], value)
        return Plant(**values)

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class Actuator:
    supply_voltage: float
    limit: float
    pwm_top: int

    @property
    def volts_per_lsb(self) -> float:
        """Wheel voltage of one PWM duty step."""
        return self.supply_voltage / self.pwm_top

    @property
    def duty_limit(self) -> int:
        """Largest |duty| the controller may command (the voltage limit, in steps)."""
        return min(self.pwm_top, int(math.floor(self.limit / self.volts_per_lsb + 1e-9)))


@dataclass(frozen=True)
class Robot:
    """A validated robot file.  ``design`` maps each design table to its values."""

    name: str
    description: str
    plant: Plant
    T: float
    actuator: Actuator
    matrices: str
    design: dict[str, dict[str, Any]]
    envelope: dict[str, float]
    firmware: dict[str, str]
    safety: dict[str, Any]
    sensors: dict[str, Any]
    verify: dict[str, Any]
    source: str  # path of the file, for messages
    sha256: str  # of the file bytes

    def __hash__(self) -> int:  # design/envelope are dicts: hash the file instead
        return hash(self.sha256)


# --------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------
def _table(where: str, raw: Any, schema: dict[str, _Field], required: bool) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise RobotFileError(f"{where}: expected a table, found {type(raw).__name__}")
    unknown = sorted(set(raw) - set(schema))
    if unknown:
        raise RobotFileError(
            f"{where}: unknown key {unknown[0]!r}; expected one of {', '.join(schema)}"
        )
    out: dict[str, Any] = {}
    for key, field in schema.items():
        if key in raw:
            out[key] = _check(where, key, field, raw[key])
        elif field.default is None or required:
            raise RobotFileError(f"{where}: missing key {key!r} ({field.what})")
        else:
            out[key] = _check(where, key, field, field.default)
    return out


def parse_robot(text: str, source: str = "<string>") -> Robot:
    """Parse and validate the text of a robot file.

    Parameters
    ----------
    text : str
        TOML text.
    source : str
        Name used in error messages.

    Returns
    -------
    Robot

    Raises
    ------
    RobotFileError
        On a TOML syntax error, an unknown table or key, a missing ``[plant]`` key,
        or a value outside what the physics allows.
    """
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RobotFileError(f"{source}: not valid TOML: {exc}") from None
    unknown = sorted(set(raw) - set(TABLES))
    if unknown:
        raise RobotFileError(
            f"{source}: unknown table [{unknown[0]}]; expected one of "
            + ", ".join(f"[{t}]" for t in TABLES)
        )
    if "plant" not in raw:
        raise RobotFileError(f"{source}: missing table [plant] (Table 1 parameters)")
    tables = {
        name: _table(f"{source}: [{name}]", raw.get(name, {}), schema, required=(name == "plant"))
        for name, schema in TABLES.items()
    }
    actuator = Actuator(**tables["actuator"])
    if actuator.limit > actuator.supply_voltage:
        raise RobotFileError(
            f"{source}: [actuator] limit = {actuator.limit}: expected at most "
            f"supply_voltage = {actuator.supply_voltage} (PWM cannot exceed the supply)"
        )
    if tables["safety"]["arm_max_pitch"] >= tables["safety"]["tip_over"]:
        raise RobotFileError(
            f"{source}: [safety] arm_max_pitch = {tables['safety']['arm_max_pitch']}: expected below "
            f"tip_over = {tables['safety']['tip_over']}"
        )
    if tables["safety"]["tip_over"] >= tables["envelope"]["psi"]:
        raise RobotFileError(
            f"{source}: [safety] tip_over = {tables['safety']['tip_over']}: expected below the "
            f"[envelope] psi bound {tables['envelope']['psi']} (the firmware must see the tip-over)"
        )
    design_tables = ("lmi_smc", "lmi_smc_d", "steering", "steering_d", "steering_pp", "steering_lqr", "steering_hinf",
                     "pole_placement", "lqr", "dlqr", "lmi_hinf")
    return Robot(
        name=tables["robot"]["name"],
        description=tables["robot"]["description"],
        plant=Plant(**tables["plant"]),
        T=tables["sampling"]["T"],
        actuator=actuator,
        matrices=tables["model"]["matrices"],
        design={name: tables[name] for name in design_tables},
        envelope=tables["envelope"],
        firmware=tables["firmware"],
        safety=tables["safety"],
        sensors=tables["sensors"],
        verify=tables["verify"],
        source=source,
        sha256=hashlib.sha256(text.encode()).hexdigest(),
    )


def load_robot(path: str | Path | None = None) -> Robot:
    """Read a robot file (default: the bundled ``robots/paper.toml``).

    Raises
    ------
    RobotFileError
        If the file cannot be read or is invalid (see :func:`parse_robot`).
    """
    path = Path(path) if path is not None else DEFAULT_ROBOT
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise RobotFileError(f"cannot read robot file {path}: {exc.strerror}") from None
    return parse_robot(text, source=str(path))


def replace_design(robot: Robot, table: str, **changes: Any) -> Robot:
    """A copy of ``robot`` with some design parameters of one table replaced."""
    if table not in robot.design:
        raise RobotFileError(f"unknown design table [{table}]; expected one of {', '.join(robot.design)}")
    schema = TABLES[table]
    new = dict(robot.design[table])
    for key, value in changes.items():
        if key not in schema:
            raise RobotFileError(f"[{table}]: unknown key {key!r}; expected one of {', '.join(schema)}")
        raw = [[p.real, p.imag] for p in value] if schema[key].rule == "poles" else value
        new[key] = _check(f"[{table}]", key, schema[key], raw)
    design = dict(robot.design)
    design[table] = new
    return Robot(**{**{f.name: getattr(robot, f.name) for f in fields(robot)}, "design": design})

