"""``twsbr diff``: what changed between two gains.json files, and what it does to the loop."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from .errors import GainsFileError
from .gains import parse_gains

GAIN_KEYS = ("K", "P", "F", "M", "K_eq", "law.K", "law.c", "law.kappa", "law.ff", "delta_f", "eps0", "Delta", "eta", "alpha", "q", "rho")
DEFAULT_PATH_IN_REV = "firmware/generated/gains.json"


def read_source(spec: str) -> tuple[dict, str]:
    """A gains document from a file path, or from ``REV`` / ``REV:path`` in git.

    Raises
    ------
    GainsFileError
        If it is neither a readable file nor a git revision holding the file.
    """
    p = Path(spec)
    if p.is_file():
        return parse_gains(p.read_text(encoding="utf-8"), spec), spec
    rev, _, path = spec.partition(":")
    path = path or DEFAULT_PATH_IN_REV
    proc = subprocess.run(["git", "show", f"{rev}:{path}"], capture_output=True, text=True)
    if proc.returncode != 0:
        raise GainsFileError(
            f"{spec!r} is neither a gains.json file nor a git revision with {path} "
            f"(git: {proc.stderr.strip() or 'failed'})"
        )
    return parse_gains(proc.stdout, f"{rev}:{path}"), f"{rev}:{path}"


def _get(entry: dict, key: str):
    for part in key.split("."):
        if not isinstance(entry, dict) or part not in entry:
            return None
        entry = entry[part]
    return entry


def _fmt_eigs(e) -> str:
    if not e:
        return "-"
    vals = sorted((complex(*v) for v in e), key=lambda z: (z.real, z.imag))
    return "[" + ", ".join(f"{z.real:.3g}{z.imag:+.3g}j" if abs(z.imag) > 1e-9 else f"{z.real:.3g}" for z in vals) + "]"


def diff(old: dict, new: dict) -> list[str]:
    """Lines describing every changed gain and its closed-loop effect."""
    lines = []
    if old["T"] != new["T"]:
        lines.append(f"T: {old['T']} -> {new['T']}")
    for key in ("plant", "actuator", "envelope"):
        for k in sorted(set(old[key]) | set(new[key])):
            a, b = old[key].get(k), new[key].get(k)
            if a != b:
                lines.append(f"{key}.{k}: {a} -> {b}")
    names = sorted(set(old["controllers"]) | set(new["controllers"]))
    for name in names:
        a, b = old["controllers"].get(name), new["controllers"].get(name)
        if a is None or b is None:
            lines.append(f"{name}: {'added' if a is None else 'removed'}")
            continue
        changed = []
        for key in GAIN_KEYS:
            va, vb = _get(a, key), _get(b, key)
            if va == vb or va is None or vb is None:
                continue
            if isinstance(va, str) or isinstance(vb, str):
                changed.append(f"  {key}: {va} -> {vb}")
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
        if a.get("switching") != b.get("switching"):
            changed.append(f"  switching: {a.get('switching')} -> {b.get('switching')}")
        if changed or a["stable_at_T"] != b["stable_at_T"]:
            lines.append(f"{name}:")
            lines.extend(changed)
            lines.append(f"  eigenvalues: {_fmt_eigs(a.get('eigenvalues'))} -> {_fmt_eigs(b.get('eigenvalues'))}")
            lines.append(
                f"  spectral radius at T: {a['spectral_radius']:.4f} -> {b['spectral_radius']:.4f}; "
                f"stable_at_T: {a['stable_at_T']} -> {b['stable_at_T']}"
            )
    return lines or ["no gain changed"]
