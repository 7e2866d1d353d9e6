"""Shared fixtures: the bundled robots, synthesised once per session."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from twsbr.codegen.gains import gains_of
from twsbr.codegen.pipeline import synthesize
from twsbr.plant.robot import load_robot

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = ROOT / "robots"

# hypothesis: the same examples on every run, a bounded number of them, and nothing timed
settings.register_profile("twsbr", derandomize=True, max_examples=300, database=None, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("twsbr")


@pytest.fixture(scope="session")
def paper_robot():
    return load_robot(ROBOTS / "paper.toml")


@pytest.fixture(scope="session")
def hoverboard_robot():
    return load_robot(ROBOTS / "hoverboard.toml")


@pytest.fixture(scope="session")
def paper_synthesis(paper_robot):
    return synthesize(paper_robot)


@pytest.fixture(scope="session")
def hoverboard_synthesis(hoverboard_robot):
    return synthesize(hoverboard_robot)


@pytest.fixture(scope="session")
def paper_gains(paper_synthesis):
    """gains.json of the paper robot, as a reader of the file sees it."""
    return gains_of(paper_synthesis)


@pytest.fixture(scope="session")
def hoverboard_gains(hoverboard_synthesis):
    return gains_of(hoverboard_synthesis)


@pytest.fixture(scope="session")
def sim_tools(tmp_path_factory):
    """Our libsimavr harness (library, runner), built once."""
    from twsbr.codegen.build import build_sim_tools

    return build_sim_tools(tmp_path_factory.mktemp("sim"))
