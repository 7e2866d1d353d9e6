"""Outputs (docs/hil.md, "Outputs"): a run directory holds one run; a new run of the same command
replaces it and leaves none of its files, a directory holding anything else is refused unless
--overwrite; export never overwrites a file it did not write and removes what its previous export
wrote that this one does not; a file that cannot be written is a named error, never a traceback."""

from __future__ import annotations

import errno
import json
import os
import subprocess
from pathlib import Path

import pytest

from twsbr.cli import main
from twsbr.codegen.build import tool
from twsbr.fsutil import MANIFEST, OutputError, atomic_writer

ROOT = Path(__file__).resolve().parent.parent
GAINS = ROOT / "firmware/generated/gains.json"
EXP1 = ROOT / "scenarios/exp1.toml"


def _hil(out: Path, *extra: str) -> int:
    return main(["hil", "--scenario", str(EXP1), "--gains", str(GAINS), "--target", "sil", "-o", str(out), "-q", *extra])


def test_a_run_replaces_the_run_before_it_and_nothing_else(tmp_path, capsys):
    out = tmp_path / "run"
    assert _hil(out) == 0 and (out / "balance.png").is_file()
    assert _hil(out, "--no-plot") == 0  # the same command again: its run replaced, the old plot gone
    assert not (out / "balance.png").exists() and (out / "trajectory.csv").is_file()
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["command"] == "hil" and "balance.png" not in manifest["files"]
    assert set(manifest["files"]) == {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()
                                      and p.name not in (MANIFEST, ".twsbr.lock")}
    # another command's run, or a user's file, is not replaced unless asked
    assert main(["sweep", "-n", "2", "--gains", str(GAINS), "-o", str(out), "--no-plot", "-q"]) == 2
    assert "holds the outputs of `twsbr hil`" in capsys.readouterr().err
    (out / "notes.txt").write_text("mine\n")
    os.remove(out / MANIFEST)
    assert _hil(out) == 2
    err = capsys.readouterr().err
    assert "holds files twsbr did not write (firmware/" in err and "--overwrite" in err
    assert (out / "notes.txt").read_text() == "mine\n"
    assert _hil(out, "--overwrite") == 0 and (out / "notes.txt").read_text() == "mine\n"


def test_a_users_trajectory_is_never_overwritten(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "trajectory.csv").write_text("t,mine\n")
    assert _hil(out) == 2
    assert "holds files twsbr did not write (trajectory.csv)" in capsys.readouterr().err
    assert (out / "trajectory.csv").read_text() == "t,mine\n" and sorted(p.name for p in out.iterdir()) == ["trajectory.csv"]


def _export(kind: str, dst: Path, profile: str, *extra: str) -> int:
    return main(["export", f"--{kind}", str(dst), "--gains", str(GAINS), "--profile", profile, "-q", *extra])


@pytest.mark.parametrize("kind, theirs", [("platformio", "platformio.ini"), ("platformio", "src/main.c"),
                                          ("arduino", "library.properties")])
def test_export_never_overwrites_a_file_it_did_not_write(kind, theirs, tmp_path, capsys):
    dst = tmp_path / "proj"
    (dst / theirs).parent.mkdir(parents=True)
    (dst / theirs).write_text("; the user's\n")
    (dst / "README.md").write_text("the user's notes\n")
    assert _export(kind, dst, "standalone") == 2
    assert f"would overwrite ({theirs})" in capsys.readouterr().err
    assert (dst / theirs).read_text() == "; the user's\n"
    assert _export(kind, dst, "standalone", "--overwrite") == 0  # asked: it does
    assert (dst / theirs).read_text() != "; the user's\n" and (dst / "README.md").read_text() == "the user's notes\n"


def test_export_again_removes_what_its_previous_export_wrote_and_this_one_does_not(tmp_path):
    """standalone+telemetry, then standalone into the same project: the link's sources go, the
    user's file stays, and the project builds with the flags of its platformio.ini."""
    import configparser

    dst = tmp_path / "pio"
    assert _export("platformio", dst, "standalone+telemetry") == 0
    assert (dst / "src/twsbr_link.c").is_file() and (dst / "src/twsbr_proto.c").is_file()
    (dst / "src/user_extra.txt").write_text("mine\n")
    assert _export("platformio", dst, "standalone") == 0
    assert not (dst / "src/twsbr_link.c").exists() and not (dst / "src/twsbr_proto.c").exists()
    assert (dst / "src/user_extra.txt").read_text() == "mine\n"
    manifest = json.loads((dst / MANIFEST).read_text())
    assert manifest["command"] == "export" and "src/twsbr_link.c" not in manifest["files"]
    ini = configparser.ConfigParser()
    ini.read(dst / "platformio.ini")
    e = ini[next(s for s in ini.sections() if s.startswith("env:"))]
    srcs = sorted(map(str, (dst / "src").glob("*.c")))
    proc = subprocess.run([tool("avr-gcc"), f"-mmcu={e['board_build.mcu']}", f"-DF_CPU={e['board_build.f_cpu']}", "-Os",
                           *e["build_flags"].split(), f"-I{dst / 'include'}", *srcs, "-o", str(tmp_path / "p.elf")],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_a_csv_that_cannot_be_written_is_a_named_error(tmp_path, monkeypatch):
    with pytest.raises(OutputError, match="it is a directory"):
        with atomic_writer(tmp_path):
            pass
    with pytest.raises(OutputError, match="the directory .*/nope does not exist"):
        with atomic_writer(tmp_path / "nope" / "t.csv"):
            pass

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr("twsbr.fsutil.os.fsync", full)
    with pytest.raises(OutputError, match="cannot write .*t.csv: No space left on device"):
        with atomic_writer(tmp_path / "t.csv") as fh:
            fh.write("k\n")
    assert list(tmp_path.iterdir()) == []  # nothing half-written, no temporary left


@pytest.mark.parametrize("where, says", [("dir", "it is a directory"), ("missing/t.csv", "does not exist")])
def test_monitor_csv_that_cannot_be_written_is_one_line(tmp_path, capsys, where, says):
    import pty

    master, slave = pty.openpty()
    target = tmp_path if where == "dir" else tmp_path / where
    try:
        rc = main(["monitor", "--port", os.ttyname(slave), "--csv", str(target), "--gains", str(GAINS), "--timeout", "0.2"])
    finally:
        os.close(master)
        os.close(slave)
    err = capsys.readouterr().err
    assert rc == 2 and says in err and len(err.strip().splitlines()) == 1, err


def test_a_scenario_shorter_than_a_period_is_a_named_error(tmp_path, capsys):
    sc = tmp_path / "short.toml"
    sc.write_text('[scenario]\nname = "short"\nduration = 1e-5\nx0 = [0, 0.1, 0, 0, 0, 0]\n')
    assert main(["hil", "--scenario", str(sc), "--gains", str(GAINS), "--target", "sil", "-o", str(tmp_path / "o")]) == 2
    assert "duration = 1e-05 s is shorter than one period T = 0.01 s" in capsys.readouterr().err
    assert not (tmp_path / "o" / "trajectory.csv").exists()
