"""A balance reference through a regulating firmware (section 5's drive).

The generated laws regulate the balance state to zero and the protocol carries a
steering reference only.  To drive the robot along a line, the harness gives the
controller the *error* state ``x - x_r`` with ``x_r = [theta_r, 0, dtheta_r, 0]`` from the
scenario's ``[drive]`` ramp (:meth:`~twsbr.plant.scenario.Scenario.theta_ref`), so the
unchanged firmware tracks the ramp; the plant, the record and the scores keep the true
state.  Why this and not a reference input in the protocol: docs/reproduction-settings.md.

Ideal-state mode only: in sensor mode the firmware estimates its own state from the
encoders and the IMU, and a balance reference would have to enter the firmware.
"""

from __future__ import annotations

from twsbr.errors import TwsbrError
from twsbr.plant.loop import Command, Controller, Observation
from twsbr.plant.scenario import Scenario


class DriveController:
    """``inner`` given the error state of the scenario's ramp instead of the state."""

    def __init__(self, inner: Controller, scenario: Scenario, R: float):
        self.inner, self.scenario, self.R = inner, scenario, R
        self.balance, self.steering, self.target = inner.balance, inner.steering, inner.target
        self.transport, self.realtime, self.hold = inner.transport, inner.realtime, inner.hold

    def _error(self, obs: Observation) -> Observation:
        theta_r, dtheta_r = self.scenario.theta_ref(obs.t, self.R)
        x = obs.x
        return obs._replace(x=(x[0] - theta_r, x[1], x[2] - dtheta_r, x[3], x[4], x[5]))

    def start(self, obs: Observation, held=()) -> None:
        self.inner.start(self._error(obs), held)

    def step(self, obs: Observation) -> Command:
        return self.inner.step(self._error(obs))

    def finish(self) -> None:
        self.inner.finish()

    def __getattr__(self, name: str):  # link counters, deadline misses: the inner controller's
        return getattr(self.inner, name)


def with_drive(controller: Controller, scenario: Scenario, R: float) -> Controller:
    """``controller`` itself, or wrapped in a :class:`DriveController` when the scenario drives.

    Raises
    ------
    TwsbrError
        For a driving scenario in sensor mode.
    """
    if not scenario.drives:
        return controller
    if scenario.mode != "ideal":
        raise TwsbrError(f"scenario {scenario.name}: a [drive] runs on the ideal state only (in sensor mode the firmware "
                         "estimates the absolute state itself; docs/reproduction-settings.md)")
    return DriveController(controller, scenario, R)
