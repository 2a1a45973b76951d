"""Training runs (``orbit-raising train``): SB3 agents, from scratch, residual or BC-initialised.

A run directory holds (see ``docs/TRAINING.md``)::

    config.toml         the configuration used
    run.json            status, seeds, timesteps done, wall time, reference set used
    model.zip           the final model (``interrupted.zip`` if the run stopped early)
    vecnormalize.pkl    VecNormalize statistics, next to the model
    checkpoints/        model_<steps>_steps.zip + model_vecnormalize_<steps>_steps.pkl
    tb/                 TensorBoard logs (``tensorboard --logdir <run>/tb``)

``--resume`` continues from the newest checkpoint with its normalisation statistics, up to
the configuration's ``total_timesteps``.
"""

from __future__ import annotations

import argparse
import copy
import functools
import math
import pathlib
import pickle
import re
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np

from orbit_env.envs import OrbitRaisingEnv
from training.jobs.interrupt import signals_held, sigterm_raises
from orbit_env.sampler import ScenarioSampler
from orbit_env.scenario import Scenario

from training.rl.config import TrainConfig
from training.rl.config_schema import VEC_ENVS
from training.jobs.files import write_json_atomic

RUN_FORMAT = "orbit-raising.run/1"
CHECKPOINT_PREFIX = "model"


def algo_class(name: str):
    from stable_baselines3 import PPO, SAC, TD3

    return {"ppo": PPO, "sac": SAC, "td3": TD3}[name]


# ---------------------------------------------------------------------------- environments
def reference_files(config: TrainConfig, workers: int | None = None, progress: bool = True) -> list[str]:
    """Paths of the converged DDP references a residual/BC run trains on (generated if missing)."""
    from training.references.sets import generate_references, scenario_key
    from training.references.scenarios import random_scenarios, sampler_of

    root = config.references_path()
    if config.scenarios == "paper":
        scenarios = [Scenario.paper()]
        root = root.parent / "paper"
    else:
        r = config.references
        scenarios = random_scenarios(r["n_scenarios"], r["seed"], split="train",
                                     sampler=sampler_of(config.scenario_preset))
    # The references are solved for the env the agent trains in (as the evaluator does).
    elements, rendezvous = reference_problem(config)
    refs = generate_references(scenarios, root, elements=elements, rendezvous=rendezvous,
                               workers=workers or config.references["workers"], progress=progress)
    wanted = [scenario_key(s, elements, rendezvous, None) for s in scenarios]
    entries = refs.entries()
    # ``k in refs``: finished, i.e. the file still matches its recorded checksum
    files = [str(root / entries[k]["file"]) for k in wanted if k in refs and entries[k]["converged"]]
    if not files:
        raise ValueError(f"no converged DDP reference in {root}: cannot train mode {config.mode!r}")
    return files


#: Keyword arguments of the SB3 algorithms that the run sets itself.
_ALGO_KWARGS_SET_BY_RUN = ("self", "policy", "env", "seed", "device", "verbose", "tensorboard_log",
                           "_init_setup_model")


def _positive_int_list(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in value)


