"""Versioned training configurations (TOML files, ``config_version = 1``).

A configuration names everything a run depends on, so a run directory's copy of it (plus
the seed) reproduces the run. Packaged configurations live in ``training/configs/`` and can
be named without the path (``--config ppo_residual``).

Every key, with its type, range, default and meaning, is in
:data:`training.rl.config_schema.FIELDS`, from which ``docs/CONFIGURATION.md`` is generated.
The scalar keys and the ``[references]``, ``[normalize]``, ``[bc]`` and ``[dagger]`` tables are
checked against it; ``presets``, ``perturbation``, ``[env]`` (keyword arguments of
:class:`orbit_env.envs.OrbitRaisingEnv`, checked as the environment checks them) and
``[algo_kwargs]`` (the SB3 algorithm's keywords, checked by
:func:`training.rl.train.check_algo_kwargs` before a run writes anything; in mode ``"dagger"``
the guidance policy's ``correction_fade``, ``trust_radius`` and ``correction_bound`` are
checked here, by the policy's own validators) by their own rules,
and the combinations (``mode = "bc"`` or ``"dagger"`` needs ``algo = "ppo"``, ...) here.
"""

from __future__ import annotations

import copy
import pathlib
import tomllib
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from orbit_env.sampler import PRESET_NAMES

from training.rl.config_schema import FIELDS, TABLES, check_table, table_defaults

CONFIG_VERSION = 1
CONFIG_DIR = pathlib.Path(__file__).parents[1] / "configs"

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


def check_guidance_policy_kwargs(policy_kwargs: dict[str, Any]) -> None:
    """Validates the guidance policy's correction fade and guards in
    ``[algo_kwargs.policy_kwargs]`` (``correction_fade``, ``trust_radius``,
    ``correction_bound``; mode ``"dagger"``) with the policy's own check
    (:func:`training.rl.guidance_policy.check_guard_kwargs`), so a bad value is refused when
    the configuration is read, before any reference is solved.

    Raises:
        ValueError: naming the key (``algo_kwargs.policy_kwargs.<key>``) and what is allowed.
    """
    from training.rl.guidance_policy import GUARD_KWARGS, check_guard_kwargs

    try:
        check_guard_kwargs(**{k: v for k, v in policy_kwargs.items() if k in GUARD_KWARGS})
    except ValueError as exc:
        raise ValueError(f"algo_kwargs.policy_kwargs.{exc}") from None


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
    references: dict[str, Any] = field(default_factory=lambda: table_defaults("references"))
    normalize: dict[str, Any] = field(default_factory=lambda: table_defaults("normalize"))
    bc: dict[str, Any] = field(default_factory=lambda: table_defaults("bc"))
    dagger: dict[str, Any] = field(default_factory=lambda: table_defaults("dagger"))
    algo_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for spec in FIELDS:
            if not spec.table and spec.kind != "checked" and spec.key != "config_version":
                spec.check(getattr(self, spec.key))
        for table in TABLES:
            object.__setattr__(self, table, check_table(table, getattr(self, table)))
        presets = self.presets
        if not isinstance(presets, (list, tuple)) or len(set(map(str, presets))) != len(presets):
            raise ValueError(f"presets must be a list of distinct names from {list(PRESET_NAMES)}, got {presets!r}")
        for name in presets:
            if name not in PRESET_NAMES:
                raise ValueError(f"presets[] must be one of {PRESET_NAMES}, got {name!r}")
        object.__setattr__(self, "presets", list(presets) or [self.scenario_preset])
        if self.mode == "bc" and self.algo != "ppo":
            # Cloning writes into the Gaussian policy's mean network; SAC/TD3 actors differ.
            raise ValueError(f"mode 'bc' is implemented for algo 'ppo', got algo {self.algo!r}")
        if self.mode == "dagger":
            if self.algo != "ppo":
                raise ValueError(f"mode 'dagger' is implemented for algo 'ppo', got algo {self.algo!r}")
            if self.env.get("observation") != "guidance":
                raise ValueError("mode 'dagger' needs env.observation = \"guidance\" (its policy acts on the "
                                 "guidance observation's sensitivities)")
            if self.normalize["obs"]:
                raise ValueError("mode 'dagger' needs normalize.obs = false: VecNormalize would distort the "
                                 "sensitivities the policy multiplies (the policy standardises its own inputs)")
        check_env_table(self.env)
        if not isinstance(self.algo_kwargs, dict) or not isinstance(self.algo_kwargs.get("policy_kwargs", {}), dict):
            raise ValueError("[algo_kwargs] and [algo_kwargs.policy_kwargs] must be tables")
        if self.mode == "dagger":
            check_guidance_policy_kwargs(self.algo_kwargs.get("policy_kwargs", {}))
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
