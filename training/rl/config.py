"""Versioned training configurations (TOML files, ``config_version = 1``).

A configuration names everything a run depends on, so a run directory's copy of it (plus
the seed) reproduces the run. Packaged configurations live in ``training/configs/`` and can
be named without the path (``--config ppo_residual``).

Keys (top level):

* ``config_version`` (int, required, 1).
* ``algo``: ``"ppo"``, ``"sac"`` or ``"td3"`` (Stable-Baselines3).
* ``mode``: ``"scratch"`` (the agent's action is the thrust), ``"residual"`` (the action
  corrects the DDP closed-loop control of the episode's scenario:
  :class:`training.rl.residual.ResidualDDPWrapper`), ``"bc"`` (behaviour cloning of DDP
  controls into the policy network, then RL fine-tuning) or ``"dagger"`` (cloning and
  DAgger rounds with the DDP as expert into a :class:`training.rl.guidance_policy.
  CostateGuidancePolicy` on the guidance observation, then PPO fine-tuning:
  :mod:`training.imitation.dagger`).
* ``total_timesteps`` (int >= 0; 0 skips RL, e.g. behaviour cloning only), ``seed`` (int >= 0), ``n_envs`` (int >= 1),
  ``vec_env`` (``"subproc"``: one process per env, ``"dummy"``: in process, one by one, or
  ``"batched"``: every env in one compiled call, :class:`training.rl.vec_env.BatchedVecEnv`;
  ``mode = "scratch"`` without ``perturbation`` only, see :func:`batched_unsupported`).
* ``scenarios``: ``"random"`` (the environment's :class:`~orbit_env.ScenarioSampler` for
  ``scratch``; a reference set of ``train``-split draws for ``residual`` and ``bc``) or
  ``"paper"``.
* ``scenario_preset``: the :class:`~orbit_env.ScenarioSampler` preset of the random
  scenarios (training envs, reference sets, DAgger validation): ``"paper"`` (default),
  ``"wide-leo"`` or ``"many-rev"`` (:data:`orbit_env.sampler.SAMPLER_PRESETS`).
* ``presets``: the sampler presets the trained policy is meant for (a list of
  :data:`orbit_env.sampler.PRESET_NAMES`, no repeats; default ``[scenario_preset]``): what
  a shipped model claims, and the presets its tests and evaluations fly.
* ``residual_scale`` (0 < s <= 1): residual action bound, fraction of ``u_max``.
* ``perturbation``: a preset name of :class:`orbit_env.wrappers.Perturbation` or a table of
  its fields; applied during training.
* ``[env]``: keyword arguments of :class:`orbit_env.envs.OrbitRaisingEnv` (``elements``,
  ``rendezvous``, ``terminal_weight``, ``failure_penalty``, ...).
* ``[references]``: ``n_scenarios`` (train-split draws), ``seed``, ``path`` (default
  ``outputs/references/train-seed<seed>-n<n>``, with ``-<preset>`` after ``train`` for a
  ``scenario_preset`` other than ``"paper"``), ``workers``.
* ``[normalize]``: ``obs``, ``reward`` (bools), ``clip_obs`` (VecNormalize).
* ``[bc]``: ``epochs``, ``batch_size``, ``learning_rate``, ``rollouts_per_reference``,
  ``action_noise`` (std of the noise injected into the expert's rollouts, in action units,
  so the data covers states off the expert's path), ``log_std`` (PPO's exploration after
  cloning).
* ``[dagger]``: ``rounds`` (DAgger rounds after the cloning round 0), ``rollouts_per_round``,
  ``noisy_rollouts_per_reference`` and ``demo_noise`` (round 0's DART rollouts),
  ``epochs_first``, ``epochs_per_round``, ``batch_size``, ``learning_rate``, ``trust_scale``
  (of the linear labels' trust box), ``max_resolves_per_rollout``, ``min_resolve_stages``
  (no re-solve closer to the end), ``workers`` (re-solve processes),
  ``validation_episodes`` and ``validation_seed`` (``train``-split draws scored after each
  round), ``log_std`` (PPO's exploration after DAgger), ``correction_shrink`` (in ``[0, 1]``:
  the fitted multiplier correction is multiplied by it after each round's fit, shrinking the
  policy toward the analytic law where the data do not reach). The network sizes are
  ``algo_kwargs.policy_kwargs.net_arch`` (``pi``: the multiplier network, ``vf``: the critic).
* ``[algo_kwargs]``: keyword arguments of the SB3 algorithm (``learning_rate``,
  ``n_steps``, ``gamma``, ... and a ``[algo_kwargs.policy_kwargs]`` table).
* ``checkpoint_every_steps`` (int > 0).
"""

