"""Ray RLlib configurations of the orbit-raising environment (new API stack, optional extra ``rllib``).

:func:`ppo_config` and :func:`sac_config` return ready ``PPOConfig`` / ``SACConfig`` objects
whose hyperparameters, environment settings, scenario sampler, perturbation and
observation / reward normalisation come from a packaged training configuration
(``training/configs/ppo_scratch.toml`` and ``sac_scratch.toml`` by default), so an RLlib run
trains on the same problem as ``orbit-raising train``::

    import os

    import ray
    from training.rl.rllib import ppo_config

    ray.init()                          # or ray.init(address="auto") on a cluster
    # 4 runners: 4 Ray CPUs (and a core for the driver's learner)
    algo = ppo_config(num_env_runners=4, num_envs_per_env_runner=8).build_algo()
    for _ in range(100):
        result = algo.train()
    algo.save(os.path.abspath("runs/rllib-ppo"))  # absolute (or a URI): RLlib's save needs one
    # scored by: orbit-raising evaluate --model runs/rllib-ppo

Environments. The environment is registered with RLlib (``register_env``) as
:data:`ENV_NAME`, built by :func:`make_env`, a creator that imports ``orbit_env`` itself, so
remote env runners (which never import the driver's modules) build it too. ``vectorize="native"`` (default) makes each runner's ``num_envs_per_env_runner``
spacecraft one :class:`orbit_env.envs.OrbitRaisingVectorEnv` (RLlib's
``gym_env_vectorize_mode="vector_entry_point"``; one compiled call per step); ``"sync"``
steps single environments one by one (gymnasium's ``SyncVectorEnv``), which a perturbation
needs (:class:`orbit_env.wrappers.PerturbationWrapper` acts per environment).

Threads. A remote env runner (one CPU) pins numba and torch to one thread when it builds its
environment, and the batched environment keeps its serial kernel (``parallel=False``):
threaded kernels fight the runner's own inference for the cores. More cores are used by more
runners, not by threads.

Normalisation (the configuration's ``[normalize]`` table, as SB3's ``VecNormalize``): the
observation through RLlib's ``MeanStdFilter`` connector (clipped at ``clip_obs``; its
statistics are saved in the checkpoint and applied by the scorer), the reward divided by the
running standard deviation of the discounted return in each runner (gymnasium's
``NormalizeReward`` with the configuration's ``gamma``, clipped at +-10 as ``VecNormalize``
does). With reward normalisation on, RLlib's ``env_runners/episode_return_mean`` is in the
normalised units.

An RLlib checkpoint (``algo.save(path)``) is scored like an SB3 run by
``orbit-raising evaluate --model PATH`` (:func:`load_checkpoint_agent`): the RLModule acts
deterministically (the mean of PPO's Gaussian, the squashed mean of SAC's tanh-Gaussian,
clipped to the action box, as SB3's ``deterministic=True``).
"""

from __future__ import annotations

import functools
import math
import pathlib
import pickle
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import gymnasium as gym
import numpy as np

from orbit_env.scenario import Scenario

from training.rl.config import TrainConfig

#: Vectorisation of each env runner's environments (see the module docstring).
VECTORIZE_MODES = ("native", "sync")
#: RLlib's ``gym_env_vectorize_mode`` of each :data:`VECTORIZE_MODES` entry.
_GYM_VECTORIZE = {"native": "vector_entry_point", "sync": "sync"}
#: SB3's ``VecNormalize`` reward clip.
REWARD_CLIP = 10.0
#: Environment keywords RLlib decides itself, and why.
_RLLIB_SETS = {"num_envs": "it is num_envs_per_env_runner", "render_mode": "env runners do not render",
               "autoreset_mode": "RLlib's env runners expect the default, next-step autoreset"}
#: Keywords of the batched env only (not of the single env the scorer runs).
_VECTOR_ONLY = ("parallel", "max_episode_steps")
#: The name :func:`make_env` is registered under with RLlib (``config.env`` of the configurations).
ENV_NAME = "orbit_env-rllib"
#: The marker RLlib writes into every algorithm checkpoint.
CHECKPOINT_MARKER = "rllib_checkpoint.json"


