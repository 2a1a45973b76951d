"""Bad input to the scenario's light fields, the solver's options and the result files is
refused by name, and the same instant is one scenario however it is spelled."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ddp_baseline import DDPOptions, solve
from ddp_baseline.solver import MAX_REVOLUTION_SEARCH, MIN_CONTINUATION_STEP_RAD
from orbit_env import Scenario
from orbit_env.shadow import MIN_SMOOTHING_DEG
from orbit_env.sun import canonical_epoch, parse_epoch_utc
from training.references.sets import scenario_key

EPOCH = "2024-06-20T20:51:00Z"


def _shadowed(**fields) -> Scenario:
    return Scenario.paper(**{"epoch_utc": EPOCH, "shadow": "conical", "shadow_smoothing_deg": 2.0, **fields})


# ---------------------------------------------------------------- solver options


def test_the_revolution_search_is_bounded_before_any_work():
    assert MAX_REVOLUTION_SEARCH == 100
    DDPOptions(revolution_search=MAX_REVOLUTION_SEARCH)
    for bad in (MAX_REVOLUTION_SEARCH + 1, 10**9):
        with pytest.raises(ValueError, match=r"revolution_search must be an integer in \[0, 100\]"):
            solve(Scenario.paper(n_stages=40), revolution_search=bad)


@pytest.mark.parametrize("bad", [1e-300, 0.0, -1.0, MIN_CONTINUATION_STEP_RAD / 2, math.nan])
def test_the_continuation_step_has_a_floor(bad):
    with pytest.raises(ValueError, match=r"continuation_step_rad must be a finite number in \[0.001, inf\)"):
        DDPOptions(continuation_step_rad=bad)


def test_the_continuation_floor_itself_is_allowed():
    assert DDPOptions(continuation_step_rad=MIN_CONTINUATION_STEP_RAD).continuation_step_rad == 1e-3


@pytest.mark.parametrize("bad", [0.5, "0.5", None, 1])
def test_a_line_search_that_is_not_a_sequence_is_a_value_error(bad):
    with pytest.raises(ValueError, match="line_search must be a non-empty sequence of step lengths"):
        DDPOptions(line_search=bad)


# ---------------------------------------------------------------- the shadow's fields


@pytest.mark.parametrize("bad", [1e-310, 1e-7, -1e-6, 30.5])
def test_shadow_smoothing_below_the_floor_is_refused(bad):
    with pytest.raises(ValueError, match=r"shadow_smoothing_deg must be 0 \(the exact switch\) or in \[1e-06, 30\]"):
        _shadowed(shadow_smoothing_deg=bad)


def test_the_narrowest_smoothing_flies_with_a_finite_sunlit_fraction():
    """At the floor the conical switch is still computed: a day's raise ends finite."""
    from orbit_env.propagate import propagate

    sc = _shadowed(shadow_smoothing_deg=MIN_SMOOTHING_DEG, tof_s=86_400.0, n_stages=200)
    run = propagate(sc)
    assert np.all(np.isfinite(run.states))
    assert np.all(np.isfinite(run.mass_kg)) and run.mass_kg[-1] < sc.m0_kg


def test_smoothing_without_a_shadow_is_refused():
    with pytest.raises(ValueError, match="with shadow 'none' it must be 0"):
        Scenario.paper(shadow_smoothing_deg=2.0)
    with pytest.raises(ValueError, match="with shadow 'none' it must be 0"):
        _shadowed().replace(shadow="none")
    assert _shadowed().replace(shadow="none", shadow_smoothing_deg=0.0).shadow == "none"


@pytest.mark.parametrize("bad", [["conical"], {"model": "conical"}, 1, None])
def test_a_shadow_that_is_not_a_name_is_a_value_error(bad):
    with pytest.raises(ValueError, match=r"shadow must be one of \('none', 'cylindrical', 'conical'\)"):
        Scenario.paper(epoch_utc=EPOCH, shadow=bad)
    data = _shadowed().to_dict()
    data["shadow"] = bad
    with pytest.raises(ValueError, match="shadow must be one of"):
        Scenario.from_dict(data)


# ---------------------------------------------------------------- the epoch


def test_the_epoch_range_is_checked_in_utc():
    """23:00 at UTC-5 on the last day of 2049 is 04:00 UTC on 2050-01-01: past the range."""
    with pytest.raises(ValueError, match="epoch_utc must lie in 1950-2050 UTC"):
        Scenario.paper(epoch_utc="2049-12-31T23:00-05:00")
    with pytest.raises(ValueError, match="epoch_utc must lie in 1950-2050 UTC"):
        Scenario.paper(epoch_utc="1950-01-01T03:00+05:00")  # 1949-12-31T22:00 UTC
    assert Scenario.paper(epoch_utc="2049-12-31T18:00-05:00", tof_s=3600.0).epoch_utc == "2049-12-31T23:00:00.000000Z"


def test_a_transfer_must_end_within_the_range():
    start = "2049-12-30T00:00:00Z"
    Scenario.paper(epoch_utc=start, tof_s=86_400.0)  # ends 2049-12-31
    with pytest.raises(ValueError, match=r"epoch_utc .* plus tof_s ends at 2050-01-01T00:00:01Z, past 2050-01-01 UTC"):
        Scenario.paper(epoch_utc=start, tof_s=2 * 86_400.0 + 1.0)


SPELLINGS = ["2024-06-20T20:51:00Z", "2024-06-20T20:51:00+00:00", "2024-06-20T20:51", "2024-06-20 20:51:00.000",
             "2024-06-21T01:51:00+05:00", "2024-06-20T15:51:00-05:00"]


def test_one_instant_is_one_scenario_and_one_reference_key():
    scenarios = [_shadowed(epoch_utc=e) for e in SPELLINGS]
    assert {s.epoch_utc for s in scenarios} == {"2024-06-20T20:51:00.000000Z"}
    assert len({scenario_key(s) for s in scenarios}) == 1
    assert len({s for s in scenarios}) == 1
    assert all(Scenario.from_dict(s.to_dict()) == scenarios[0] for s in scenarios)


def test_the_canonical_epoch_is_the_same_instant():
    for e in SPELLINGS:
        assert parse_epoch_utc(canonical_epoch(e)) == parse_epoch_utc(e)
        assert canonical_epoch(canonical_epoch(e)) == canonical_epoch(e)