from __future__ import annotations

import copy
import math
import pathlib
import tomllib
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from orbit_env.validation import check_int
from orbit_env.sampler import PRESET_NAMES

CONFIG_VERSION = 1
ALGOS = ("ppo", "sac", "td3")
MODES = ("scratch", "residual", "bc", "dagger")
VEC_ENVS = ("subproc", "dummy", "batched")
SCENARIO_SOURCES = ("random", "paper")
CONFIG_DIR = pathlib.Path(__file__).parents[1] / "configs"

_DEFAULT_REFERENCES = {"n_scenarios": 64, "seed": 0, "path": None, "workers": None}
_DEFAULT_NORMALIZE = {"obs": True, "reward": True, "clip_obs": 10.0}
_DEFAULT_DAGGER = {"rounds": 4, "rollouts_per_round": 256, "noisy_rollouts_per_reference": 1,
                   "demo_noise": 0.05, "epochs_first": 6, "epochs_per_round": 3, "batch_size": 512,
                   "learning_rate": 1e-3, "trust_scale": 1.0, "max_resolves_per_rollout": 3,
                   "min_resolve_stages": 60, "workers": 2, "validation_episodes": 64, "validation_seed": 1, "log_std": -3.0,
                   "correction_shrink": 1.0}
_DEFAULT_BC = {"epochs": 30, "batch_size": 256, "learning_rate": 1e-3,
               "rollouts_per_reference": 2, "action_noise": 0.05, "log_std": -2.0}


def _merge(name: str, defaults: dict[str, Any], given: dict[str, Any]) -> dict[str, Any]:
    unknown = set(given) - set(defaults)
    if unknown:
        raise ValueError(f"[{name}] has unknown key(s) {sorted(unknown)}; allowed: {sorted(defaults)}")
    return {**defaults, **given}


