"""Where the bundled data lives: templates, firmware sources, robots and scenarios.

In an installed wheel they are package data inside ``twsbr/``; in a source checkout
(an editable install, or tests run from the repository) they are the top-level
folders next to ``twsbr/``.
"""

from __future__ import annotations

from pathlib import Path

_HERE = Path(__file__).resolve().parent
DATA = ("templates", "firmware", "robots", "scenarios")


def data_dir(name: str) -> Path:
    """The directory of one kind of bundled data.

    Raises
    ------
    FileNotFoundError
        If it is neither in the installed package nor in the source checkout.
    """
    if name not in DATA:
        raise ValueError(f"unknown data directory {name!r}; expected one of {', '.join(DATA)}")
    for base in (_HERE / name, _HERE.parent / name):
        if base.is_dir():
            return base
    raise FileNotFoundError(f"the twsbr installation has no {name}/ directory (looked in {_HERE} and {_HERE.parent})")


def templates() -> Path:
    return data_dir("templates")


def firmware() -> Path:
    return data_dir("firmware")


def robot(name: str = "paper") -> Path:
    """A bundled robot file, ``robots/<name>.toml``."""
    return data_dir("robots") / f"{name}.toml"


def scenario(name: str) -> Path:
    """A bundled scenario file, ``scenarios/<name>.toml``."""
    return data_dir("scenarios") / f"{name}.toml"