# ------------------------------------------------------------------------------ environment
def make_env(env_config: Mapping[str, Any]) -> gym.Env | gym.vector.VectorEnv:
    """RLlib's environment creator: a single env, or the batched env when ``num_envs`` is set.

    Args:
        env_config: The ``config.env_config`` of :func:`ppo_config` (``env_kwargs``,
            ``perturbation`` (dict or ``None``), ``normalize_reward``, ``gamma``), plus
            ``num_envs`` when RLlib asks for the vector entry point.

    In a remote env runner (a Ray actor) it first pins numba and torch to one thread
    (:func:`pin_threads`); in the driver (``num_env_runners=0``) it leaves them alone.

    Returns:
        ``OrbitRaisingVectorEnv(num_envs, **env_kwargs)`` or ``OrbitRaisingEnv(**env_kwargs)``
        (in a :class:`~orbit_env.wrappers.PerturbationWrapper` if ``perturbation``), reward-
        normalised if ``normalize_reward``.
    """
    from orbit_env.envs import OrbitRaisingEnv, OrbitRaisingVectorEnv

    if in_ray_actor():  # a remote env runner, not the driver
        pin_threads()
    cfg = dict(env_config)
    kwargs = dict(cfg.get("env_kwargs", {}))
    num_envs = cfg.get("num_envs")
    perturbation = cfg.get("perturbation")
    normalize_reward = bool(cfg.get("normalize_reward", False))
    gamma = float(cfg.get("gamma", 0.99))
    if num_envs is not None:
        if perturbation is not None:
            raise ValueError("perturbation needs vectorize='sync': PerturbationWrapper acts on each env")
        venv: gym.vector.VectorEnv = OrbitRaisingVectorEnv(int(num_envs), **kwargs)
        if normalize_reward:
            venv = gym.wrappers.vector.ClipReward(gym.wrappers.vector.NormalizeReward(venv, gamma=gamma),
                                                  -REWARD_CLIP, REWARD_CLIP)
        return venv
    max_steps = kwargs.pop("max_episode_steps", None)
    kwargs.pop("parallel", None)  # a keyword of the batched env only
    env: gym.Env = OrbitRaisingEnv(**kwargs)
    if max_steps is not None:
        env = gym.wrappers.TimeLimit(env, int(max_steps))
    if perturbation is not None:
        from orbit_env.wrappers import Perturbation, PerturbationWrapper

        env = PerturbationWrapper(env, Perturbation.from_dict(perturbation))
    if normalize_reward:
        env = gym.wrappers.ClipReward(gym.wrappers.NormalizeReward(env, gamma=gamma), -REWARD_CLIP, REWARD_CLIP)
    return env


def register() -> None:
    """Registers :func:`make_env` with RLlib as :data:`ENV_NAME` (idempotent; before or after
    ``ray.init``: Ray hands the registration to every remote env runner)."""
    from ray.tune.registry import register_env

    register_env(ENV_NAME, make_env)


def in_ray_actor() -> bool:
    """Whether this process is a Ray actor (an RLlib env runner is one)."""
    import ray

    return ray.is_initialized() and ray.get_runtime_context().get_actor_id() is not None


def pin_threads() -> None:
    """One numba and one torch thread in this process (an env runner holds one CPU)."""
    import numba

    numba.set_num_threads(1)
    try:
        import torch
    except ImportError:  # pragma: no cover - RLlib runs on torch
        return
    torch.set_num_threads(1)


def _mean_std_filter(clip_obs: float, *args: Any, **kwargs: Any):
    from ray.rllib.connectors.env_to_module import MeanStdFilter

    return MeanStdFilter(clip_by_value=clip_obs)


# ------------------------------------------------------------------------------ configurations
@dataclass(frozen=True)
class RunSettings:
    """What an RLlib run of a training configuration flies (from :func:`run_settings`).

    Attributes:
        config: The training configuration (``mode = "scratch"``; its hyperparameters,
            normalisation and seed).
        env_kwargs: Keyword arguments of the env (``scenario``, ``sampler`` and the
            configuration's ``[env]`` table, overridden by the caller's).
        perturbation: The :class:`~orbit_env.wrappers.Perturbation` trained under (the
            configuration's unless overridden) as a dict, or ``None`` for none.
        vectorize: One of :data:`VECTORIZE_MODES`.
    """

    config: TrainConfig
    env_kwargs: dict[str, Any]
    perturbation: dict[str, Any] | None
    vectorize: str

    def env_config(self) -> dict[str, Any]:
        """RLlib's ``env_config`` (what :func:`make_env` reads)."""
        return {"env_kwargs": self.env_kwargs, "perturbation": self.perturbation,
                "normalize_reward": bool(self.config.normalize["reward"]),
                "gamma": float(self.config.algo_kwargs.get("gamma", 0.99))}