def check_algo_kwargs(config: TrainConfig) -> None:
    """Validates ``[algo_kwargs]`` and its ``policy_kwargs`` against the SB3 algorithm and
    policy before a run writes anything: known keys only, numbers where the algorithm's
    default is a number (integers where it is an integer), ``learning_rate > 0``, and
    ``net_arch`` a list of positive integers or a table of such lists.

    Raises:
        ValueError: naming the key, what it got and what is allowed.
    """
    import inspect

    cls = algo_class(config.algo)
    params = inspect.signature(cls.__init__).parameters
    allowed = sorted(k for k in params if k not in _ALGO_KWARGS_SET_BY_RUN)
    kwargs = dict(config.algo_kwargs)
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise ValueError(f"[algo_kwargs] has unknown key(s) {unknown} for {config.algo}; allowed: {allowed}")
    for key, value in kwargs.items():
        default = params[key].default
        if key == "policy_kwargs" or default is inspect.Parameter.empty:
            continue
        if isinstance(default, bool):
            ok, kind = isinstance(value, bool), "true or false"
        elif isinstance(default, int):
            ok, kind = isinstance(value, int) and not isinstance(value, bool), "an integer"
        elif isinstance(default, float) or key == "learning_rate":
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            kind = "a finite number"
        else:
            continue
        if ok and key == "learning_rate" and not value > 0:
            ok, kind = False, "a number > 0"
        if not ok:
            raise ValueError(f"algo_kwargs.{key} must be {kind}, got {value!r}")
    policy_kwargs = dict(kwargs.get("policy_kwargs") or {})
    policy = policy_class(config)
    if isinstance(policy, str):
        policy = cls.policy_aliases[policy]
    names = {k for c in inspect.getmro(policy) if "__init__" in vars(c)
             for k in inspect.signature(c.__init__).parameters} - {"self", "observation_space", "action_space",
                                                                  "lr_schedule", "args", "kwargs"}
    unknown = sorted(set(policy_kwargs) - names)
    if unknown:
        raise ValueError(f"algo_kwargs.policy_kwargs has unknown key(s) {unknown}; allowed: {sorted(names)}")
    arch = policy_kwargs.get("net_arch")
    if arch is not None and not (_positive_int_list(arch) or (
            isinstance(arch, dict) and arch and all(_positive_int_list(v) for v in arch.values()))):
        raise ValueError("algo_kwargs.policy_kwargs.net_arch must be a list of positive integers or a table "
                         f"of such lists (e.g. pi = [256, 256], vf = [128, 128]), got {arch!r}")


def policy_class(config: TrainConfig) -> Any:
    """SB3 policy of a run: the costate-structured actor for DAgger, else ``"MlpPolicy"``."""
    if config.mode == "dagger":
        from training.rl.guidance_policy import CostateGuidancePolicy

        return CostateGuidancePolicy
    return "MlpPolicy"


def reference_problem(config: TrainConfig) -> tuple[str, bool]:
    """``(elements, rendezvous)`` of the DDP references: those of the training env."""
    return config.env.get("elements", "mee"), bool(config.env.get("rendezvous", True))


def load_references(files: Sequence[str]):
    from ddp_baseline.api import DDPResult

    return [DDPResult.load(f) for f in files]


def reference_scenarios(files: Sequence[str]) -> list[Scenario]:
    """The scenarios of reference files, read from their sets' indexes (no result loaded)."""
    from training.references.sets import ReferenceSet

    indexes: dict[pathlib.Path, dict[str, dict]] = {}
    out = []
    for f in files:
        path = pathlib.Path(f)  # <root>/results/<key>.npz
        root = path.parent.parent
        if root not in indexes:
            indexes[root] = ReferenceSet(root, create=False).entries()
        out.append(Scenario.from_dict(indexes[root][path.stem]["scenario"]))
    return out


def training_sampler(config: TrainConfig) -> ScenarioSampler | None:
    """The sampler of a run's training envs: random scenarios except for residual and BC runs,
    which fly their references' scenarios (DAgger's standalone policy fine-tunes on fresh draws);
    random draws come from the sampler preset ``config.scenario_preset``."""
    if config.scenarios == "random" and config.mode not in ("residual", "bc"):
        return ScenarioSampler.preset(config.scenario_preset)
    return None


def make_single_env(config_dict: dict[str, Any], files: Sequence[str], rank: int) -> gym.Env:
    """One training env: base env, perturbation, residual wrapper, Monitor (picklable factory)."""
    from stable_baselines3.common.monitor import Monitor

    from orbit_env.wrappers import Perturbation, PerturbationWrapper
    from training.rl.residual import ResidualDDPWrapper

    config = TrainConfig.from_dict(config_dict)
    sampler = training_sampler(config)
    env: gym.Env = OrbitRaisingEnv(scenario=Scenario.paper(), sampler=sampler, **config.env)
    perturbation = config.perturbation_spec()
    if perturbation != Perturbation():  # the identity perturbation needs no wrapper
        env = PerturbationWrapper(env, perturbation)
    if config.mode == "residual":
        env = ResidualDDPWrapper(env, load_references(files), residual_scale=config.residual_scale)
    elif config.mode == "bc":
        env = ScenarioPoolWrapper(env, reference_scenarios(files))
    return Monitor(env)


