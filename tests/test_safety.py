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