def run_settings(config: str | TrainConfig, algo: str, vectorize: str, perturbation: Any,
                 env_kwargs: Mapping[str, Any]) -> RunSettings:
    """Validates the arguments of :func:`ppo_config` / :func:`sac_config`.

    Raises:
        ValueError: ``config``'s ``algo`` is not ``algo``, its ``mode`` is not ``"scratch"``,
            ``vectorize`` is not in :data:`VECTORIZE_MODES`, ``vectorize="native"`` with a
            perturbation, or ``env_kwargs`` holds ``num_envs``, ``render_mode`` or
            ``autoreset_mode``.
    """
    from training.rl.train import training_sampler
    from orbit_env.wrappers import Perturbation

    cfg = config if isinstance(config, TrainConfig) else TrainConfig.load(config)
    if cfg.algo != algo:
        raise ValueError(f"config: algo must be {algo!r} here, got {cfg.algo!r}")
    if cfg.mode != "scratch":
        raise ValueError(f"config: mode must be 'scratch' for RLlib (the other modes need the SB3 "
                         f"policies and DDP references), got {cfg.mode!r}")
    if vectorize not in VECTORIZE_MODES:
        raise ValueError(f"vectorize must be one of {VECTORIZE_MODES}, got {vectorize!r}")
    for key, why in _RLLIB_SETS.items():
        if key in env_kwargs:
            raise ValueError(f"env_kwargs: {key!r} cannot be set here: {why}")
    if perturbation is None:
        spec = cfg.perturbation_spec()
    elif isinstance(perturbation, Perturbation):
        spec = perturbation
    elif isinstance(perturbation, str):
        spec = Perturbation.preset(perturbation)
    elif isinstance(perturbation, Mapping):
        spec = Perturbation.from_dict(dict(perturbation))
    else:
        raise ValueError(f"perturbation must be None, a preset name {Perturbation.PRESETS}, a Perturbation "
                         f"or a dict of its fields, got {perturbation!r}")
    pert = None if spec == Perturbation() else dict(spec.to_dict())
    if pert is not None and vectorize == "native":
        raise ValueError("vectorize='native' cannot run a perturbation (PerturbationWrapper acts on each env); "
                         "use vectorize='sync'")
    kwargs = {"scenario": Scenario.paper(), "sampler": training_sampler(cfg), **cfg.env, **env_kwargs}
    return RunSettings(config=cfg, env_kwargs=kwargs, perturbation=pert, vectorize=vectorize)


def _env_runner_settings(config: Any, settings: RunSettings, num_env_runners: int,
                         num_envs_per_env_runner: int) -> Any:
    from orbit_env.validation import check_int

    check_int("num_env_runners", num_env_runners, 0)
    check_int("num_envs_per_env_runner", num_envs_per_env_runner, 1)
    norm = settings.config.normalize
    connector = functools.partial(_mean_std_filter, float(norm["clip_obs"])) if norm["obs"] else None
    register()
    config = (config.environment(env=ENV_NAME, env_config=settings.env_config())
              .env_runners(num_env_runners=num_env_runners, num_envs_per_env_runner=num_envs_per_env_runner,
                           num_cpus_per_env_runner=1,
                           gym_env_vectorize_mode=_GYM_VECTORIZE[settings.vectorize],
                           env_to_module_connector=connector)
              .debugging(seed=settings.config.seed))
    return config


