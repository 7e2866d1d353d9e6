"""Is firmware/generated/ up to date?  (``make check-generated``)

The committed directory holds the rendered C and the gains.json it came from.
Stale means either of:

* the robot file (or the synthesis code) now gives different gains than the
  committed gains.json: compared number by number with a relative tolerance,
  since another machine's BLAS may move the last digits of an LMI solution;
* rendering the committed gains.json with the current templates does not give
  the committed files byte for byte.
"""

from __future__ import annotations

import math
from pathlib import Path

from twsbr.contract import load_gains
from twsbr.errors import GainsFileError
from twsbr.plant.robot import load_robot

from .gains import gains_of
from .pipeline import synthesize
from .quantise import quantise
from .render import render_files, render_protocol_files

RTOL = 1e-6
ATOL = 1e-9


def _compare(a, b, path: str, out: list[str]) -> None:
    if len(out) > 20:
        return
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append(f"{path}.{k}: {'added' if k not in a else 'removed'}")
            else:
                _compare(a[k], b[k], f"{path}.{k}", out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{path}: length {len(a)} -> {len(b)}")
        else:
            for i, (x, y) in enumerate(zip(a, b)):
                _compare(x, y, f"{path}[{i}]", out)
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        if not math.isclose(a, b, rel_tol=RTOL, abs_tol=ATOL):
            out.append(f"{path}: {a} -> {b}")
    elif a != b:
        out.append(f"{path}: {a!r} -> {b!r}")


def check_generated(robot_path, gen_dir: Path) -> list[str]:
    """Problems that make ``gen_dir`` stale (empty list: up to date)."""
    robot = load_robot(robot_path)
    gen_dir = Path(gen_dir)
    if not gen_dir.is_dir():
        raise GainsFileError(f"{gen_dir} is not a directory of generated sources")
    committed = gen_dir / "gains.json"
    if not committed.is_file():
        return [f"{committed} is missing"]
    gains = load_gains(committed)
    problems: list[str] = []
    fresh = gains_of(synthesize(robot))
    _compare(gains.document(), fresh.document(), "gains", problems)
    files = {**render_files(gains, quantise(gains, gains.pair(force=True))), **render_protocol_files()}
    for name, text in files.items():
        path = gen_dir / name
        if not path.is_file():
            problems.append(f"{path} is missing")
        elif path.read_text(encoding="utf-8") != text:
            problems.append(f"{path} differs from what the templates render from {committed.name}")
    return problems
