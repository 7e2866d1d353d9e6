"""twsbr reproduce and twsbr sweep, reduced: the report's numbers come from its runs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from twsbr.cli import main
from twsbr.codegen.gains import gains_of
from twsbr.codegen.pipeline import synthesize
from twsbr.plant.robot import default_robot, parse_robot
from twsbr.hil.experiments import reproduction_plan, run_batch
from twsbr.hil.sweep import sweep
from twsbr.hil.reproduction import cwpei, table3, write_report
from twsbr.plant.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent


def _reduced(robot, out: Path):
    doc, groups = reproduction_plan(robot, controllers=["lmi_smc", "pp_d"], duration=3.0, switching=False)
    results = run_batch(groups, progress=False)
    return doc, results, write_report(robot, doc, results, out, "host", 1.0)


@pytest.fixture(scope="module")
def nominal(tmp_path_factory):
    robot = parse_robot(default_robot().read_text())
    return robot, *_reduced(robot, tmp_path_factory.mktemp("repro"))


def _row(text: str, controller: str, cond: str) -> list[str]:
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[:2] == [controller, cond]:
            return cells
    raise AssertionError(f"no Table 3 row for {controller} {cond}")


def test_report_is_written_from_the_runs(nominal):
    robot, doc, results, readme = nominal
    text = readme.read_text()
    assert "## Table 3" in text and "## Per" in text and "## Errata" in text and "## Assumptions" in text
    rows = table3(results)
    r = next(r for r in rows if r["controller"] == "lmi_smc" and r["condition"] == "exp1")
    # the CWPEI in the table is Eq. 70 of that run's IATE and IAPE and the steering run's IASA
    assert r["CWPEI"] == pytest.approx(cwpei(r["IATE"], r["IAPE"], r["IASA"], r["duration"], 0.1, 1.0))
    cells = _row(text, "lmi_smc", "exp1")
    assert float(cells[2]) == pytest.approx(r["IATE"], rel=1e-2)
    assert cells[6] == "0.301"  # the paper's printed IATE beside ours
    for fig in ("fig4_exp1.png", "fig8_lmi_smc.png", "fig12_steering.png", "fig14_cwpei.png"):
        assert (readme.parent / fig).read_bytes()[:4] == b"\x89PNG"
    data = json.loads((readme.parent / "results.json").read_text())
    assert len(data["table3"]) == 8


def test_changing_a_parameter_changes_the_table(nominal, tmp_path):
    robot, _, results, readme = nominal
    heavier = parse_robot(default_robot().read_text().replace("M = 0.703", "M = 0.9"))
    _, results2, readme2 = _reduced(heavier, tmp_path)
    a = _row(readme.read_text(), "lmi_smc", "exp1")
    b = _row(readme2.read_text(), "lmi_smc", "exp1")
    assert a[2:6] != b[2:6]
    assert a[6:10] == b[6:10]  # the paper's columns do not move


def test_reproduce_command(tmp_path, capsys):
    assert main(["reproduce", "-o", str(tmp_path), "--controllers", "lmi_smc", "--duration", "2", "--no-switching"]) == 0
    assert "runs on host" in capsys.readouterr().out
    assert (tmp_path / "README.md").is_file()


def test_sweep_is_seeded_and_scored(tmp_path):
    robot = parse_robot(default_robot().read_text())
    sc = load_scenario(ROOT / "scenarios/exp1.toml")
    ranges = {"M": [0.8, 1.2], "H": [0.9, 1.1]}
    gains = gains_of(synthesize(robot))
    r1, _, d1, _ = sweep(gains, "lmi_smc", "steering", ranges, 6, 7, sc, target="python", progress=False)
    r2, _, d2, _ = sweep(gains, "lmi_smc", "steering", ranges, 6, 7, sc, target="python", progress=False)
    np.testing.assert_array_equal(d1, d2)
    assert [r.metrics["CWPEI_percent"] for r in r1] == [r.metrics["CWPEI_percent"] for r in r2]
    assert len({round(r.metrics["CWPEI_percent"], 9) for r in r1}) == 6  # different plants, different scores


def test_sweep_command_through_the_firmware(tmp_path, capsys):
    gains = ROOT / "firmware/generated/gains.json"
    assert main(["sweep", "-n", "4", "--duration", "3", "--gains", str(gains), "-o", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"4 runs on sil: \d+ balanced, \d+ not settled, \d+ fell, \d+ cut off, 0 void", out) and "runs/s" in out
    s = json.loads((tmp_path / "sweep.json").read_text())
    assert s["runs"] == 4 and 0 <= s["balanced_share"] <= 1 and s["runs_per_second"] > 0
    assert (tmp_path / "cwpei_hist.png").is_file() and len((tmp_path / "samples.csv").read_text().splitlines()) == 5
    assert main(["sweep", "-n", "2", "--gains", str(gains), "--ranges", str(ROOT / "robots/paper.toml"), "-o", str(tmp_path)]) == 2
    # a share of balanced runs below --min-balanced is a failed check
    assert main(["sweep", "-n", "4", "--duration", "1", "--gains", str(gains), "--ranges", str(tmp_path / "wide.toml"),
                 "--min-balanced", "1.0", "-o", str(tmp_path)]) == 2  # no such file: an input error
    (tmp_path / "wide.toml").write_text("[ranges]\nM = [4.0, 8.0]\nH = [2.0, 4.0]\n")
    assert main(["sweep", "-n", "4", "--duration", "2", "--gains", str(gains), "--ranges", str(tmp_path / "wide.toml"),
                 "--min-balanced", "1.0", "-o", str(tmp_path)]) == 1
