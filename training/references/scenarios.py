"""Seeded scenario streams with disjoint ``train`` and ``test`` splits.

Draw ``j`` of ``(seed, split)`` comes from ``np.random.default_rng([SPLIT_CODE[split], seed,
j])``: it does not depend on how many draws are asked for, and the splits are independent
streams, so a held-out (``test``) set never repeats a training scenario (the draws are
continuous: a repeat has probability zero, and :func:`check_disjoint` verifies it).
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from orbit_env.validation import check_int
from orbit_env.sampler import ScenarioSampler
from orbit_env.scenario import Scenario

SPLIT_CODE = {"train": 0x7A11, "test": 0x7E57}
SPLITS = tuple(SPLIT_CODE)
SCENARIO_KINDS = ("paper", "random")


#: Fewest draws for which ``progress=True`` shows a bar (each draw propagates the nominal
#: transfer once, about a millisecond, so smaller sets are drawn before a bar would matter).
PROGRESS_MIN_DRAWS = 2_000


def random_scenarios(n: int, seed: int, split: str = "train",
                     sampler: ScenarioSampler | None = None, progress: bool = False) -> list[Scenario]:
    """``n`` scenarios of ``sampler`` (default ``ScenarioSampler()``) from ``(seed, split)``.

    ``progress``: show a tqdm bar with the time left on stderr when ``n`` is at least
    :data:`PROGRESS_MIN_DRAWS` (a large set takes minutes to draw; Ctrl-C stops it).
    """
    n = check_int("n", n, 0)
    seed = check_int("seed", seed, 0)
    if split not in SPLIT_CODE:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    sampler = sampler or ScenarioSampler()
    draws = range(n)
    if progress and n >= PROGRESS_MIN_DRAWS:
        from tqdm.auto import tqdm

        draws = tqdm(draws, desc="drawing scenarios", unit="scenario")
    return [sampler.sample(np.random.default_rng([SPLIT_CODE[split], seed, j])) for j in draws]


def sampler_of(preset: str = "paper") -> ScenarioSampler:
    """``ScenarioSampler.preset(preset)`` (one of :data:`orbit_env.sampler.PRESET_NAMES`)."""
    return ScenarioSampler.preset(preset)


def scenario_set(kind: str, n: int = 1, seed: int = 0, split: str = "test",
                 preset: str = "paper", progress: bool = False) -> list[Scenario]:
    """``kind="paper"``: the paper case (``n`` and ``preset`` are ignored); ``"random"``:
    :func:`random_scenarios` of the sampler preset ``preset``
    (:data:`orbit_env.sampler.PRESET_NAMES`), with its ``progress`` bar."""
    sampler = sampler_of(preset)
    if kind == "paper":
        return [Scenario.paper()]
    if kind == "random":
        return random_scenarios(n, seed, split, sampler, progress)
    raise ValueError(f"scenarios must be one of {SCENARIO_KINDS}, got {kind!r}")


#: Relative slack of the range checks of :func:`preset_mismatch` (an altitude is drawn, then
#: added to the Earth's radius: subtracting it again may round just outside its range).
_RANGE_SLACK = 1e-9


def preset_mismatch(scenario: Scenario, preset: str) -> str | None:
    """Why ``scenario`` cannot be a draw of the sampler preset ``preset``, or ``None`` if it can.

    A draw keeps every field of the preset's base scenario but the orbits (and the epoch, where
    the preset draws it), and its initial and target altitude, eccentricity and inclination
    lie in the preset's ranges; :func:`preset_mismatch` checks exactly that (the angles and the
    node are not checked: every value is a possible draw).
    """
    from orbit_env.constants import R_EARTH_KM

    sampler = sampler_of(preset)
    drawn = {"initial", "target"} | ({"epoch_utc"} if sampler.epoch_range_utc is not None else set())
    want, got = sampler.base.to_dict(), scenario.to_dict()
    for key in sorted((set(want) | set(got)) - drawn):
        if want.get(key) != got.get(key):
            return f"its {key} is {got.get(key)!r}, the preset's {want.get(key)!r}"
    if sampler.epoch_range_utc is not None:
        from orbit_env.sun import parse_epoch_utc

        start, end = (parse_epoch_utc(b) for b in sampler.epoch_range_utc)
        if scenario.epoch_utc is None or not start <= parse_epoch_utc(scenario.epoch_utc) <= end:
            return f"its epoch_utc {scenario.epoch_utc!r} is outside the preset's {list(sampler.epoch_range_utc)}"
    circular = sampler.circular_fraction > 0.0
    checks = (("initial altitude [km]", scenario.initial.a_km - R_EARTH_KM, sampler.initial_altitude_km, False),
              ("initial e", scenario.initial.e, sampler.initial_e, circular),
              ("initial inclination [deg]", scenario.initial.i_deg, sampler.initial_i_deg,
               sampler.equatorial_fraction > 0.0),
              ("target altitude [km]", scenario.target.a_km - R_EARTH_KM, sampler.target_altitude_km, False),
              ("target e", scenario.target.e, sampler.target_e, circular))
    for name, value, (lo, hi), zero_allowed in checks:
        slack = _RANGE_SLACK * max(1.0, abs(lo), abs(hi))
        if not (lo - slack <= value <= hi + slack or (zero_allowed and value == 0.0)):
            return f"its {name} {value:g} is outside the preset's range [{lo:g}, {hi:g}]"
    return None


def check_disjoint(held_out: Sequence[Scenario], training: Iterable[Scenario]) -> None:
    """Raises ``ValueError`` if a held-out scenario is also a training scenario."""
    seen = {repr(s.to_dict()) for s in training}
    clash = [j for j, s in enumerate(held_out) if repr(s.to_dict()) in seen]
    if clash:
        raise ValueError(f"held-out scenarios {clash} are also in the training set")
