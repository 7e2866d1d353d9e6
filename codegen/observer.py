"""The estimator's design: steady-state Kalman filters from the robot's model and sensors.

Stage ``synthesis`` designs the estimator beside the laws (docs/sensors.md).  What a
robot measures every period T:

* the encoders: ``theta = (ticks_l + ticks_r) pi / cpr`` and
  ``phi = (ticks_r - ticks_l) 2 pi R / (W cpr)``, quantised (variance of a floored
  tick, ``(2 pi / cpr)^2 / 12`` per wheel);
* the gyro: ``dpsi + b`` with a bias ``b`` that walks (``gyro_bias_walk``) and white
  noise ``gyro_noise_density sqrt(bandwidth)``;
* the accelerometer along the body's x axis: the specific force
  ``g sin psi - R ddtheta - L ddpsi`` (the linear acceleration corrupts the pitch it
  measures; linearised, the accelerations are rows of ``A1 x + b1 u``), with white
  noise ``acc_noise_density sqrt(bandwidth)``.

The balance filter's state is ``[theta, psi, dtheta, dpsi, b]`` on the ZOH model of
the robot (the derived matrices: the estimator models the robot, whatever model the
laws were designed on) with the bias as a random walk; the process noise is an
unmodelled input of ``input_noise`` volts.  The steady-state gain ``L`` comes from
the discrete Riccati equation; the filter runs in its current form (the estimate at
``t_k`` uses the readings of ``t_k``)::

    xh[k] = M xh[k-1] + N u[k-1] + L y[k],   M = (I - L C) A,   N = (I - L C) B - L D

(``D``: the accelerometer at ``t_k`` feels the input held over the last period).  The
filter is invariant to the wheels' absolute angle (the first column of ``A`` is
``e1``), so the firmware's form keeps ``theta_hat - theta_enc`` as its first state and
takes the encoder increment: bounded inputs, a bounded state (:class:`~twsbr.contract.Filter`).
The steering filter is the same over ``[phi, dphi]`` with ``phi`` from the encoders.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from twsbr.contract import (BALANCE_FILTER_INPUTS, BALANCE_FILTER_STATES, STEERING_FILTER_INPUTS, STEERING_FILTER_STATES,
                            Estimator, FrozenMap, Filter)
from twsbr.errors import SynthesisError
from twsbr.plant.model import LinearModel, linear_model
from twsbr.plant.robot import Robot

# Numerical floor of the process noise: keeps the Riccati equation well posed for states
# the input noise does not reach directly (theta, psi); far below any physical noise.
Q_FLOOR = 1e-12


def noise_model(robot: Robot) -> dict[str, float]:
    """Per-sample standard deviations of every measurement, SI units."""
    s, p = robot.sensors, robot.plant
    tick = 2 * math.pi / s.encoder_cpr
    return {
        "theta_enc": tick / math.sqrt(24.0),  # the mean of two floored wheel angles
        "phi_enc": tick * p.R / p.W / math.sqrt(6.0),  # R / W times the difference of two
        "gyro": s.gyro_sigma,
        "acc_x": s.acc_sigma * p.g,
        "input": robot.estimator.input_noise,
        "gyro_bias_walk": s.gyro_bias_walk * math.sqrt(robot.T),
    }


def _kalman(A, B, C, D, Q, R, what: str):
    """Steady-state current-form filter matrices (M, N, L) and the a-posteriori covariance."""
    try:
        P = scipy.linalg.solve_discrete_are(A.T, C.T, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SynthesisError(f"{what}: the Kalman filter's Riccati equation has no stabilising solution ({exc})") from None
    S = C @ P @ C.T + R
    L = np.linalg.solve(S.T, (P @ C.T).T).T
    n = A.shape[0]
    M = (np.eye(n) - L @ C) @ A
    N = (np.eye(n) - L @ C) @ B - L @ D
    P_post = (np.eye(n) - L @ C) @ P
    rho = float(np.max(np.abs(np.linalg.eigvals(M))))
    if not np.all(np.isfinite(M)) or rho >= 1:
        raise SynthesisError(f"{what}: the Kalman filter's error dynamics have spectral radius {rho:.4g} >= 1")
    return M, N, L, P_post, rho


def _firmware_form(M, N, L, P_post, rho, states, inputs, measured_first) -> Filter:
    """``z = [xh_0 - enc, xh_1, ...]`` with the encoder increment as input (module docstring)."""
    n = M.shape[0]
    G = np.hstack([N, L])
    G[0, 1] -= 1.0  # z_0 = xh_0 - enc: the increment enters as (L_00 - 1)
    assert np.allclose(M[:, 0] + L[:, 0], np.eye(n)[:, 0], atol=1e-9), measured_first
    std = np.sqrt(np.maximum(np.diag(P_post), 0.0))
    return Filter(states, inputs, tuple(map(tuple, M)), tuple(map(tuple, G)), tuple(std), rho)


def balance_measurements(plant, model: LinearModel) -> tuple[np.ndarray, np.ndarray]:
    """``y = C x + D u[k-1]`` of the balance plant state: encoders' theta, gyro (without its
    bias), accelerometer x (m/s^2)."""
    p = plant
    C = np.zeros((3, 4))
    D = np.zeros((3, 1))
    C[0, 0] = 1.0
    C[1, 3] = 1.0
    C[2] = p.g * np.eye(4)[1] - p.R * model.A1[2] - p.L * model.A1[3]  # g psi - R ddtheta - L ddpsi
    D[2, 0] = -p.R * model.b1[2, 0] - p.L * model.b1[3, 0]
    return C, D


def balance_filter(robot: Robot, model: LinearModel, noise: dict[str, float]) -> Filter:
    A = np.zeros((5, 5))
    A[:4, :4] = model.A1d
    A[4, 4] = 1.0
    B = np.zeros((5, 1))
    B[:4] = model.b1d
    Cx, D = balance_measurements(robot.plant, model)
    C = np.hstack([Cx, np.array([[0.0], [1.0], [0.0]])])  # the gyro reads dpsi + b
    Q = np.zeros((5, 5))
    Q[:4, :4] = model.b1d @ model.b1d.T * noise["input"] ** 2
    Q[4, 4] = noise["gyro_bias_walk"] ** 2
    Q += Q_FLOOR * np.eye(5)
    R = np.diag([noise["theta_enc"] ** 2, noise["gyro"] ** 2, noise["acc_x"] ** 2])
    return _firmware_form(*_kalman(A, B, C, D, Q, R, "balance estimator"), BALANCE_FILTER_STATES, BALANCE_FILTER_INPUTS, "theta")


def steering_filter(robot: Robot, model: LinearModel, noise: dict[str, float]) -> Filter:
    A, B = model.A2d, model.b2d
    C = np.array([[1.0, 0.0]])
    D = np.zeros((1, 1))
    Q = B @ B.T * noise["input"] ** 2 + Q_FLOOR * np.eye(2)
    R = np.array([[noise["phi_enc"] ** 2]])
    return _firmware_form(*_kalman(A, B, C, D, Q, R, "steering estimator"), STEERING_FILTER_STATES, STEERING_FILTER_INPUTS, "phi")


def design_estimator(robot: Robot) -> Estimator:
    """The robot's estimator: its settings, noise model and (Kalman) filters.

    Raises
    ------
    SynthesisError
        If a Kalman filter has no stabilising steady state, naming the subsystem.
    """
    settings = robot.estimator
    noise = noise_model(robot)
    balance = steering = None
    if settings.kind == "kalman":
        model = linear_model(robot.plant, robot.T, "derived")
        balance = balance_filter(robot, model, noise)
        steering = steering_filter(robot, model, noise)
    return Estimator(settings, settings.calibration_log2(robot.T), FrozenMap(noise), balance, steering)


def standard_form(f: Filter) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(M, N, L)`` of ``xh[k] = M xh[k-1] + N u[k-1] + L y[k]`` with the encoders' absolute
    angle as the first measurement (undoing :func:`_firmware_form`)."""
    M, G = np.array(f.M), np.array(f.G)
    L = G[:, 1:].copy()
    L[0, 0] += 1.0
    return M, G[:, :1], L


