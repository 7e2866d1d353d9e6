"""The readings search (hil/readings.py): a reading that reproduces a printed number does so
within the stated tolerance, recomputed from its own run; one that does not, does not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twsbr import resources
from twsbr.codegen import paper
from twsbr.hil.finestep import fine_run
from twsbr.plant.scenario import load_scenario
from twsbr.hil import readings
from twsbr.hil.experiments import _gains
from twsbr.hil.metrics import score
from twsbr.plant.robot import default_robot, parse_robot


@pytest.fixture(scope="module")
def pp():
    g = _gains(parse_robot(default_robot().read_text()), ["pp"])
    law = g.controller("pp").law
    return g, law, readings.search("pp", g, law, experiments=("1", "2"))


def _direct(gains, law, exp: str, r: readings.Reading) -> tuple[float, float]:
    """IATE and IAPE of reading r written out from its definition, on a fresh run."""
    run = readings.simulate(gains, law, exp, r.setup(exp))
    n = int(round(r.window / run.T)) + 1
    t, x = run.t[:n], run.x[:n]
    R, W = gains.plant.R, gains.plant.W
    k = 180 / math.pi if r.units == "deg" else 1.0
    theta_r, theta_l = x[:, 0] + W * x[:, 4] / (2 * R), x[:, 0] - W * x[:, 4] / (2 * R)
    wheel = {"theta": k * np.abs(x[:, 0]), "R theta": R * np.abs(x[:, 0]), "dtheta": k * np.abs(x[:, 2]),
             "per wheel": k * (np.abs(theta_l) + np.abs(theta_r))}[r.wheel]
    e = wheel + k * np.abs(x[:, 1])
    iate, iape = np.trapezoid(e, t), np.trapezoid(t * e, t)
    if r.norm == "by window":
        iate, iape = iate / r.window, iape / r.window**2
    return float(iate), float(iape)


def test_the_search_enumerates_every_reading(pp):
    _, _, data = pp
    assert len(list(readings.readings_of("1"))) == 2 * 2 * 2 * 4 * 3 * 2 * 2  # no disturbance or change axis in exp. 1
    assert len(list(readings.readings_of("2"))) == 2 * len(list(readings.readings_of("1")))
    assert len(data[("pp", "1")]) == 8 and len(data[("pp", "2")]) == 16  # one run per set-up
    assert readings.Reading().differs() == "ours"


def test_our_reading_is_our_table3(pp):
    g, law, data = pp
    run = fine_run(g.plant, load_scenario(resources.scenario("exp1")), law, None, g.actuator, g.T)  # 10 s, every T
    m = score(run)
    assert readings.metrics(data[("pp", "1")][readings.Reading().setup("1")], readings.Reading()) == pytest.approx(
        (m["IATE"], m["IAPE"]), rel=1e-12)


def test_a_reading_that_reproduces_does_so_within_the_tolerance(pp):
    g, law, data = pp
    out = readings.rows(data)
    checked = 0
    for e in out["one"] + out["best"] + [b[k] for b in out["best"] for k in ("best_IATE", "best_IAPE")]:
        r = next(r for r in readings.readings_of(e["exp"]) if r.differs() == e["reading"])
        iate, iape = _direct(g, law, e["exp"], r)
        assert (iate, iape) == pytest.approx((e["IATE"], e["IAPE"]), rel=1e-9)
        for q, v in (("IATE", iate), ("IAPE", iape)):
            printed = e[f"paper_{q}"]
            assert e[f"{q}_ok"] == (abs(v / printed - 1) <= readings.TOLERANCE)
        checked += 1
    assert checked > 20


def test_the_verdict_follows_the_printed_number(pp, monkeypatch):
    g, law, data = pp
    r = readings.Reading(wheel="R theta", window=5.0)
    iate, iape = readings.metrics(data[("pp", "1")][r.setup("1")], r)
    table = dict(paper.TABLE3)
    for factor, expect in ((1.04, True), (0.96, True), (1.06, False)):
        table[("1", "pp")] = (iate * factor, iape * factor, 0.62, 19.21)
        monkeypatch.setattr(paper, "TABLE3", table)
        e = readings.evaluate(data, "pp", "1", r)
        assert e["both"] is expect and e["IATE_ok"] is expect and e["IAPE_ok"] is expect
    table[("1", "pp")] = (iate, iape * 1.2, 0.62, 19.21)
    best = next(b for b in readings.rows(data)["best"] if b["exp"] == "1")
    assert best["n_IATE"] >= 1 and best["reading"] != "ours"
