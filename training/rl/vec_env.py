"""A Stable-Baselines3 ``VecEnv`` over the native batched orbit-raising environment.

:class:`BatchedVecEnv` steps every spacecraft in one compiled call
(:class:`orbit_env.envs.OrbitRaisingVectorEnv`) and returns what SB3's ``DummyVecEnv`` of
the single environments returns: float32 observations and rewards, ``dones``, one info dict
per environment, immediate autoreset with ``info["terminal_observation"]`` and
``info["TimeLimit.truncated"]``, ``reset_infos``, and ``seed(s)`` seeding environment ``i``
with ``s + i`` at the next ``reset()`` (``tests/test_batched_vec_env.py`` steps both side by
side). Wrap it in ``VecMonitor`` (episode statistics) and ``VecNormalize`` as usual.
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from orbit_env import ENV_ID
from orbit_env.envs import OrbitRaisingVectorEnv

#: Attributes of :meth:`BatchedVecEnv.get_attr` that differ per environment; any other
#: attribute of the native vector env is returned once per environment.
PER_ENV_ATTRS = ("scenario", "np_random", "cost_scale_N2s")


def _check_sampler(value: Any) -> Any:
    from orbit_env.sampler import ScenarioSampler

    if value is not None and not isinstance(value, ScenarioSampler):
        raise ValueError(f"set_attr: sampler must be an orbit_env.ScenarioSampler or None, got {type(value).__name__}")
    return value


def _check_max_episode_steps(value: Any) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"set_attr: max_episode_steps must be an integer >= 1 or None, got {value!r}")
    return int(value)


#: The attributes :meth:`BatchedVecEnv.set_attr` may set (for every environment at once),
#: each with its validator; the others are the native env's own state.
SETTABLE_ATTRS = {"sampler": _check_sampler, "max_episode_steps": _check_max_episode_steps}


class BatchedVecEnv(VecEnv):
    """``num_envs`` orbit-raising environments as one SB3 ``VecEnv``, stepped in one call.

    Args:
        num_envs: Number of environments (spacecraft), >= 1.
        env_id: A registered id whose vector entry point is
            :class:`orbit_env.envs.OrbitRaisingVectorEnv` (its registered ``kwargs`` apply).
        parallel: Use the native env's threaded kernel (see its docstring: faster only
            on an otherwise idle machine).
        **env_kwargs: The keyword arguments of ``gymnasium.make(env_id, ...)``
            (``scenario``, ``sampler``, ``elements``, ..., and ``max_episode_steps``).

    Observation and action spaces are the environment's (``single_*_space`` of the native
    env). ``get_attr`` returns per environment ``scenario`` (the current episode's),
    ``np_random`` and ``cost_scale_N2s``, and any other attribute of the native env (the
    same for all; private attributes are refused); ``set_attr`` sets
    :data:`SETTABLE_ATTRS` (``sampler``, ``max_episode_steps``, validated) for all
    environments at once; ``env_method`` offers ``get_wrapper_attr`` and
    ``has_wrapper_attr``. There are no rendering and no sub-environment wrappers
    (``env_is_wrapped`` is false).
    """

    def __init__(self, num_envs: int, env_id: str = ENV_ID, *, parallel: bool = False, **env_kwargs: Any) -> None:
        for reserved in ("num_envs", "vectorization_mode", "autoreset_mode", "render_mode"):
            if reserved in env_kwargs:
                raise ValueError(f"BatchedVecEnv sets {reserved!r} itself; remove it from the keyword arguments")
        entry = gym.spec(env_id).vector_entry_point
        creator = load_env_creator(entry) if isinstance(entry, str) else entry
        if not (isinstance(creator, type) and issubclass(creator, OrbitRaisingVectorEnv)):
            raise ValueError(f"env_id {env_id!r}: its vector entry point must be OrbitRaisingVectorEnv, got {entry!r}")
        vec = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                           parallel=parallel, **env_kwargs)
        self.venv_native: OrbitRaisingVectorEnv = vec.unwrapped
        self._actions: np.ndarray | None = None
        native = self.venv_native
        super().__init__(native.num_envs, native.single_observation_space, native.single_action_space)

    # ------------------------------------------------------------------------------ stepping
    def reset(self) -> np.ndarray:
        native = self.venv_native
        index = np.arange(self.num_envs)
        part = native.reset_sub_envs(index, self._seeds, self._options)
        self.reset_infos = _reset_dicts(part)
        self._reset_seeds()
        self._reset_options()
        return native.observations()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        native = self.venv_native
        r = native.step_arrays(self._actions)
        dones = r.terminated | r.truncated
        time_limit = (r.truncated & ~r.terminated).tolist()
        infos = [
            {"cost_N2s": c, "elements": e, "thrust_N": t, "sunlit_fraction": lit, "end_reason": reason,
             "TimeLimit.truncated": tl}
            for c, e, t, lit, reason, tl in zip(r.cost_N2s.tolist(), r.elements, r.thrust_N,
                                                r.sunlit_fraction.tolist(), r.end_reason.tolist(), time_limit)
        ]
        if dones.any():
            index = np.flatnonzero(dones)
            for b in np.flatnonzero(r.terminated):
                infos[b]["terminal_error"] = r.terminal_error[b]
                infos[b]["score_error"] = r.score_error[b]
                infos[b]["is_success"] = bool(r.is_success[b])
            for b in index:
                infos[b]["terminal_observation"] = r.obs[b]
            for b, info in zip(index, _reset_dicts(native.reset_sub_envs(index))):
                self.reset_infos[b] = info
        return native.observations(), r.rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv_native.close()

    # ------------------------------------------------------------------------------ attributes
    def _indices(self, indices: VecEnvIndices, what: str) -> list[int]:
        index = list(self._get_indices(indices))
        bad = [i for i in index if isinstance(i, bool) or not isinstance(i, (int, np.integer))
               or not 0 <= i < self.num_envs]
        if bad:
            raise ValueError(f"{what}: indices must be integers in [0, {self.num_envs}), got {bad}")
        return [int(i) for i in index]

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"seed must be an integer >= 0 or None, got {seed!r}")
        return super().seed(None if seed is None else int(seed))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        native = self.venv_native
        index = self._indices(indices, "get_attr")
        if not isinstance(attr_name, str) or attr_name.startswith("_"):
            raise AttributeError(f"get_attr: {attr_name!r} is not a public attribute of the batched env")
        if attr_name == "scenario":
            return [native.scenarios[i] for i in index]
        if attr_name == "np_random":
            return [native.sub_env_rng(i) for i in index]
        if attr_name == "cost_scale_N2s":
            return [native.scenarios[i].u_max_N**2 * native.scenarios[i].tof_s for i in index]
        value = getattr(native, attr_name)
        return [value for _ in index]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        if attr_name in PER_ENV_ATTRS:
            raise ValueError(f"set_attr: {attr_name!r} is per environment and set by reset(), not settable")
        if attr_name not in SETTABLE_ATTRS:
            raise ValueError(f"set_attr: {attr_name!r} is not settable; settable: {sorted(SETTABLE_ATTRS)} "
                             "(the other attributes are the native env's own state)")
        if sorted(self._indices(indices, "set_attr")) != list(range(self.num_envs)):
            raise ValueError("set_attr: the batched env shares its attributes, so indices must cover every env")
        setattr(self.venv_native, attr_name, SETTABLE_ATTRS[attr_name](value))

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        if method_name == "get_wrapper_attr":
            return self.get_attr(*method_args, indices=indices, **method_kwargs)
        if method_name == "has_wrapper_attr":
            (name,) = method_args
            return [self.has_attr(name) for _ in self._indices(indices, "env_method")]
        raise AttributeError(f"env_method: the batched env offers 'get_wrapper_attr' and 'has_wrapper_attr', "
                             f"not {method_name!r} (its environments are not separate objects)")

    def has_attr(self, attr_name: str) -> bool:
        return attr_name in PER_ENV_ATTRS or hasattr(self.venv_native, attr_name)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices, "env_is_wrapped")]

    def get_images(self) -> Sequence[np.ndarray | None]:
        raise NotImplementedError("the batched env does not render; render a single environment instead")


def _reset_dicts(part: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Per-environment reset infos, as ``OrbitRaisingEnv.reset`` returns them."""
    return [{"cost_N2s": c, "elements": e, "scenario": s}
            for c, e, s in zip(part["cost_N2s"].tolist(), part["elements"], part["scenario"])]