def complementary_forms(robot_or_gains) -> tuple[tuple, tuple]:
    """The complementary filter's balance and steering ``(M, N, L)`` (its calibrated bias is
    an offset, not a state; the clamps are left out: near the origin they do not act).

    Balance over ``[theta, psi, dtheta, dpsi]`` with ``y = [theta_enc, gyro, acc_x]``::

        theta = theta_enc,  dpsi = gyro,
        psi = (1 - c) (psi + T gyro) + c acc_x / g,            c = T / filter_tau
        dtheta = (1 - b) dtheta + b (theta_enc - theta) / T,    b = T / (rate_tau + T)
    """
    g, T = robot_or_gains.plant.g, robot_or_gains.T
    s = robot_or_gains.sensors
    c, b = T / s.filter_tau, T / (s.rate_tau + T)
    M = np.zeros((4, 4))
    L = np.zeros((4, 3))
    L[0, 0] = 1.0
    M[1, 1], L[1, 1], L[1, 2] = 1 - c, (1 - c) * T, c / g
    M[2, 2], M[2, 0], L[2, 0] = 1 - b, -b / T, b / T
    L[3, 1] = 1.0
    Ms = np.array([[0.0, 0.0], [-b / T, 1 - b]])
    Ls = np.array([[1.0], [b / T]])
    return (M, np.zeros((4, 1)), L), (Ms, np.zeros((2, 1)), Ls)
