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


def check_disjoint(held_out: Sequence[Scenario], training: Iterable[Scenario]) -> None:
    """Raises ``ValueError`` if a held-out scenario is also a training scenario."""
    seen = {repr(s.to_dict()) for s in training}
    clash = [j for j, s in enumerate(held_out) if repr(s.to_dict()) in seen]
    if clash:
        raise ValueError(f"held-out scenarios {clash} are also in the training set")
