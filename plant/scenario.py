"""Scenario files (TOML in scenarios/): what a HIL or reference run does.

::

    [scenario]
    name = "exp1"
    description = "..."
    duration = 10.0                       # s
    T = 0.01                              # optional; default: the gains' T
    x0 = [0.0, 0.1, 0.3, 0.3, 0.0, 0.0]   # theta psi dtheta dpsi phi dphi
    reference = "zero"                    # or "sine": phi_r = sin t, dphi_r = cos t
    mode = "ideal"                        # or "sensor": raw encoders/IMU, the firmware estimates
    substeps = 0                          # RK4 steps per T; 0 = chosen from the fastest plant pole
    steering_plant = "derived"            # or "printed": the yaw inertia for which the
                                          # plant's linearisation is the printed Eq. 39

    [disturbance]                         # optional
    balance = { amplitude = 0.3, omega = 1.0 }   # f = A sin(omega t), volts of u1
    yaw = { amplitude = 50.0, omega = 1.0 }      # rad/s^2 on ddphi

    [plant_change]                        # optional: the plant differs from the design
    at = 0.0                              # s
    scale = { M = 1.5 }                   # multiply parameters
    set = { }                             # or set them

    [noise]                               # sensor mode, standard deviations in raw LSB
    gyro = 2.0
    acc = 8.0
    seed = 1

    [floor]                               # optional: Coulomb friction of the floor; the plant
    mu_static = 0.5                       # rolls without slipping, the score says how much
    mu_kinetic = 0.3                      # traction each run asked for against these

    [scoring]                             # normalisers of Eq. 70 (hil/metrics.py)
    rule = "per-run"                      # or "fixed": n_pitch and n_yaw for every run
    n_pitch = 0.1                         # rad: max(|e_wheel|, |e_pitch|) of the fixed rule
    n_yaw = 1.0                           # rad: |e_yaw|_max of the fixed rule

Errors name the file, table and key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from twsbr.contract import Plant
from twsbr.errors import TwsbrError


class ScenarioError(TwsbrError, ValueError):
    """A scenario file is malformed."""


CWPEI_RULES = ("per-run", "fixed")  # normalisers of Eq. 70 (hil/metrics.py)
DEFAULT_CWPEI_RULE = "per-run"
STEERING_PLANTS = ("derived", "printed")


@dataclass(frozen=True)
class Sine:
    amplitude: float = 0.0
    omega: float = 1.0

    def at(self, t: float) -> float:
        return self.amplitude * math.sin(self.omega * t) if self.amplitude else 0.0


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration: float
    x0: tuple[float, ...]
    reference: str
    mode: str
    substeps: int
    T: float | None = None
    balance_disturbance: Sine = Sine()
    yaw_disturbance: Sine = Sine()
    change_at: float | None = None
    change_scale: dict = field(default_factory=dict)
    change_set: dict = field(default_factory=dict)
    noise_gyro: float = 0.0
    noise_acc: float = 0.0
    noise_seed: int = 1
    n_pitch: float = 0.1
    n_yaw: float = 1.0
    cwpei_rule: str = DEFAULT_CWPEI_RULE
    steering_plant: str = "derived"
    mu_static: float | None = None
    mu_kinetic: float | None = None
    source: str = "<scenario>"

    def __hash__(self) -> int:
        return hash((self.name, self.source))

    def disturbance(self, t: float) -> tuple[float, float]:
        return self.balance_disturbance.at(t), self.yaw_disturbance.at(t)

    def ref(self, t: float) -> tuple[float, float, float]:
        """``[phi_r, dphi_r, ddphi_r]`` at ``t``: zero, or the paper's ``[sin t, cos t]``."""
        if self.reference == "sine":
            return math.sin(t), math.cos(t), -math.sin(t)
        return 0.0, 0.0, 0.0

    def changed_plant(self, plant: Plant) -> tuple[float, Plant] | None:
        """The plant change of ``[plant_change]`` applied to ``plant``: (time, plant), or None."""
        if self.change_at is None:
            return None
        values = {k: getattr(plant, k) * f for k, f in self.change_scale.items()}
        values.update(self.change_set)
        return self.change_at, plant.with_changes(f"{self.source}: [plant_change]", ScenarioError, **values)


_TABLES = {
    "scenario": {"name", "description", "duration", "T", "x0", "reference", "mode", "substeps", "steering_plant"},
    "disturbance": {"balance", "yaw"},
    "plant_change": {"at", "scale", "set"},
    "noise": {"gyro", "acc", "seed"},
    "floor": {"mu_static", "mu_kinetic"},
    "scoring": {"rule", "n_pitch", "n_yaw"},
}


def _num(where, key, v, positive=False, nonneg=False):
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        raise ScenarioError(f"{where} {key} = {v!r}: expected a finite number")
    if positive and v <= 0:
        raise ScenarioError(f"{where} {key} = {v!r}: expected a value > 0")
    if nonneg and v < 0:
        raise ScenarioError(f"{where} {key} = {v!r}: expected a value >= 0")
    return float(v)