def ppo_config(num_env_runners: int = 1, num_envs_per_env_runner: int = 8, *, config: str | TrainConfig = "ppo_scratch",
               vectorize: str = "native", perturbation: Any = None, **env_kwargs: Any):
    """A ready RLlib ``PPOConfig`` of the orbit-raising environment (new API stack, torch).

    Args:
        num_env_runners: Remote env runners (one Ray CPU each; the driver learns in its own
            process, outside Ray's count; 0: sample in the driver).
        num_envs_per_env_runner: Spacecraft per runner (one batched env with
            ``vectorize="native"``).
        config: A ``ppo`` / ``scratch`` training configuration (TOML path, packaged name or
            :class:`TrainConfig`): its ``[algo_kwargs]`` (SB3 names, mapped below), ``[env]``,
            ``scenarios``, ``perturbation``, ``[normalize]`` and ``seed``.
        vectorize: ``"native"`` or ``"sync"`` (:data:`VECTORIZE_MODES`).
        perturbation: Overrides the configuration's: a preset name, a
            :class:`~orbit_env.wrappers.Perturbation` or a dict of its fields (needs
            ``vectorize="sync"``).
        env_kwargs: Keyword arguments of the environment, as for ``gym.make`` (override the
            configuration's ``[env]``; ``scenario`` and ``sampler`` default to the paper case
            and the configuration's scenario sampler).

    SB3 -> RLlib: ``learning_rate`` -> ``lr``; ``n_steps`` (per env) -> ``train_batch_size_per_learner
    = n_steps * num_envs_per_env_runner * max(num_env_runners, 1)``; ``batch_size`` ->
    ``minibatch_size``; ``n_epochs`` -> ``num_epochs``; ``gamma``; ``gae_lambda`` -> ``lambda_``;
    ``clip_range`` -> ``clip_param``; ``ent_coef`` -> ``entropy_coeff``; ``vf_coef`` (0.5) ->
    ``vf_loss_coeff``; ``max_grad_norm`` (0.5) -> global-norm ``grad_clip``; no KL penalty and no
    value clipping (SB3 has neither); ``net_arch`` -> separate policy and value networks of
    those hidden sizes, tanh. Not carried over: ``log_std_init`` (RLlib's state-dependent
    log-std head starts near 0). Change anything afterwards with ``.training(...)``.

    Returns:
        A ``ray.rllib.algorithms.ppo.PPOConfig``; ``.build_algo()`` needs ``ray.init()``.

    Raises:
        ValueError: see :func:`run_settings`; ``num_env_runners`` < 0 or
            ``num_envs_per_env_runner`` < 1.
    """
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    settings = run_settings(config, "ppo", vectorize, perturbation, env_kwargs)
    out = _env_runner_settings(PPOConfig(), settings, num_env_runners, num_envs_per_env_runner)
    kw = settings.config.algo_kwargs
    n_steps = int(kw.get("n_steps", 2048))
    hidden = _hidden_sizes(kw, [64, 64])
    out.training(
        lr=float(kw.get("learning_rate", 3e-4)),
        train_batch_size_per_learner=n_steps * num_envs_per_env_runner * max(num_env_runners, 1),
        minibatch_size=int(kw.get("batch_size", 64)), num_epochs=int(kw.get("n_epochs", 10)),
        gamma=float(kw.get("gamma", 0.99)), lambda_=float(kw.get("gae_lambda", 0.95)),
        clip_param=float(kw.get("clip_range", 0.2)), entropy_coeff=float(kw.get("ent_coef", 0.0)),
        vf_loss_coeff=float(kw.get("vf_coef", 0.5)), grad_clip=float(kw.get("max_grad_norm", 0.5)),
        grad_clip_by="global_norm", use_kl_loss=False, vf_clip_param=math.inf,
    ).rl_module(model_config=DefaultModelConfig(fcnet_hiddens=hidden, fcnet_activation="tanh",
                                                 vf_share_layers=False))
    return out


