"""Verdicts sealed to their law (docs/gains-json.md, "seal") and safety limits that physics bounds
(docs/robot-file.md, "Safety limits"): a hand-edited gains.json is refused by render, build,
export and flash, naming the block; one whose seal was recomputed over the edit is refused by
the re-verification of the pair; every unsafe configuration is refused with its reason."""

from __future__ import annotations

import copy
import json
import shutil
import sys
from pathlib import Path

import pytest

from twsbr.cli import main
from twsbr.contract import UNSEALED, gains_from_document, load_gains, seal_blocks, sealed

sys.path.insert(0, str(Path(__file__).parent))
from stk500_board import Stk500Board  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
GEN = ROOT / "firmware/generated"
BASE = json.loads((GEN / "gains.json").read_text())
PAPER = (ROOT / "robots/paper.toml").read_text()


PAIR = [BASE["firmware"]["balance"], BASE["firmware"]["steering"]]  # what render emits by default
BALANCE = PAIR[0]


def _negated(d):
    d["controllers"][BALANCE]["law"]["K"] = [-k for k in d["controllers"][BALANCE]["law"]["K"]]


def _softened(d):
    d["controllers"][BALANCE]["law"]["K"] = [0.05 * k for k in d["controllers"][BALANCE]["law"]["K"]]


def _heavier(d):
    d["plant"]["M"] *= 1.5


def _supply(d):
    d["actuator"].update(supply_voltage=12.0, limit=12.0)


def _robot(d):
    d["robot"]["sha256"] = "0" * 64


EDITS = {"negated K": (_negated, f"controllers.{BALANCE}"), "softened K": (_softened, f"controllers.{BALANCE}"),
         "stale plant": (_heavier, "plant"), "stale supply": (_supply, "actuator"), "zeroed robot.sha256": (_robot, "robot")}


def _write(tmp: Path, edit, forge: bool = False) -> Path:
    d = copy.deepcopy(BASE)
    edit(d)
    if forge:  # the seal taken again over the edit: only the re-verification can tell
        d = json.loads(json.dumps(sealed(d)))
    path = tmp / "gains.json"
    path.write_text(json.dumps(d))
    return path


def test_the_seal_covers_every_block_but_the_unsealed_ones():
    g = load_gains(GEN / "gains.json")
    assert g.stale == ()
    want = {k for k in BASE if k not in UNSEALED and k != "controllers"} | {f"controllers.{n}" for n in BASE["controllers"]}
    assert set(g.seal) == want
    # a block the file gains later is sealed by the same rule: present at synthesis, it is covered...
    d = sealed({**copy.deepcopy(BASE), "robust": {"verdict": True}})
    assert "robust" in seal_blocks(d) and gains_from_document(d).stale == ()
    # ... and edited afterwards (or added by hand), it is stale
    d["robust"]["verdict"] = False
    assert gains_from_document(d).stale == ("robust",)
    assert gains_from_document({**copy.deepcopy(BASE), "robust": {}}).stale == ("robust",)
    # the board is not sealed: no verdict depends on its pins (it is checked when read)
    d = copy.deepcopy(BASE)
    d["board"]["led"] = "none"
    assert gains_from_document(d).stale == ()