class ScenarioPoolWrapper(gym.Wrapper):
    """Each reset runs a scenario drawn uniformly (``np_random``) from a fixed pool.

    Used by behaviour-cloned agents, which fine-tune on the scenarios they cloned.
    """

    def __init__(self, env: gym.Env, scenarios: Sequence[Scenario]) -> None:
        super().__init__(env)
        if not scenarios:
            raise ValueError("scenarios must not be empty")
        self.scenarios = list(scenarios)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            super().reset(seed=seed)  # seeds np_random
        options = dict(options or {})
        if "scenario" not in options:
            options["scenario"] = self.scenarios[int(self.np_random.integers(len(self.scenarios)))]
        return self.env.reset(seed=seed, options=options)


def make_vec_env(config: TrainConfig, files: Sequence[str]):
    """The (un-normalised) SB3 VecEnv of ``n_envs`` training envs, seeded from ``config.seed``."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    if config.vec_env == "batched":
        venv = make_batched_vec_env(config)
    else:
        fns = [functools.partial(make_single_env, config.to_dict(), list(files), i) for i in range(config.n_envs)]
        venv = SubprocVecEnv(fns) if config.vec_env == "subproc" else DummyVecEnv(fns)
    venv.seed(config.seed)
    return venv


def make_batched_vec_env(config: TrainConfig):
    """The envs of a ``scratch`` or ``dagger`` run without perturbation in one :class:`BatchedVecEnv`
    (``VecMonitor`` in place of each env's ``Monitor``)."""
    from stable_baselines3.common.vec_env import VecMonitor

    from training.rl.vec_env import BatchedVecEnv

    return VecMonitor(BatchedVecEnv(config.n_envs, scenario=Scenario.paper(), sampler=training_sampler(config),
                                    **config.env))


def normalize(venv, config: TrainConfig, gamma: float):
    from stable_baselines3.common.vec_env import VecNormalize

    n = config.normalize
    return VecNormalize(venv, norm_obs=bool(n["obs"]), norm_reward=bool(n["reward"]),
                        clip_obs=float(n["clip_obs"]), gamma=gamma)


# ---------------------------------------------------------------------------- the run
def latest_checkpoint(run_dir: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path | None, int] | None:
    """``(model_zip, vecnormalize_pkl or None, steps)`` of the newest checkpoint, or None."""
    best = None
    for p in (run_dir / "checkpoints").glob(f"{CHECKPOINT_PREFIX}_*_steps.zip"):
        m = re.fullmatch(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip", p.name)
        if m and (best is None or int(m.group(1)) > best[2]):
            vn = p.with_name(f"{CHECKPOINT_PREFIX}_vecnormalize_{m.group(1)}_steps.pkl")
            best = (p, vn if vn.exists() else None, int(m.group(1)))
    return best


def train(config: TrainConfig, run_dir: str | pathlib.Path, *, resume: bool = False,
          progress: bool = True, reference_workers: int | None = None,
          init_from: str | pathlib.Path | None = None) -> pathlib.Path:
    """Runs (or resumes) one training run into ``run_dir``; returns the final model's path.

    ``init_from`` (a run directory, model zip or packaged model name) starts a new run from
    that model's weights and observation/reward statistics (fine-tuning; see
    :func:`init_source` and :func:`initialise_from`) instead of a fresh network (behaviour
    cloning is then skipped).

    Raises:
        ValueError: ``run_dir`` already holds a run and ``resume`` is false, or ``resume``
            finds no checkpoint, or the stored configuration differs from ``config``, or
            ``init_from`` is given with ``resume`` or does not fit ``config``.
    """
    import torch
    from stable_baselines3.common.callbacks import CheckpointCallback
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    run_dir = pathlib.Path(run_dir)
    config_path = run_dir / "config.toml"
    if resume and init_from is not None:
        raise ValueError("init_from starts a new run: it cannot be combined with resume")
    source = None if init_from is None else init_source(init_from, config)  # checked before writing
    check_algo_kwargs(config)
    if resume:
        if not config_path.exists():
            raise ValueError(f"--resume: {run_dir} holds no run (no config.toml)")
        stored = TrainConfig.load(config_path)
        if stored.replace(total_timesteps=config.total_timesteps) != config:
            raise ValueError(f"--resume: the configuration differs from the one in {config_path}")
    elif config_path.exists():
        raise ValueError(f"{run_dir} already holds a run: pass --resume, or choose another --out")
    run_dir.mkdir(parents=True, exist_ok=True)
    set_random_seed(config.seed)
    torch.set_num_threads(1)  # small MLPs: threads cost more than they give, and envs need the cores

    files = reference_files(config, reference_workers, progress) if config.uses_references else []
    cls = algo_class(config.algo)
    gamma = float(config.algo_kwargs.get("gamma", 0.99))
    venv = make_vec_env(config, files)
    done = 0
    info: dict[str, Any] = {"format": RUN_FORMAT, "seed": config.seed, "algo": config.algo,
                            "mode": config.mode, "reference_files": [pathlib.Path(f).name for f in files],
                            "references_path": str(config.references_path()) if files else None}
    t0 = time.time()
    ckpt = latest_checkpoint(run_dir) if resume else None
    if resume and ckpt is None and config.mode != "dagger":  # DAgger resumes from its rounds
        raise ValueError(f"--resume: no checkpoint in {run_dir / 'checkpoints'}")
    if ckpt is not None:
        model_path, vn_path, done = ckpt
        env = VecNormalize.load(str(vn_path), venv) if vn_path else normalize(venv, config, gamma)
        model = cls.load(str(model_path), env=env, device="cpu", tensorboard_log=str(run_dir / "tb"))
        if config.algo != "ppo" and (run_dir / "checkpoints" / f"{CHECKPOINT_PREFIX}_replay_buffer_{done}_steps.pkl").exists():
            model.load_replay_buffer(str(run_dir / "checkpoints" / f"{CHECKPOINT_PREFIX}_replay_buffer_{done}_steps.pkl"))
        info["resumed_from_steps"] = done
    else:
        env = normalize(venv, config, gamma)
        kwargs = copy.deepcopy(config.algo_kwargs)  # SB3 writes into policy_kwargs
        model = cls(policy_class(config), env, seed=config.seed, device="cpu", verbose=0,
                    tensorboard_log=str(run_dir / "tb"), **kwargs)
        # written once the run can start: a start that fails leaves nothing a corrected
        # rerun would have to --resume (cloning and DAgger rounds resume from here on)
        config_path.write_text(config.to_toml())
        if init_from is not None:
            initialise_from(model, env, source)
            info["init_from"] = str(source)
        elif config.mode == "bc":
            from training.imitation.bc import pretrain_from_references

            info["bc"] = pretrain_from_references(model, env, load_references(files), config, progress)
        elif config.mode == "dagger":
            from training.imitation.dagger import pretrain_dagger

            info["dagger"] = pretrain_dagger(model, config, run_dir, load_references(files))
    write_json_atomic(run_dir / "run.json", {**info, "status": "running", "timesteps": done})
    class HeldCheckpoints(CheckpointCallback):
        """SB3's checkpoints, each written whole: a signal during a write waits for its end."""

        def _on_step(self) -> bool:
            with signals_held():
                return super()._on_step()

    callback = HeldCheckpoints(
        save_freq=max(config.checkpoint_every_steps // config.n_envs, 1),
        save_path=str(run_dir / "checkpoints"), name_prefix=CHECKPOINT_PREFIX,
        save_vecnormalize=True, save_replay_buffer=config.algo != "ppo",
    )
    remaining = config.total_timesteps - done
    status = "finished"
    final = run_dir / "model.zip"
    try:
        with sigterm_raises():  # a scheduler's SIGTERM unwinds too, so the run saves what it reached
            if remaining > 0:
                model.learn(total_timesteps=remaining, callback=callback, progress_bar=progress,
                            reset_num_timesteps=not resume, tb_log_name="run")
    except BaseException:
        # Keep what the run reached: the model, its statistics and the record of why it stopped.
        status = "interrupted"
        final = run_dir / "interrupted.zip"
        raise
    finally:
        model.save(str(final))
        env.save(str(final.with_name("vecnormalize.pkl" if status == "finished" else "interrupted_vecnormalize.pkl")))
        write_json_atomic(run_dir / "run.json", {**info, "status": status, "timesteps": int(model.num_timesteps),
                                           "wall_s": time.time() - t0})
        env.close()
    return final


def init_source(spec: str | pathlib.Path, config: TrainConfig) -> pathlib.Path:
    """The model a fine-tuning run starts from (run directory, model zip or packaged name).

    Raises:
        ValueError: no such model, or its ``algo``, ``mode`` or ``residual_scale`` differs
            from ``config``'s.
    """
    from training.rl.packaged import resolve_model

    path = resolve_model(spec)
    source = run_config(path if path.is_dir() else path.parent, f"init_from {str(spec)!r}")
    for key in ("algo", "mode", "residual_scale"):
        if getattr(source, key) != getattr(config, key):
            raise ValueError(f"init_from {str(spec)!r}: its {key} is {getattr(source, key)!r}, "
                             f"the configuration's {getattr(config, key)!r}")
    return path


def load_normalizer(run_dir: pathlib.Path, config: TrainConfig, observation_shape: tuple[int, ...],
                    what: str) -> Any:
    """The run's saved ``VecNormalize`` (``run_dir / "vecnormalize.pkl"``), or None when it
    has none and its configuration does not normalise observations.

    Raises:
        ValueError: the configuration normalises observations (``[normalize] obs = true``)
            but the file is missing (the policy would be fed raw observations), the file
            cannot be read, or its statistics do not fit ``observation_shape``; the message
            names the file.
    """
    vn_path = run_dir / "vecnormalize.pkl"
    if not vn_path.exists():
        if config.normalize["obs"]:
            raise ValueError(f"{what} {str(run_dir)!r}: its config.toml normalises observations "
                             f"([normalize] obs = true) but {vn_path} is missing; without it the "
                             "policy would be fed raw observations")
        return None
    try:
        with open(vn_path, "rb") as fh:
            stats = pickle.load(fh)
        shape = tuple(stats.obs_rms.mean.shape)
    except Exception as exc:  # a truncated or foreign pickle: name the file
        raise ValueError(f"{what} {str(run_dir)!r}: {vn_path} is not a readable VecNormalize file "
                         f"({type(exc).__name__}: {exc})") from None
    if shape != tuple(observation_shape):
        raise ValueError(f"{what} {str(run_dir)!r}: {vn_path} holds statistics of observations of shape "
                         f"{shape}, the model's observations have shape {tuple(observation_shape)}")
    return stats


def initialise_from(model: Any, env: Any, path: pathlib.Path) -> None:
    """Copies a trained model's weights (and optimiser state) into ``model`` and its saved
    VecNormalize statistics into ``env`` (``path``: from :func:`init_source`).

    Raises:
        ValueError: the network shapes differ (the configurations' ``policy_kwargs``).
    """
    run_dir = path if path.is_dir() else path.parent
    try:
        model.set_parameters(str(run_dir / "model.zip" if path.is_dir() else path), exact_match=True,
                             device="cpu")
    except RuntimeError as exc:  # torch: state dict keys or shapes differ
        raise ValueError(f"init_from {str(path)!r}: its network does not fit the configuration's "
                         f"policy_kwargs: {exc}") from None
    source = run_config(run_dir, f"init_from {str(path)!r}")
    stats = load_normalizer(run_dir, source, model.observation_space.shape, "init_from")
    if stats is not None:
        env.obs_rms, env.ret_rms = copy.deepcopy(stats.obs_rms), copy.deepcopy(stats.ret_rms)


def run_config(run_dir: pathlib.Path, what: str) -> TrainConfig:
    """The configuration stored in a run directory's ``config.toml``.

    Raises:
        ValueError: the directory has no ``config.toml`` (a model zip is only usable beside the
            configuration of the run that trained it), or the file is not a valid configuration.
    """
    path = pathlib.Path(run_dir) / "config.toml"
    if not path.is_file():
        hint = ("; a model zip is read with the config.toml of the run that trained it, in the same "
                "folder" if what != "--resume" else "; start a new run without --resume")
        raise ValueError(f"{what}: {run_dir} holds no trained run (no config.toml there{hint})")
    return TrainConfig.load(path)


# ---------------------------------------------------------------------------- trained agents
@dataclass
class Agent:
    """A trained agent ready to score: its model, normalisation and environment stack.

    Attributes:
        name: Run name (the directory's name).
        config: The run's :class:`TrainConfig`.
        model: The SB3 model.
        obs_normalizer: The saved ``VecNormalize`` (observation statistics), or None.
    """

    #: ``predict`` takes a batch of observations (the scorer flies many episodes at once).
    predicts_batches = True

    name: str
    config: TrainConfig
    model: Any
    obs_normalizer: Any = None

    @property
    def env_kwargs(self) -> dict[str, Any]:
        return dict(self.config.env)

    def wrap_env(self, env: gym.Env, reference_fn: Callable[[Scenario], Any]) -> gym.Env:
        """The wrappers the agent was trained with (residual: the DDP of each scenario)."""
        if self.config.mode == "residual":
            from training.rl.residual import ResidualDDPWrapper

            return ResidualDDPWrapper(env, reference_fn, residual_scale=self.config.residual_scale)
        return env

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation, dtype=np.float32)
        if self.obs_normalizer is not None:
            obs = self.obs_normalizer.normalize_obs(obs)
        return self.model.predict(obs, state=state, episode_start=episode_start,
                                  deterministic=deterministic)


def load_agent(path: str | pathlib.Path) -> Agent:
    """Loads a run directory (or its ``model.zip``) written by :func:`train`, or a packaged
    model by name (``load_agent("ppo_residual")``; see :mod:`training.rl.packaged`)."""
    from training.rl.packaged import resolve_model

    path = resolve_model(path)
    run_dir = path if path.is_dir() else path.parent
    model_path = run_dir / "model.zip" if path.is_dir() else path
    if not model_path.exists():
        raise ValueError(f"--model {str(path)!r}: no model file {model_path}")
    config = run_config(run_dir, f"--model {str(path)!r}")
    model = algo_class(config.algo).load(str(model_path), device="cpu")
    normalizer = load_normalizer(run_dir, config, model.observation_space.shape, "--model")
    if normalizer is not None:
        normalizer.training = False
    return Agent(name=run_dir.name, config=config, model=model, obs_normalizer=normalizer)


# ---------------------------------------------------------------------------- CLI
def _run(args: argparse.Namespace) -> int:
    config = TrainConfig.load(args.config)
    changes = {k: v for k, v in (("total_timesteps", args.total_timesteps), ("seed", args.seed),
                                 ("n_envs", args.n_envs), ("vec_env", args.vec_env)) if v is not None}
    if changes:
        config = config.replace(**changes)
    out = run_dir_of(args, config)
    if args.resume:
        config = run_config(out, "--resume").replace(**changes)
    t0 = time.time()
    final = train(config, out, resume=args.resume, progress=not args.no_progress, init_from=args.init_from)
    print(f"trained {config.algo} ({config.mode}) for {config.total_timesteps} steps in "
          f"{time.time() - t0:.0f} s: {final}")
    return 0


def run_dir_of(args: argparse.Namespace, config: TrainConfig | None = None) -> pathlib.Path:
    """The run directory of ``orbit-raising train``: ``--out``, else
    ``runs/<config name>-seed<seed>`` (``config``: the configuration, overrides applied)."""
    if args.out:
        return pathlib.Path(args.out)
    seed = args.seed if args.seed is not None else (config or TrainConfig.load(args.config)).seed
    return pathlib.Path(f"runs/{pathlib.Path(str(args.config)).stem}-seed{seed}")


def register_cli(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser("train", help="train an SB3 agent (PPO/SAC/TD3) on the orbit-raising env")
    p.add_argument("--config", default="ppo_residual",
                   help="TOML file or packaged config name (training/configs/; default ppo_residual)")
    p.add_argument("--out", help="run directory (default runs/<config>-seed<seed>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its newest checkpoint")
    p.add_argument("--init-from", metavar="MODEL",
                   help="fine-tune: start from a trained run's weights and normalisation statistics "
                        "(run directory, model zip or packaged model name: orbit-raising models)")
    p.add_argument("--total-timesteps", type=int, help="override total_timesteps")
    p.add_argument("--seed", type=int, help="override seed")
    p.add_argument("--n-envs", type=int, help="override n_envs")
    p.add_argument("--vec-env", choices=VEC_ENVS,
                   help="override vec_env (batched: scratch runs without perturbation; "
                        "speeds in benchmarks/RESULTS.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=_run)
    return p