def sac_config(num_env_runners: int = 1, num_envs_per_env_runner: int = 1, *, config: str | TrainConfig = "sac_scratch",
               vectorize: str = "native", perturbation: Any = None, **env_kwargs: Any):
    """A ready RLlib ``SACConfig`` of the orbit-raising environment (see :func:`ppo_config`).

    SB3 -> RLlib: ``learning_rate`` -> ``actor_lr``, ``critic_lr`` and ``alpha_lr``;
    ``buffer_size`` -> the episode replay buffer's ``capacity`` [env steps]; ``batch_size`` ->
    ``train_batch_size_per_learner``; ``gamma``; ``learning_starts`` ->
    ``num_steps_sampled_before_learning_starts``; ``gradient_steps / train_freq`` (updates
    per env step) -> ``training_intensity = batch_size * gradient_steps / train_freq``
    (trained / sampled steps); ``tau`` (0.005); ``net_arch`` -> the hidden sizes of the policy
    and Q networks, relu as SB3's SAC.

    Returns:
        A ``ray.rllib.algorithms.sac.SACConfig``.
    """
    from ray.rllib.algorithms.sac import SACConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    settings = run_settings(config, "sac", vectorize, perturbation, env_kwargs)
    out = _env_runner_settings(SACConfig(), settings, num_env_runners, num_envs_per_env_runner)
    kw = settings.config.algo_kwargs
    lr = float(kw.get("learning_rate", 3e-4))
    batch = int(kw.get("batch_size", 256))
    train_freq = kw.get("train_freq", 1)
    train_freq = int(train_freq[0] if isinstance(train_freq, (list, tuple)) else train_freq)
    hidden = _hidden_sizes(kw, [256, 256])
    out.training(
        actor_lr=lr, critic_lr=lr, alpha_lr=lr, gamma=float(kw.get("gamma", 0.99)),
        tau=float(kw.get("tau", 0.005)), train_batch_size_per_learner=batch,
        num_steps_sampled_before_learning_starts=int(kw.get("learning_starts", 100)),
        training_intensity=batch * int(kw.get("gradient_steps", 1)) / train_freq,
        replay_buffer_config={"type": "PrioritizedEpisodeReplayBuffer",
                              "capacity": int(kw.get("buffer_size", 1_000_000)),
                              "alpha": 0.0, "beta": 0.0},  # alpha 0: uniform sampling, as SB3
    ).rl_module(model_config=DefaultModelConfig(fcnet_hiddens=hidden, fcnet_activation="relu"))
    return out


def _hidden_sizes(algo_kwargs: Mapping[str, Any], default: list[int]) -> list[int]:
    arch = algo_kwargs.get("policy_kwargs", {}).get("net_arch", default)
    if isinstance(arch, Mapping):
        arch = arch.get("pi", default)
    if not (isinstance(arch, (list, tuple)) and arch and all(isinstance(h, int) and h >= 1 for h in arch)):
        raise ValueError(f"algo_kwargs.policy_kwargs.net_arch must be a list of layer sizes >= 1, got {arch!r}")
    return list(arch)


# ------------------------------------------------------------------------------ scoring
def is_checkpoint(path: str | pathlib.Path) -> bool:
    """Whether ``path`` is an RLlib algorithm checkpoint directory."""
    return (pathlib.Path(path) / CHECKPOINT_MARKER).is_file()


@dataclass
class RLlibAgent:
    """An RLlib policy ready to score (:class:`training.evaluation.evaluate.Agent` protocol).

    Attributes:
        name: The checkpoint directory's name.
        env_kwargs: The environment keyword arguments it trained with (no scenario / sampler).
        module: The torch RLModule of ``default_policy``.
        obs_filter: The training run's observation normalisation, or ``None``.
        action_space: The environment's action box (the deterministic action is clipped to it).
    """

    name: str
    env_kwargs: dict[str, Any]
    module: Any
    obs_filter: ObsFilter | None
    action_space: gym.spaces.Box

    def wrap_env(self, env: gym.Env, reference_fn: Callable[[Scenario], Any]) -> gym.Env:
        return env

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """``(action (3,), None)``: the policy's deterministic action for one observation.

        PPO's Gaussian: its mean; SAC's tanh-squashed Gaussian: the squashed mean (as SB3's
        ``deterministic=True``; RLlib's own ``to_deterministic`` of it would skip the tanh).
        Clipped to the action box. ``deterministic=False`` samples the distribution instead.
        """
        import torch

        obs = np.asarray(observation, dtype=np.float32).reshape(1, -1)
        if self.obs_filter is not None:
            obs = self.obs_filter(obs)
        with torch.no_grad():
            inputs = self.module.forward_inference({"obs": torch.from_numpy(obs)})["action_dist_inputs"]
            dist = self.module.get_inference_action_dist_cls().from_logits(inputs)
            if not deterministic:
                action = dist.sample()
            elif hasattr(dist, "_squash"):  # SAC's tanh-squashed Gaussian: its mode is squash(mean)
                action = dist._squash(dist.loc)
            else:
                action = dist.to_deterministic().sample()
        a = action.numpy().reshape(self.action_space.shape)
        return np.clip(a, self.action_space.low, self.action_space.high), None