def _sine(where, key, v) -> Sine:
    if not isinstance(v, dict) or set(v) - {"amplitude", "omega"}:
        raise ScenarioError(f"{where} {key}: expected {{ amplitude = A, omega = w }}")
    return Sine(_num(where, f"{key}.amplitude", v.get("amplitude", 0.0)), _num(where, f"{key}.omega", v.get("omega", 1.0)))


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse a scenario TOML text.

    Raises
    ------
    ScenarioError
        On bad TOML, unknown tables or keys, or values of the wrong kind.
    """
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    for table, keys in raw.items():
        if table not in _TABLES:
            raise ScenarioError(f"{source}: unknown table [{table}]; expected one of {', '.join(_TABLES)}")
        unknown = set(keys) - _TABLES[table]
        if unknown:
            raise ScenarioError(f"{source}: [{table}] unknown key {sorted(unknown)[0]!r}; expected {', '.join(sorted(_TABLES[table]))}")
    sc = raw.get("scenario")
    if sc is None:
        raise ScenarioError(f"{source}: missing table [scenario]")
    w = f"{source}: [scenario]"
    for key in ("name", "duration", "x0"):
        if key not in sc:
            raise ScenarioError(f"{w} missing key {key!r}")
    x0 = sc["x0"]
    if not isinstance(x0, list) or len(x0) != 6:
        raise ScenarioError(f"{w} x0 = {x0!r}: expected 6 numbers [theta, psi, dtheta, dpsi, phi, dphi]")
    x0 = tuple(_num(w, "x0", v) for v in x0)
    reference = sc.get("reference", "zero")
    if reference not in ("zero", "sine"):
        raise ScenarioError(f"{w} reference = {reference!r}: expected 'zero' or 'sine'")
    mode = sc.get("mode", "ideal")
    if mode not in ("ideal", "sensor"):
        raise ScenarioError(f"{w} mode = {mode!r}: expected 'ideal' or 'sensor'")
    steering_plant = sc.get("steering_plant", "derived")
    if steering_plant not in STEERING_PLANTS:
        raise ScenarioError(f"{w} steering_plant = {steering_plant!r}: expected 'derived' or 'printed'")
    substeps = sc.get("substeps", 0)
    if not isinstance(substeps, int) or substeps < 0:
        raise ScenarioError(f"{w} substeps = {substeps!r}: expected an integer >= 0 (0 = automatic)")
    dist = raw.get("disturbance", {})
    ch = raw.get("plant_change", {})
    wc = f"{source}: [plant_change]"
    scale = ch.get("scale", {})
    setv = ch.get("set", {})
    for what, d in (("scale", scale), ("set", setv)):
        if not isinstance(d, dict):
            raise ScenarioError(f"{wc} {what}: expected a table of plant parameters")
        for k, v in d.items():
            _num(wc, f"{what}.{k}", v, positive=(what == "scale"))
    noise = raw.get("noise", {})
    wn = f"{source}: [noise]"
    scoring = raw.get("scoring", {})
    ws = f"{source}: [scoring]"
    rule = scoring.get("rule", DEFAULT_CWPEI_RULE)
    if rule not in CWPEI_RULES:
        raise ScenarioError(f"{ws} rule = {rule!r}: expected one of {', '.join(CWPEI_RULES)}")
    floor = raw.get("floor", {})
    wf = f"{source}: [floor]"
    mu = {k: _num(wf, k, floor[k], positive=True) if k in floor else None for k in ("mu_static", "mu_kinetic")}
    if None not in mu.values() and mu["mu_kinetic"] > mu["mu_static"]:
        raise ScenarioError(f"{wf} mu_kinetic = {mu['mu_kinetic']:g}: expected at most mu_static = {mu['mu_static']:g}")
    return Scenario(
        name=str(sc["name"]),
        description=str(sc.get("description", "")),
        duration=_num(w, "duration", sc["duration"], positive=True),
        x0=x0,
        reference=reference,
        mode=mode,
        substeps=substeps,
        T=_num(w, "T", sc["T"], positive=True) if "T" in sc else None,
        balance_disturbance=_sine(f"{source}: [disturbance]", "balance", dist["balance"]) if "balance" in dist else Sine(),
        yaw_disturbance=_sine(f"{source}: [disturbance]", "yaw", dist["yaw"]) if "yaw" in dist else Sine(),
        change_at=_num(wc, "at", ch.get("at", 0.0), nonneg=True) if ch else None,
        change_scale={k: float(v) for k, v in scale.items()},
        change_set={k: float(v) for k, v in setv.items()},
        noise_gyro=_num(wn, "gyro", noise.get("gyro", 0.0), nonneg=True),
        noise_acc=_num(wn, "acc", noise.get("acc", 0.0), nonneg=True),
        noise_seed=int(noise.get("seed", 1)),
        n_pitch=_num(ws, "n_pitch", scoring.get("n_pitch", 0.1), positive=True),
        n_yaw=_num(ws, "n_yaw", scoring.get("n_yaw", 1.0), positive=True),
        cwpei_rule=rule,
        steering_plant=steering_plant,
        mu_static=mu["mu_static"],
        mu_kinetic=mu["mu_kinetic"],
        source=source,
    )


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario file.

    Raises
    ------
    ScenarioError
        If it cannot be read or is invalid.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario file {path}: {exc.strerror}") from None
    return parse_scenario(text, str(path))