@pytest.mark.parametrize("edit", list(EDITS))
def test_an_edited_gains_file_is_refused_by_render_export_build_and_flash(edit, tmp_path, capsys):
    change, block = EDITS[edit]
    path = _write(tmp_path, change)
    for argv in (["render", "--gains", str(path), "-o", str(tmp_path / "gen")],
                 ["export", "--arduino", str(tmp_path / "ard"), "--gains", str(path)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert f"the block {block} changed after the verdicts were computed" in err, err
        assert not (tmp_path / "gen").exists() and not (tmp_path / "ard").exists()
    # sources rendered from the good file, beside the edited one: build refuses them
    src = tmp_path / "src"
    shutil.copytree(GEN, src)
    shutil.copy(path, src / "gains.json")
    assert main(["build", "--sources", str(src), "--target", "avr", "-o", str(tmp_path / "fw")]) == 2
    assert f"the block {block} changed" in capsys.readouterr().err


@pytest.mark.parametrize("edit", ["negated K", "softened K", "stale plant"])
def test_a_resealed_edit_is_refused_by_the_re_verification(edit, tmp_path, capsys):
    change, _ = EDITS[edit]
    path = _write(tmp_path, change, forge=True)
    assert main(["render", "--gains", str(path), "-o", str(tmp_path / "gen")]) == 2
    err = capsys.readouterr().err
    assert ("is not the one verified" in err) or ("is not the ZOH model of the plant block" in err), err


def test_build_checks_its_sources_and_flash_its_image(tmp_path, capsys):
    """A build records the gains of its sources (build.json); flash checks the image against the
    record and the gains against their seal; a source edited by hand is not built."""
    src = tmp_path / "src"
    shutil.copytree(GEN, src)
    fw = tmp_path / "fw"
    assert main(["build", "--sources", str(src), "--target", "avr", "--profile", "standalone", "-o", str(fw), "-q"]) == 0
    record = json.loads((fw / "build.json").read_text())
    hexf = fw / "twsbr_fw_avr_standalone.hex"
    assert hexf.name in record["images"] and record["pair"] == PAIR
    board = Stk500Board()
    try:
        assert main(["flash", "--hex", str(hexf), "--port", board.path, "-q"]) == 0
        _write(src, _negated)  # the gains the image came from, edited afterwards
        assert main(["flash", "--hex", str(hexf), "--port", board.path]) == 2
        assert f"the block controllers.{BALANCE} changed" in capsys.readouterr().err
        hexf.write_bytes(hexf.read_bytes().replace(b":00000001FF", b":00000001FF\n"))  # not the recorded image
        assert main(["flash", "--hex", str(hexf), "--port", board.path]) == 2
        assert "is not the image" in capsys.readouterr().err
    finally:
        board.close()
    shutil.copy(GEN / "gains.json", src / "gains.json")
    ctrl = src / "twsbr_ctrl_q.c"
    ctrl.write_text(ctrl.read_text().replace("twsbr_ctrl_step_q", "twsbr_ctrl_step_q", 1) + "\n/* tuned by hand */\n")
    assert main(["build", "--sources", str(src), "--target", "avr", "-o", str(fw)]) == 2
    assert "twsbr_ctrl_q.c is not what" in capsys.readouterr().err


UNSAFE = [
    ("[safety]\ntip_over = 3.0\n", "[safety] tip_over: tip_over = 3 rad: beyond 1.2 rad a robot lying on the floor"),  # envelope 4 rad
    ("[estimator]\ncalibration_time = 1e-9\n", "[estimator] calibration_time: calibration_time = 1e-09 s averages 1 reading"),
    ("[estimator]\nstill_rate = 100\n", "[estimator] still_rate: still_rate = 100 rad/s is 1.73e+05 times the noise"),
    ("[estimator]\nstill_acc = 4\n", "[estimator] still_acc: still_acc = 4 g is 1.51e+03 times the noise"),
    ("[estimator]\nstill_rate = 0.001\n", "the noise alone would restart the calibration forever"),
    ("[safety]\nlink_timeout = 255\n", "[safety] link_timeout: link_timeout = 255 periods is 2.55 s: a lean the firmware"),
    ("[firmware]\nbalance = 'nope'\n", "[firmware] balance = 'nope': synth designs no such balance controller"),
    ("[firmware]\nsteering = 'lmi_smc'\n", "[firmware] steering = 'lmi_smc': synth designs no such steering controller"),
]


@pytest.mark.parametrize("table, reason", UNSAFE, ids=[t.split("\n")[1] for t, _ in UNSAFE])
def test_every_unsafe_configuration_is_refused_with_its_reason(table, reason, tmp_path, capsys):
    robot = tmp_path / "r.toml"
    wide = "tip_over = 3.0" in table  # an envelope that can see it: the physical limit is what refuses it
    robot.write_text((PAPER.replace("psi = 0.8", "psi = 4.0", 1) if wide else PAPER) + "\n" + table)
    assert main(["synth", "--robot", str(robot), "-o", str(tmp_path / "g.json"), "--controller", "lmi_smc"]) == 2
    err = capsys.readouterr().err
    assert reason in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "g.json").exists()