def load_checkpoint_agent(path: str | pathlib.Path) -> RLlibAgent:
    """Loads an RLlib algorithm checkpoint written by ``algo.save(path)`` of a :func:`ppo_config`
    or :func:`sac_config` run (no Ray cluster needed).

    Raises:
        ValueError: ``path`` is no RLlib checkpoint, or not one of this environment.
    """
    from ray.rllib.core.rl_module.rl_module import RLModule

    path = pathlib.Path(path).resolve()
    if not is_checkpoint(path):
        raise ValueError(f"--model {str(path)!r}: no RLlib checkpoint ({CHECKPOINT_MARKER} missing)")
    env_config = _checkpoint_env_config(path)
    module_dir = path / "learner_group" / "learner" / "rl_module" / "default_policy"
    if not module_dir.is_dir():
        raise ValueError(f"--model {str(path)!r}: no RLModule of default_policy in {module_dir}")
    module = RLModule.from_checkpoint(module_dir)
    module.eval()
    env_kwargs = {k: v for k, v in env_config["env_kwargs"].items()
                  if k not in ("scenario", "sampler", *_VECTOR_ONLY)}
    return RLlibAgent(name=path.name, env_kwargs=env_kwargs, module=module,
                      obs_filter=_checkpoint_obs_filter(path), action_space=_action_space())


def _action_space() -> gym.spaces.Box:
    from orbit_env.envs.orbit_raising import action_space

    return action_space()


def _checkpoint_env_config(path: pathlib.Path) -> dict[str, Any]:
    """The ``env_config`` of the checkpoint's algorithm configuration."""
    ctor_file = path / "class_and_ctor_args.pkl"
    if not ctor_file.is_file():
        raise ValueError(f"--model {str(path)!r}: no class_and_ctor_args.pkl in the RLlib checkpoint")
    with open(ctor_file, "rb") as fh:
        args, _ = pickle.load(fh)["ctor_args_and_kwargs"]
    config = args[0] if args else {}
    config = config if isinstance(config, Mapping) else getattr(config, "to_dict", dict)()
    env_config = config.get("env_config")
    if config.get("env") != ENV_NAME or not isinstance(env_config, Mapping) or "env_kwargs" not in env_config:
        raise ValueError(f"--model {str(path)!r}: the RLlib checkpoint's env is {config.get('env')!r}, not "
                         f"{ENV_NAME!r} (build its configuration with training.rl.rllib.ppo_config or sac_config)")
    return dict(env_config)


@dataclass(frozen=True)
class ObsFilter:
    """The observation normalisation of RLlib's ``MeanStdFilter``: ``clip((x - mean) / scale, +-clip)``.

    Attributes:
        mean: ``(obs_dim,)`` running mean of the training observations (0 if not de-meaned).
        scale: ``(obs_dim,)`` their running standard deviation plus RLlib's ``SMALL_NUMBER``
            (1 if not scaled).
        clip: The clip bound (0: none).
    """

    mean: np.ndarray
    scale: np.ndarray
    clip: float

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = (np.asarray(obs, dtype=np.float64) - self.mean) / self.scale
        if self.clip:
            x = np.clip(x, -self.clip, self.clip)
        return x.astype(np.float32)


def _checkpoint_obs_filter(path: pathlib.Path) -> ObsFilter | None:
    """The checkpoint's ``MeanStdFilter`` statistics (those of its env runners), or ``None``."""
    from ray.rllib.utils.filter import SMALL_NUMBER, RunningStat

    state_file = path / "env_runner" / "env_to_module_connector" / "MeanStdFilter" / "state.pkl"
    if not state_file.is_file():
        return None
    with open(state_file, "rb") as fh:
        state = pickle.load(fh)[None]  # single agent
    if len(state["running_stats"]) != 1:
        raise ValueError(f"{state_file}: expected the statistics of one Box observation")
    stats = RunningStat.from_state(state["running_stats"][0])
    ones = np.ones(stats.shape)
    mean = np.asarray(stats.mean, dtype=np.float64) if state["de_mean_to_zero"] else 0.0 * ones
    scale = np.asarray(stats.std, dtype=np.float64) + SMALL_NUMBER if state["de_std_to_one"] else ones
    return ObsFilter(mean=mean, scale=scale, clip=float(state["clip_by_value"] or 0.0))
