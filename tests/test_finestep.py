"""The paper's setting (hil/finestep.py): the traced C loop is run_loop, bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from twsbr import resources
from twsbr.hil.experiments import _gains
from twsbr.hil.finestep import FineStepError, Sym, _Tape, fine_run, linear_derivative
from twsbr.plant.loop import LawController, run_loop
from twsbr.plant.model import A1_PRINTED, A2_PRINTED, B1_PRINTED, B2_PRINTED
from twsbr.plant.robot import default_robot, parse_robot, replace_design
from twsbr.plant.scenario import load_scenario


@pytest.fixture(scope="module")
def robot():
    return parse_robot(default_robot().read_text())


@pytest.fixture(scope="module")
def gains(robot):
    return _gains(robot, ["lmi_smc", "pp", "steering", "steering_pp"])


def _sc(name: str, duration: float = 0.6, **changes):
    return dataclasses.replace(load_scenario(resources.scenario(name)), duration=duration, **changes)


def _same(a, b) -> None:
    for f in ("t", "x", "v", "v_cmd", "s", "ref"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert a.diverged_at == b.diverged_at


@pytest.mark.parametrize("balance, steering, scenario, T, substeps", [
    ("lmi_smc", "steering", "exp1", 1e-4, 1),     # the paper's setting
    ("lmi_smc", "steering", "exp2", 1e-2, 1),     # the firmware's period, the balance disturbance
    ("pp", "steering_pp", "steering", 1e-3, 3),   # linear laws, the sine reference, the yaw disturbance, substeps
    ("lmi_smc", "steering", "exp3_H", 1e-3, 1),   # a plant change
    ("lmi_smc", "steering", "steering_eq39", 1e-3, 1),  # the printed steering plant
])
def test_the_kernel_is_run_loop_bit_for_bit(gains, balance, steering, scenario, T, substeps):
    pair = gains.pair(balance, steering, force=True)
    sc = _sc(scenario)
    ref = run_loop(gains.plant, sc, LawController(pair.balance.law, pair.steering.law, gains.actuator, pair.names), T, substeps)
    fine = fine_run(gains.plant, sc, pair.balance.law, pair.steering.law, gains.actuator, T, substeps, names=pair.names)
    _same(ref, fine)
    assert fine.T == T and fine.balance == balance


@pytest.mark.parametrize("switching", ["sgn", "tanh", "cont"])
def test_every_switching_function(robot, switching):
    g = _gains(replace_design(replace_design(robot, "lmi_smc", switching=switching), "steering", switching=switching),
               ["lmi_smc", "steering"])
    pair = g.pair("lmi_smc", "steering", force=True)
    sc = _sc("steering", 0.4)
    ref = run_loop(g.plant, sc, LawController(pair.balance.law, pair.steering.law, g.actuator), 1e-3, 1)
    fine = fine_run(g.plant, sc, pair.balance.law, pair.steering.law, g.actuator, 1e-3)
    if switching == "tanh":  # numpy's tanh may be its own SIMD one, not libm's: a last-bit difference
        np.testing.assert_allclose(fine.x, ref.x, rtol=1e-9, atol=1e-12)
    else:
        _same(ref, fine)


def test_a_diverging_run_is_recorded_as_run_loop_records_it(gains):
    pair = gains.pair("pp", None, force=True)
    bad = dataclasses.replace(pair.balance.law, K=tuple(-k for k in pair.balance.law.K))  # positive feedback
    sc = _sc("exp1", 5.0)
    ref = run_loop(gains.plant, sc, LawController(bad, None, gains.actuator), 1e-2, 1)
    fine = fine_run(gains.plant, sc, bad, None, gains.actuator, 1e-2)
    assert ref.diverged_at is not None
    _same(ref, fine)


def test_the_linear_plant_is_the_printed_model(gains):
    f = linear_derivative(A1_PRINTED, B1_PRINTED, A2_PRINTED, B2_PRINTED)
    x, v = np.array([0.1, -0.2, 0.3, 0.4, 0.5, -0.6]), np.array([1.5, -0.5])
    d = f(tuple(x), *v, 0.2, 3.0)
    np.testing.assert_allclose(d[:4], A1_PRINTED @ x[:4] + B1_PRINTED @ (v + 0.1), rtol=1e-14)
    np.testing.assert_allclose(d[4:], A2_PRINTED @ x[4:] + B2_PRINTED @ v + [0.0, 3.0], rtol=1e-14)
    # and the kernel integrates that one: against RK4 in numpy of the same f
    pair = gains.pair("pp", None, force=True)
    sc = _sc("exp1", 0.5)
    lin = (A1_PRINTED, B1_PRINTED, A2_PRINTED, B2_PRINTED)
    run = fine_run(gains.plant, sc, pair.balance.law, None, gains.actuator, 1e-3, linear=lin)
    A = np.zeros((6, 6))
    A[:4, :4], A[4:, 4:] = A1_PRINTED, A2_PRINTED
    Kx = np.zeros(6)
    Kx[:4] = pair.balance.law.K
    assert np.max(np.abs(run.v)) < gains.actuator.limit  # no clamp: the loop is linear
    h = 1e-3
    x = np.array(sc.x0, dtype=float)
    for _ in range(len(run.t) - 1):  # u1 = -K x held over each period, RK4 in numpy
        u = -Kx @ x
        b = np.r_[B1_PRINTED[:, 0], 0, 0] * u
        k1 = A @ x + b
        k2 = A @ (x + h / 2 * k1) + b
        k3 = A @ (x + h / 2 * k2) + b
        k4 = A @ (x + h * k3) + b
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(run.x[-1], x, rtol=1e-9, atol=1e-12)


def test_what_the_kernel_refuses(gains):
    pair = gains.pair("lmi_smc", "steering", force=True)
    with pytest.raises(FineStepError, match="ideal state only"):
        fine_run(gains.plant, _sc("exp1_sensor"), pair.balance.law, None, gains.actuator)
    with pytest.raises(FineStepError, match="in that order"):
        fine_run(gains.plant, _sc("exp1"), pair.steering.law, pair.balance.law, gains.actuator)
    with pytest.raises(FineStepError, match="at least one period"):
        fine_run(gains.plant, _sc("exp1", 1e-5), pair.balance.law, None, gains.actuator, 1e-4)
    tape = _Tape()
    with pytest.raises(FineStepError, match="branches on a traced value"):
        bool(Sym(tape, "x", False) > 0)
