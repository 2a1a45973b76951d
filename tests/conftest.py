"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest

import ddp_baseline
from orbit_env import Scenario


@pytest.fixture(scope="session")
def paper() -> tuple[Scenario, ddp_baseline.DDPResult]:
    """The paper case and its DDP solution (MEE), solved once per test session."""
    scenario = Scenario.paper()
    res = ddp_baseline.solve(scenario)
    assert res.converged, res.status
    return scenario, res
