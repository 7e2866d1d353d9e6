"""Safety that configuration cannot defeat: limits checked in the domain the firmware compares
in, an estimator that cannot overflow, faults as verdicts (issue 17)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from twsbr.codegen.build import FIRMWARE, build_host_program

ROOT = Path(__file__).resolve().parent.parent
GEN = ROOT / "firmware/generated"


@pytest.fixture(scope="module")
def est_hold(tmp_path_factory):
    out = tmp_path_factory.mktemp("est") / "est_hold"
    return build_host_program(GEN, [FIRMWARE / "src/twsbr_estimator.c", ROOT / "tests/c/est_hold.c"], out, sanitize=True)


@pytest.mark.parametrize("gyro, acc_x", [(32767, 32767), (-32768, -32768), (32767, -32768), (-32768, 16384)])
def test_the_estimator_survives_any_sensor_input_held_forever(est_hold, gyro, acc_x):
    """Saturated sensors for 10^5 periods (1000 s at 10 ms), under ASan + UBSan: no overflow, and
    the pitch estimate never wraps to the other side (it used to flip every ~216 s)."""
    from twsbr.contract import load_gains
    from twsbr.qformat import signals_for

    lim = signals_for(load_gains(GEN / "gains.json").envelope)["psi"].limit_q
    proc = subprocess.run([str(est_hold), "100000", "0", "0", str(gyro), str(acc_x), "0"], capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr, proc.stderr[-2000:]
    lo, hi, last = map(int, proc.stdout.split()[1:])  # over the last 500 s
    # the gyro (0.1 rad a period) outweighs the accelerometer's pull (T/filter_tau of the gap):
    # the estimate sits against the envelope on the gyro's side, all the time
    assert lo == hi == last == (lim if gyro > 0 else -lim)


def test_past_the_tip_over_limit_the_motors_are_never_driven():
    """From psi 0.28 rad spinning at 20 rad/s (it used to keep 73 of 300 periods driven past
    0.8 rad): in every period whose sample the firmware saw beyond the tip-over limit, and in
    every period after, the commanded duties are zero."""
    import dataclasses

    from twsbr.codegen.quantise import quantise
    from twsbr.contract import load_gains
    from twsbr.hil.session import firmware_controller, firmware_run
    from twsbr.plant.scenario import load_scenario

    doc = load_gains(GEN / "gains.json")
    fp = quantise(doc, doc.pair())
    sc = dataclasses.replace(load_scenario(ROOT / "scenarios/exp1.toml"), duration=3.0, x0=(0.0, 0.28, 0.0, 20.0, 0.0, 0.0))
    with firmware_controller("sil", doc, fp, GEN, sc) as ctrl:
        run = firmware_run(doc, sc, ctrl)
    psi = fp.signals["psi"]
    tip_q = psi.to_q(doc.safety.tip_over)
    seen = [abs(psi.to_q(p)) for p in run.x[:-1, 1]]  # what the firmware compared, period by period
    first = next(k for k, q in enumerate(seen) if q > tip_q)
    assert abs(run.x[:, 1]).max() > 1.0  # it did go over
    assert (run.duty[first:] == 0).all() and (run.duty[:first] != 0).any()
    assert run.faults[first] & 0x02  # and it says why: tip-over


def test_ctrl_c_ends_a_sweep_with_one_line(tmp_path):
    """Interrupted, a sweep stops its workers and says so in one line (exit 130, no traceback)."""
    import signal
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-m", "twsbr.cli", "sweep", "-n", "40000", "--gains", str(GEN / "gains.json"),
                             "--no-plot", "-o", str(tmp_path / "out")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)  # well into the runs (the command's own start takes about a second)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == ["twsbr sweep: interrupted"]
