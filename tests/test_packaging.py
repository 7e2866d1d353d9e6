"""The distribution a user installs: one import package, twsbr, that carries its data.

The wheel is built from the repository, installed into a fresh virtual environment and
``twsbr run`` is run from an empty directory outside the repository: it must do the whole
main job and agree with the repository's own run.  The fresh environment gets the
dependencies by a path entry to this environment's site-packages (no download; the
twsbr there is an editable finder that a path entry does not activate), and the test
checks that twsbr itself is imported from the wheel.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TIMING = {"wall_time_s", "realtime_factor", "step_cycles"}  # host step durations are nanoseconds of wall time


def _metrics(build: Path) -> dict:
    m = json.loads((build / "hil/exp1/metrics.json").read_text())
    return {k: v for k, v in m.items() if k not in TIMING}


def test_wheel_installs_and_runs_the_main_job(tmp_path):
    dist, src = tmp_path / "dist", tmp_path / "src"  # built from a copy: setuptools leaves build/ in the tree
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".venv", ".git", "build", "*.egg-info", "__pycache__", "docs"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(dist), str(src)],
                   check=True, capture_output=True, cwd=tmp_path)
    wheel = next(dist.glob("twsbr-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert all(n.startswith(("twsbr/", "twsbr-")) for n in names), "the wheel claims top-level names besides twsbr"
    for data in ("twsbr/templates/twsbr_ctrl_q.c.j2", "twsbr/templates/reproduction/README.md.j2",
                 "twsbr/firmware/src/twsbr_runtime.c", "twsbr/firmware/hal/avr/hal_avr.c", "twsbr/firmware/include/twsbr_q.h",
                 "twsbr/firmware/hal/cortexm/lm3s6965.ld", "twsbr/firmware/sil/twsbr_sil.c", "twsbr/robots/paper.toml",
                 "twsbr/scenarios/exp1.toml", "twsbr/scenarios/exp1_sensor.toml", "twsbr/robots/heavy.toml",
                 "twsbr/templates/twsbr_est.c.j2", "twsbr/firmware/src/twsbr_calib.c",
                 "twsbr/plant/loop.py", "twsbr/hil/session.py", "twsbr/codegen/render.py"):
        assert data in names, f"{data} is not in the wheel"

    env = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env)], check=True)
    python = env / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps", str(wheel)],
                   check=True, capture_output=True)
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    Path(site, "_twsbr_test_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    where = subprocess.run([str(python), "-c", "import twsbr; print(twsbr.__file__)"], check=True, capture_output=True,
                           text=True, cwd=tmp_path).stdout.strip()
    assert where.startswith(str(env)), f"twsbr was imported from {where}, not from the wheel"

    work = tmp_path / "empty"
    work.mkdir()
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    proc = subprocess.run([str(env / "bin" / "twsbr"), "run", "-o", "out"], capture_output=True, text=True, cwd=work, env=clean)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.splitlines()  # a summary: a few lines per stage, the tables in files
    assert len(lines) < 40 and max(map(len, lines)) < 100, proc.stdout
    assert (work / "out/synth.txt").is_file() and (work / "out/audit.txt").is_file()
    ours = tmp_path / "repo-run"
    subprocess.run([sys.executable, "-m", "twsbr.cli", "run", "--robot", str(ROOT / "robots/paper.toml"), "-o", str(ours)],
                   check=True, capture_output=True, cwd=ROOT)
    assert (work / "out/gains.json").read_bytes() == (ours / "gains.json").read_bytes()
    assert _metrics(work / "out") == _metrics(ours)
    for made in ("audit.json", "firmware/twsbr_ctrl_q.c", "firmware/twsbr_est.c", "fw/twsbr_fw_avr.hex", "fw/twsbr_fw_cm3.elf",
                 "hil/exp1/balance.png", "hil/exp1_sensor/metrics.json"):
        assert (work / "out" / made).is_file(), made
