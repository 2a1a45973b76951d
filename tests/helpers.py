"""Helpers shared by several test modules (imported as ``helpers``: pytest puts ``tests/`` on
the import path)."""

from __future__ import annotations

import numpy as np

from orbit_env import KeplerianElements, Scenario
from orbit_env.constants import R_EARTH_KM

# Short episodes with a strong engine, so re-entry (early end) and the final time both
# happen within a few steps.
FAST = Scenario.paper(u_max_N=50.0, n_stages=8, tof_s=8 * 144.0)
RETRO = np.array([-1.0, 0.0, 0.0])  # re-enters FAST in 3 stages
GENTLE = np.array([0.6 / 50.0, 0.0, 0.0])  # flies FAST to the final time


def mixed_actions(n_steps, num_envs, seed=0):
    """Per-step actions: env 0 re-enters, env 1 flies gently, the rest random (some outside
    the box)."""
    rng = np.random.default_rng(seed)
    acts = rng.uniform(-1.5, 1.5, size=(n_steps, num_envs, 3))
    acts[:, :, 0] = np.abs(acts[:, :, 0])  # forward-ish: a mix of early and final-time ends
    acts[:, 0] = RETRO
    if num_envs > 1:
        acts[:, 1] = GENTLE
    return acts


def assert_same(a, b, where=""):
    """``a`` and ``b`` equal in type, dtype, shape, keys and values (NaN equal to NaN)."""
    if isinstance(b, dict):
        assert isinstance(a, dict) and set(a) == set(b), f"{where}: keys {sorted(a)} != {sorted(b)}"
        for key in b:
            assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(b, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), where
        for j, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{j}]")
    elif isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray), f"{where}: {type(a)} is not an array"
        assert a.dtype == b.dtype and a.shape == b.shape, f"{where}: {a.dtype}{a.shape} != {b.dtype}{b.shape}"
        if b.dtype == object:
            for j, (x, y) in enumerate(zip(a, b)):
                assert_same(x, y, f"{where}[{j}]")
        else:
            np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} != {b!r}"


# Exactly retrograde equatorial: the equinoctial h = tan(i / 2) cos(raan) is 1.6e16, the
# documented singularity of the MEE. The first stage blows up; with J2 the dynamics then hit
# an exact zero denominator (numba raises ZeroDivisionError there), without J2 the state
# stays finite in float64 but overflows float32.
RETROGRADE_EQUATORIAL = [
    Scenario(m0_kg=10.0, isp_s=200.0, tof_s=600.0, n_stages=5, u_max_N=1.0, j2=j2,
             initial=KeplerianElements(a_km=R_EARTH_KM + 200.0, e=0.0, i_deg=180.0, raan_deg=0.0,
                                       argp_deg=0.0, nu_deg=0.0),
             target=KeplerianElements(a_km=R_EARTH_KM + 200.0, e=0.0, i_deg=0.0, raan_deg=0.0,
                                      argp_deg=0.0, nu_deg=0.0),
             n_substeps=1)
    for j2 in (True, False)
]


FAST_PPO = {"n_steps": 300, "batch_size": 300, "n_epochs": 1, "gamma": 0.999}


def tiny(tmp_path, **changes):
    """A training configuration that runs in seconds (``changes`` override its fields)."""
    from training.rl.config import TrainConfig

    base = dict(algo="ppo", mode="scratch", total_timesteps=1200, n_envs=2, vec_env="dummy",
                checkpoint_every_steps=600, algo_kwargs=dict(FAST_PPO),
                references={"n_scenarios": 1, "seed": 0, "path": str(tmp_path / "refs")})
    base.update(changes)
    return TrainConfig(**base)
