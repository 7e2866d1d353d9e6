"""build/gains.json: the one contract between Python and C (docs/gains-json.md).

Canonical form: UTF-8, sorted keys, two-space indent, ``\\n`` line ends, every float
written with 12 significant digits (so a solver's last-bit noise does not churn
the file), complex numbers as ``[re, im]``, non-finite numbers as ``null``.  The
SHA-256 of these bytes is what generated C files name as their input.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .errors import GainsFileError
from .fsutil import write_atomic
from .laws import Law
from .model import BALANCE_STATE, STEERING_STATE
from .pipeline import Synthesis

SCHEMA = "twsbr-gains/1"
SIGNIFICANT = 12

CONVENTION = {
    "u1": "v_l + v_r (balance, common mode; b1 = B1[:, 0])",
    "u2": "v_r - v_l (steering, differential; b2 = B2[:, 1])",
    "v_l": "(u1 - u2) / 2",
    "v_r": "(u1 + u2) / 2",
    "balance_state": list(BALANCE_STATE),
    "steering_state": list(STEERING_STATE),
    "balance_gain": "u1 = -K x",
    "steering_gain": "u2 = F z + u_r + u_s, z = x2 - x_r (paper's sign); law block: u2 = -K z + ff . r - kappa sw(c . z)",
    "law": "u = -K x - kappa * sw(c . x) (+ ff . [phi_r, dphi_r, ddphi_r] for steering)",
}


def _clean(obj: Any) -> Any:
    """Round floats, turn arrays/tuples/complex into JSON values."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, complex):
        return [_clean(obj.real), _clean(obj.imag)]
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if not math.isfinite(v):
            return None
        v = float(f"{v:.{SIGNIFICANT}g}")
        return 0.0 if v == 0 else v  # no "-0.0" in the file
    return obj


def canonical_bytes(doc: dict) -> bytes:
    """The canonical serialisation of a gains document."""
    return (json.dumps(_clean(doc), sort_keys=True, indent=2, ensure_ascii=False, allow_nan=False) + "\n").encode()


def sha256_of(doc: dict) -> str:
    return hashlib.sha256(canonical_bytes(doc)).hexdigest()


def _controller_entry(syn: Synthesis, name: str) -> dict:
    d, c = syn.designs[name], syn.checks[name]
    entry = dict(d.params)
    entry.update(
        {
            "family": d.family,
            "subsystem": d.subsystem,
            "discrete": d.discrete,
            "law": d.law.as_dict(),
            "eigenvalues": list(c.eigenvalues),
            "eigenvalues_T": list(c.eigenvalues_T),
            "spectral_radius": c.spectral_radius,
            "stable_at_T": c.stable_at_T,
            "check": {
                "criterion": c.criterion,
                "reasons": list(c.reasons),
                "equivalent_spectral_radius": c.equivalent_spectral_radius,
                "sim": c.sim.as_dict() if c.sim else None,
            },
        }
    )
    if d.subsystem == "steering":
        entry["check"]["balance_law"] = syn.steering_check_balance
    if d.certificate is not None:
        entry["lmi"] = {
            "inequality": d.certificate.what,
            "max_eig": d.certificate.lmi_max_eig,
            "P_min_eig": d.certificate.P_min_eig,
        }
    return entry


def gains_document(syn: Synthesis) -> dict:
    """The gains.json document of a synthesis (not yet serialised)."""
    r, m = syn.robot, syn.model
    plant = r.plant.as_dict()
    plant.update({"L": r.plant.L, "Jw": r.plant.Jw, "Jpsi": r.plant.Jpsi, "Jphi": r.plant.Jphi,
                  "alpha": r.plant.alpha, "beta": r.plant.beta})
    return {
        "schema": SCHEMA,
        "generator": f"twsbr {__version__}",
        "robot": {"name": r.name, "file": Path(r.source).name, "sha256": r.sha256},
        "T": r.T,
        "convention": CONVENTION,
        "plant": plant,
        "actuator": {
            "supply_voltage": r.actuator.supply_voltage,
            "limit": r.actuator.limit,
            "pwm_top": r.actuator.pwm_top,
            "duty_limit": r.actuator.duty_limit,
        },
        "envelope": dict(r.envelope),
        "firmware": dict(r.firmware),
        "safety": dict(r.safety),
        "sensors": dict(r.sensors),
        "model": {
            "source": m.source,
            **{k: getattr(m, k) for k in ("A1", "B1", "A2", "B2", "A1d", "B1d", "A2d", "B2d")},
        },
        "controllers": {n: _controller_entry(syn, n) for n in syn.designs},
        "failed": dict(syn.failed),
    }


def write_gains(syn: Synthesis, path: str | Path) -> tuple[Path, str]:
    """Write the canonical gains.json atomically; return the path and its SHA-256."""
    data = canonical_bytes(gains_document(syn))
    return write_atomic(path, data), hashlib.sha256(data).hexdigest()


# --------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------
REQUIRED_TOP = ("schema", "T", "convention", "plant", "actuator", "envelope", "safety", "sensors", "model", "controllers")
REQUIRED_CONTROLLER = ("family", "subsystem", "discrete", "law", "spectral_radius", "stable_at_T")


def parse_gains(text: str, source: str = "<string>") -> dict:
    """Parse and validate a gains.json text.

    Raises
    ------
    GainsFileError
        If it is not JSON, has the wrong schema, or lacks a required key.
    """
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise GainsFileError(f"{source}: not valid JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise GainsFileError(f"{source}: expected a JSON object at the top, found {type(doc).__name__}")
    if doc.get("schema") != SCHEMA:
        raise GainsFileError(f"{source}: schema {doc.get('schema')!r}: expected {SCHEMA!r}")
    for key in REQUIRED_TOP:
        if key not in doc:
            raise GainsFileError(f"{source}: missing key {key!r}")
    for name, entry in doc["controllers"].items():
        for key in REQUIRED_CONTROLLER:
            if key not in entry:
                raise GainsFileError(f"{source}: controller {name!r} lacks key {key!r}")
        try:
            Law.from_dict(entry["law"])
        except (KeyError, TypeError, ValueError) as exc:
            raise GainsFileError(f"{source}: controller {name!r} has a malformed law block: {exc}") from None
    return doc


def load_gains(path: str | Path) -> dict:
    """Read and validate a gains.json file (see :func:`parse_gains`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise GainsFileError(f"cannot read gains file {path}: {exc.strerror}") from None
    return parse_gains(text, str(path))


def law_of(doc: dict, name: str) -> Law:
    """The :class:`Law` of controller ``name`` in a gains document.

    Raises
    ------
    GainsFileError
        If there is no such controller.
    """
    if name not in doc["controllers"]:
        raise GainsFileError(f"no controller {name!r} in gains.json; it has {', '.join(doc['controllers'])}")
    return Law.from_dict(doc["controllers"][name]["law"])
