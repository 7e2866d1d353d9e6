"""``twsbr diff``: what changed between two gains.json files, and what it does to the loop."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from twsbr.contract import Controller, Gains, load_gains, parse_gains
from twsbr.errors import GainsFileError

DESIGN_KEYS = ("K", "P", "F", "M", "K_eq", "delta_f", "eps0", "Delta", "eta", "alpha", "q", "rho")
LAW_KEYS = ("K", "c", "kappa", "ff")
DEFAULT_PATH_IN_REV = "firmware/generated/gains.json"


def read_source(spec: str) -> tuple[Gains, str]:
    """Gains from a file path, or from ``REV`` / ``REV:path`` in git.

    Raises
    ------
    GainsFileError
        If it is neither a readable file nor a git revision holding the file.
    """
    p = Path(spec)
    if p.is_file():
        return load_gains(p), spec
    rev, _, path = spec.partition(":")
    path = path or DEFAULT_PATH_IN_REV
    proc = subprocess.run(["git", "show", f"{rev}:{path}"], capture_output=True, text=True)
    if proc.returncode != 0:
        raise GainsFileError(
            f"{spec!r} is neither a gains.json file nor a git revision with {path} "
            f"(git: {proc.stderr.strip() or 'failed'})"
        )
    return parse_gains(proc.stdout, f"{rev}:{path}"), f"{rev}:{path}"


def _fmt_eigs(e) -> str:
    if not e:
        return "-"
    vals = sorted(e, key=lambda z: (z.real, z.imag))
    return "[" + ", ".join(f"{z.real:.3g}{z.imag:+.3g}j" if abs(z.imag) > 1e-9 else f"{z.real:.3g}" for z in vals) + "]"


def _values(c: Controller) -> dict:
    out = {k: c.design[k] for k in DESIGN_KEYS if k in c.design}
    out.update({f"law.{k}": getattr(c.law, k) for k in LAW_KEYS})
    return out


def diff(old: Gains, new: Gains) -> list[str]:
    """Lines describing every changed gain and its closed-loop effect."""
    lines = []
    if old.T != new.T:
        lines.append(f"T: {old.T} -> {new.T}")
    for key, a_block, b_block in (("plant", old.plant.as_dict(), new.plant.as_dict()),
                                  ("actuator", old.actuator.document(), new.actuator.document()),
                                  ("envelope", old.envelope.as_dict(), new.envelope.as_dict())):
        for k in sorted(set(a_block) | set(b_block)):
            a, b = a_block.get(k), b_block.get(k)
            if a != b:
                lines.append(f"{key}.{k}: {a} -> {b}")
    names = sorted(set(old.controllers) | set(new.controllers))
    for name in names:
        a, b = old.controllers.get(name), new.controllers.get(name)
        if a is None or b is None:
            lines.append(f"{name}: {'added' if a is None else 'removed'}")
            continue
        changed = []
        va_all, vb_all = _values(a), _values(b)
        for key in va_all:
            va, vb = va_all[key], vb_all.get(key)
            if va == vb or vb is None:
                continue
            xa, xb = np.atleast_1d(np.array(va, dtype=float)), np.atleast_1d(np.array(vb, dtype=float))
            if xa.shape != xb.shape:
                changed.append(f"  {key}: shape {xa.shape} -> {xb.shape}")
                continue
            for i in np.ndindex(xa.shape):
                p, q = xa[i], xb[i]
                if p != q:
                    rel = abs(q - p) / abs(p) if p != 0 else float("inf")
                    idx = "".join(f"[{j}]" for j in i) if xa.size > 1 else ""
                    changed.append(f"  {key}{idx}: {p:.6g} -> {q:.6g} ({rel:+.2%})" if np.isfinite(rel) else f"  {key}{idx}: {p:.6g} -> {q:.6g}")
        if a.law.switching != b.law.switching:
            changed.append(f"  switching: {a.law.switching} -> {b.law.switching}")
        if changed or a.stable_at_T != b.stable_at_T:
            lines.append(f"{name}:")
            lines.extend(changed)
            lines.append(f"  eigenvalues: {_fmt_eigs(a.eigenvalues)} -> {_fmt_eigs(b.eigenvalues)}")
            lines.append(
                f"  spectral radius at T: {a.spectral_radius:.4f} -> {b.spectral_radius:.4f}; "
                f"stable_at_T: {a.stable_at_T} -> {b.stable_at_T}"
            )
    return lines or ["no gain changed"]
