"""Stage ``build``: compile the generated controller and the firmware for each target.

The same C sources build for the host (gcc), the ATmega328P (avr-gcc) and a
Cortex-M3 (arm-none-eabi-gcc), always with ``-std=c99 -Wall -Wextra -Werror
-pedantic``.  Compiler output is captured and raised as :class:`BuildError`.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from .errors import TwsbrError

ROOT = Path(__file__).resolve().parent.parent
FIRMWARE = ROOT / "firmware"
GENERATED = FIRMWARE / "generated"
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wshadow", "-Wconversion", "-Wno-sign-conversion"]
SANITIZE = ["-fsanitize=undefined,address", "-fno-sanitize-recover=all", "-g"]


class BuildError(TwsbrError):
    """A compiler or tool failed; the message carries its output."""


def tool(name: str) -> str:
    """Path of a build tool.

    Raises
    ------
    BuildError
        If it is not installed (names the Debian package to install).
    """
    path = shutil.which(name)
    if path is None:
        pkg = {"avr-gcc": "gcc-avr", "avr-objcopy": "binutils-avr", "avr-size": "binutils-avr",
               "arm-none-eabi-gcc": "gcc-arm-none-eabi", "avrdude": "avrdude"}.get(name, name)
        raise BuildError(f"{name} not found: install the Debian package {pkg} (tools/bootstrap.sh does)")
    return path


def run(cmd: list[str], what: str) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"{what} failed ({' '.join(cmd[:1])} exit {proc.returncode}):\n{proc.stdout}{proc.stderr}")
    return proc.stdout


def includes(gen_dir: Path) -> list[str]:
    return [f"-I{gen_dir}", f"-I{FIRMWARE / 'include'}"]


def controller_sources(gen_dir: Path) -> list[str]:
    return [str(gen_dir / "twsbr_ctrl_q.c"), str(gen_dir / "twsbr_ctrl_f.c")]


def build_host_program(gen_dir: Path, sources: list[Path | str], out: Path, sanitize: bool = False, opt: str = "-O2") -> Path:
    """Link ``sources`` with the generated controller into a host executable."""
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [tool("gcc"), *STRICT, opt, *(SANITIZE if sanitize else []), *includes(gen_dir),
           *controller_sources(gen_dir), *map(str, sources), "-lm", "-o", str(out)]
    run(cmd, f"host build of {out.name}")
    return out