def _check_choice(name: str, value: Any, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


#: ``[env]`` keys the scorer and the trainer set themselves.
_ENV_SET_BY_RUN = ("scenario", "sampler", "render_mode")


def check_env_table(env: Any) -> None:
    """Validates ``[env]``: every key an :class:`orbit_env.envs.OrbitRaisingEnv` keyword argument
    (not ``scenario``, ``sampler``, ``render_mode``: the run sets them), every value as the
    environment checks it.

    Raises:
        ValueError: naming the key and what is allowed.
    """
    import inspect

    from orbit_env.envs import OrbitRaisingEnv
    from orbit_env.envs.episode import configure

    if not isinstance(env, dict):
        raise ValueError(f"[env] must be a table, got {env!r}")
    params = inspect.signature(OrbitRaisingEnv.__init__).parameters
    allowed = sorted(k for k in params if k not in ("self", *_ENV_SET_BY_RUN))
    unknown = sorted(set(env) - set(allowed))
    if unknown:
        raise ValueError(f"[env] has unknown key(s) {unknown}; allowed: {allowed}")
    values = {k: params[k].default for k in allowed} | dict(env)
    try:
        configure(None, None, **values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"[env]: {exc}") from None


@dataclass(frozen=True)
class TrainConfig:
    """A validated training configuration (see the module docstring for every key)."""

    algo: str = "ppo"
    mode: str = "scratch"
    total_timesteps: int = 100_000
    seed: int = 0
    n_envs: int = 4
    vec_env: str = "subproc"
    scenarios: str = "random"
    scenario_preset: str = "paper"
    presets: list[str] = field(default_factory=list)
    residual_scale: float = 0.1
    perturbation: str | dict[str, Any] = "none"
    checkpoint_every_steps: int = 50_000
    env: dict[str, Any] = field(default_factory=dict)
    references: dict[str, Any] = field(default_factory=lambda: dict(_DEFAULT_REFERENCES))
    normalize: dict[str, Any] = field(default_factory=lambda: dict(_DEFAULT_NORMALIZE))
    bc: dict[str, Any] = field(default_factory=lambda: dict(_DEFAULT_BC))
    dagger: dict[str, Any] = field(default_factory=lambda: dict(_DEFAULT_DAGGER))
    algo_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _check_choice("algo", self.algo, ALGOS)
        _check_choice("mode", self.mode, MODES)
        _check_choice("vec_env", self.vec_env, VEC_ENVS)
        _check_choice("scenarios", self.scenarios, SCENARIO_SOURCES)
        _check_choice("scenario_preset", self.scenario_preset, PRESET_NAMES)
        presets = self.presets
        if not isinstance(presets, (list, tuple)) or len(set(map(str, presets))) != len(presets):
            raise ValueError(f"presets must be a list of distinct names from {list(PRESET_NAMES)}, got {presets!r}")
        for name in presets:
            _check_choice("presets[]", name, PRESET_NAMES)
        object.__setattr__(self, "presets", list(presets) or [self.scenario_preset])
        check_int("total_timesteps", self.total_timesteps, 0)  # 0: no RL (e.g. BC only)
        check_int("seed", self.seed, 0)
        check_int("n_envs", self.n_envs, 1)
        check_int("checkpoint_every_steps", self.checkpoint_every_steps, 1)
        s = self.residual_scale
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not (math.isfinite(s) and 0.0 < s <= 1.0):
            raise ValueError(f"residual_scale must be in (0, 1], got {s!r}")
        if self.mode == "bc" and self.algo != "ppo":
            # Cloning writes into the Gaussian policy's mean network; SAC/TD3 actors differ.
            raise ValueError(f"mode 'bc' is implemented for algo 'ppo', got algo {self.algo!r}")
        object.__setattr__(self, "references", _merge("references", _DEFAULT_REFERENCES, self.references))
        object.__setattr__(self, "normalize", _merge("normalize", _DEFAULT_NORMALIZE, self.normalize))
        object.__setattr__(self, "bc", _merge("bc", _DEFAULT_BC, self.bc))
        object.__setattr__(self, "dagger", _merge("dagger", _DEFAULT_DAGGER, self.dagger))
        for key in ("rounds", "noisy_rollouts_per_reference", "max_resolves_per_rollout", "validation_seed"):
            check_int(f"dagger.{key}", self.dagger[key], 0)
        for key in ("rollouts_per_round", "epochs_first", "epochs_per_round", "batch_size", "min_resolve_stages",
                    "workers"):
            check_int(f"dagger.{key}", self.dagger[key], 1)
        check_int("dagger.validation_episodes", self.dagger["validation_episodes"], 0)
        v = self.dagger["log_std"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"dagger.log_std must be a finite number, got {v!r}")
        for key in ("demo_noise", "learning_rate", "trust_scale"):
            v = self.dagger[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"dagger.{key} must be a finite number > 0, got {v!r}")
        v = self.dagger["correction_shrink"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
            raise ValueError(f"dagger.correction_shrink must be a number in [0, 1], got {v!r}")
        if self.mode == "dagger":
            if self.algo != "ppo":
                raise ValueError(f"mode 'dagger' is implemented for algo 'ppo', got algo {self.algo!r}")
            if self.env.get("observation") != "guidance":
                raise ValueError("mode 'dagger' needs env.observation = \"guidance\" (its policy acts on the "
                                 "guidance observation's sensitivities)")
            if self.normalize["obs"]:
                raise ValueError("mode 'dagger' needs normalize.obs = false: VecNormalize would distort the "
                                 "sensitivities the policy multiplies (the policy standardises its own inputs)")
        for key in ("obs", "reward"):
            if not isinstance(self.normalize[key], bool):
                raise ValueError(f"normalize.{key} must be true or false, got {self.normalize[key]!r}")
        v = self.normalize["clip_obs"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0.0):
            # VecNormalize clips to [-clip_obs, clip_obs]: at or below 0 every observation is one number
            raise ValueError(f"normalize.clip_obs must be a finite number > 0, got {v!r}")
        check_env_table(self.env)
        if not isinstance(self.algo_kwargs, dict) or not isinstance(self.algo_kwargs.get("policy_kwargs", {}), dict):
            raise ValueError("[algo_kwargs] and [algo_kwargs.policy_kwargs] must be tables")
        check_int("references.n_scenarios", self.references["n_scenarios"], 1)
        check_int("references.seed", self.references["seed"], 0)
        for key in ("epochs", "batch_size", "rollouts_per_reference"):
            check_int(f"bc.{key}", self.bc[key], 1)
        self.perturbation_spec()  # validates
        reason = batched_unsupported(self)
        if self.vec_env == "batched" and reason:
            raise ValueError(f"vec_env 'batched' cannot run this configuration: {reason}; use 'dummy' or 'subproc'")

    # ------------------------------------------------------------------------------------
    def perturbation_spec(self):
        """The :class:`orbit_env.wrappers.Perturbation` to train under."""
        from orbit_env.wrappers import Perturbation

        if isinstance(self.perturbation, str):
            return Perturbation.preset(self.perturbation)
        if isinstance(self.perturbation, dict):
            return Perturbation.from_dict(self.perturbation)
        raise ValueError(f"perturbation must be a preset name or a table, got {self.perturbation!r}")

    @property
    def uses_references(self) -> bool:
        """Residual, behaviour-cloning and DAgger runs need DDP references of training scenarios."""
        return self.mode in ("residual", "bc", "dagger")

    def references_path(self) -> pathlib.Path:
        r = self.references
        if r["path"]:
            return pathlib.Path(r["path"])
        preset = "" if self.scenario_preset == "paper" else f"-{self.scenario_preset}"
        return pathlib.Path("outputs/references") / f"train{preset}-seed{r['seed']}-n{r['n_scenarios']}"

    def to_dict(self) -> dict[str, Any]:
        d = {"config_version": CONFIG_VERSION, **copy.deepcopy(asdict(self))}
        # TOML has no null: drop unset optional keys so the dict round-trips through to_toml.
        d["references"] = {k: v for k, v in d["references"].items() if v is not None}
        return d

    def replace(self, **changes: Any) -> "TrainConfig":
        return TrainConfig(**{**{f.name: getattr(self, f.name) for f in fields(self)}, **changes})

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        data = dict(data)
        version = data.pop("config_version", None)
        if version != CONFIG_VERSION:
            raise ValueError(f"config_version must be {CONFIG_VERSION}, got {version!r}")
        names = {f.name for f in fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"unknown configuration key(s) {sorted(unknown)}; allowed: {sorted(names)}")
        return cls(**data)

    @classmethod
    def load(cls, path_or_name: str | pathlib.Path) -> "TrainConfig":
        """Reads a TOML file, or a packaged configuration by name (``training/configs/``)."""
        path = resolve_config_path(path_or_name)
        with open(path, "rb") as fh:
            try:
                data = tomllib.load(fh)
            except tomllib.TOMLDecodeError as exc:
                raise ValueError(f"{path}: invalid TOML: {exc}") from None
        try:
            return cls.from_dict(data)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def to_toml(self) -> str:
        """The configuration as TOML text (what a run directory's ``config.toml`` holds)."""
        return dumps_toml(self.to_dict())


def batched_unsupported(config: TrainConfig) -> str | None:
    """Why ``vec_env = "batched"`` cannot run ``config`` (``None`` if it can).

    The batched env steps bare environments: the per-environment Python wrappers of the
    other modes and of perturbed training have no batched counterpart.
    """
    if config.mode == "residual":
        return ("mode 'residual' runs each env's DDP closed-loop policy in Python inside "
                "ResidualDDPWrapper, one env at a time")
    if config.mode == "bc":
        return "mode 'bc' draws each env's scenarios from its reference pool (ScenarioPoolWrapper), one env at a time"
    from orbit_env.wrappers import Perturbation

    if config.perturbation_spec() != Perturbation():
        return "a perturbation applies PerturbationWrapper's per-env draws to each env's actions, one env at a time"
    return None


def resolve_config_path(path_or_name: str | pathlib.Path) -> pathlib.Path:
    path = pathlib.Path(path_or_name)
    if path.is_file():
        return path
    packaged = CONFIG_DIR / f"{path_or_name}.toml"
    if packaged.is_file():
        return packaged
    names = sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))
    raise ValueError(f"config {str(path_or_name)!r} is neither a file nor a packaged config {names}")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"cannot write {v!r} ({type(v).__name__}) to TOML")


def dumps_toml(data: dict[str, Any], prefix: str = "") -> str:
    """Minimal TOML writer for configuration dicts (scalars, arrays, nested tables)."""
    scalars = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    tables = [(k, v) for k, v in data.items() if isinstance(v, dict)]
    out = "\n".join(scalars) + ("\n" if scalars else "")
    for k, v in tables:
        name = f"{prefix}{k}"
        out += f"\n[{name}]\n" + dumps_toml(v, prefix=f"{name}.")
    return out
