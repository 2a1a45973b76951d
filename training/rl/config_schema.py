"""The schema of a training configuration: every key, its type, range, default and meaning.

:class:`training.rl.config.TrainConfig` validates its scalar keys and its ``[references]``,
``[normalize]``, ``[bc]`` and ``[dagger]`` tables against :data:`FIELDS`, and
``docs/CONFIGURATION.md`` is generated from it (``python -m training.rl.config_schema
--write``; a test checks that the file is up to date), so the reference a user reads and the
checks a run applies cannot drift apart.

The tables that are other libraries' keyword arguments (``[env]``, ``[algo_kwargs]``) and the
structured keys (``presets``, ``perturbation``) are listed here too, with the rule that
checks them; their checks live in :mod:`training.rl.config` and :mod:`training.rl.train`.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
from dataclasses import dataclass
from typing import Any

from orbit_env.sampler import PRESET_NAMES

ALGOS = ("ppo", "sac", "td3")
MODES = ("scratch", "residual", "bc", "dagger")
VEC_ENVS = ("subproc", "dummy", "batched")
SCENARIO_SOURCES = ("random", "paper")
#: Tables whose keys are all in :data:`FIELDS` (unknown keys are refused).
TABLES = ("references", "normalize", "bc", "dagger")
DOC_PATH = pathlib.Path(__file__).parents[2] / "docs" / "CONFIGURATION.md"


@dataclass(frozen=True)
class Field:
    """One configuration key.

    Attributes:
        table: ``""`` for a top-level key, else the table's name.
        key: The key.
        kind: ``"int"``, ``"number"`` (int or float, finite), ``"bool"``, ``"choice"``,
            ``"string"`` or ``"checked"`` (a structured value whose rule is ``doc``'s; checked
            by the configuration's own code, not by :meth:`check`).
        default: The value a missing key takes (``None``: unset, see ``doc``).
        low, high: Bounds of ``"int"`` and ``"number"`` (``None``: unbounded).
        low_open: ``low`` itself is not allowed.
        choices: The allowed values of ``"choice"``.
        optional: ``None`` is allowed (TOML has no null: the key is left out).
        doc: What the key means, with its unit.
    """

    table: str
    key: str
    kind: str
    default: Any
    doc: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    choices: tuple[str, ...] = ()
    optional: bool = False

    @property
    def name(self) -> str:
        """``table.key``, or ``key`` at the top level."""
        return f"{self.table}.{self.key}" if self.table else self.key

    def allowed(self) -> str:
        """The allowed values, in words."""
        if self.kind == "int":
            text = f"integer >= {self.low:g}" if self.high is None else f"integer in [{self.low:g}, {self.high:g}]"
        elif self.kind == "number":
            if self.low is None:
                text = "finite number"
            elif self.high is None:
                text = f"finite number {'>' if self.low_open else '>='} {self.low:g}"
            else:
                text = f"number in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}]"
        elif self.kind == "bool":
            text = "true or false"
        elif self.kind == "choice":
            text = "one of " + ", ".join(f'"{c}"' for c in self.choices)
        elif self.kind == "string":
            text = "string"
        else:
            text = "see the description"
        return text + (" (or left out)" if self.optional else "")

    def check(self, value: Any) -> Any:
        """``value``, unchanged, if it is allowed.

        Raises:
            ValueError: naming the key and what is allowed.
        """
        if value is None and self.optional:
            return value
        ok = {
            "int": lambda v: _is_int(v) and v >= self.low and (self.high is None or v <= self.high),
            "number": lambda v: _is_number(v) and _in_range(v, self.low, self.high, self.low_open),
            "bool": lambda v: isinstance(v, bool),
            "choice": lambda v: v in self.choices,
            "string": lambda v: isinstance(v, str) and v != "",
            "checked": lambda v: True,
        }[self.kind]
        if not ok(value):
            raise ValueError(f"{self.name} must be {_article(self.allowed())}, got {value!r}")
        return value


def _article(text: str) -> str:
    if text.startswith(("one of", "true")):
        return text
    return ("an " if text[0] in "aeiou" else "a ") + text


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _in_range(v: float, low: float | None, high: float | None, low_open: bool) -> bool:
    if low is not None and (v <= low if low_open else v < low):
        return False
    return high is None or v <= high


def _f(table: str, key: str, kind: str, default: Any, doc: str, **kw: Any) -> Field:
    return Field(table, key, kind, default, doc, **kw)


FIELDS: tuple[Field, ...] = (
    # ---------------------------------------------------------------- top level
    _f("", "config_version", "int", 1, "Version of the configuration format; required, and 1.", low=1, high=1),
    _f("", "algo", "choice", "ppo", "The Stable-Baselines3 algorithm.", choices=ALGOS),
    _f("", "mode", "choice", "scratch",
       '"scratch": the action is the thrust; "residual": the action corrects the DDP closed-loop '
       'control of the episode\'s scenario (ResidualDDPWrapper); "bc": behaviour cloning of DDP '
       'controls, then RL fine-tuning (algo "ppo"); "dagger": cloning and DAgger rounds with the DDP '
       'as expert into a CostateGuidancePolicy on the guidance observation, then PPO fine-tuning '
       '(algo "ppo", env.observation = "guidance", normalize.obs = false).', choices=MODES),
    _f("", "total_timesteps", "int", 100_000, "Environment steps of RL (0: none, e.g. cloning only).", low=0),
    _f("", "seed", "int", 0, "Seed of the run (networks, environments, draws).", low=0),
    _f("", "n_envs", "int", 4, "Environments stepped together.", low=1),
    _f("", "vec_env", "choice", "subproc",
       '"subproc": one process per env; "dummy": in process, one by one; "batched": every env in one '
       'compiled call (mode "scratch" without perturbation only).', choices=VEC_ENVS),
    _f("", "scenarios", "choice", "random",
       '"random": the sampler\'s draws (scratch) or a reference set of train-split draws (residual, bc, '
       'dagger); "paper": the paper case.', choices=SCENARIO_SOURCES),
    _f("", "scenario_preset", "choice", "paper",
       "The ScenarioSampler preset of the random scenarios (training envs, reference sets, DAgger "
       "validation).", choices=PRESET_NAMES),
    _f("", "presets", "checked", [],
       "The sampler presets the trained policy is meant for: a list of distinct preset names "
       f"({', '.join(PRESET_NAMES)}); left out: [scenario_preset]."),
    _f("", "residual_scale", "number", 0.1, "Residual action bound (mode \"residual\"), fraction of u_max.",
       low=0.0, high=1.0, low_open=True),
    _f("", "perturbation", "checked", "none",
       "A preset name of orbit_env.wrappers.Perturbation, or a table of its fields; applied during training."),
    _f("", "checkpoint_every_steps", "int", 50_000, "Environment steps between checkpoints.", low=1),
    _f("", "env", "checked", {},
       "Keyword arguments of orbit_env.envs.OrbitRaisingEnv (elements, rendezvous, observation, "
       "terminal_weight, ...; not scenario, sampler or render_mode): every key and value is checked as "
       "the environment checks it."),
    _f("", "algo_kwargs", "checked", {},
       "Keyword arguments of the SB3 algorithm (learning_rate, n_steps, gamma, ...) and an "
       "[algo_kwargs.policy_kwargs] table (net_arch: the network sizes; in mode \"dagger\" pi is the "
       "multiplier network, vf the critic; correction_fade, trust_radius and correction_bound: the "
       "CostateGuidancePolicy's correction fade and guards, checked by the policy's own validators when "
       "the configuration is read); names and values are checked against the algorithm and the policy "
       "before anything is written."),
    # ---------------------------------------------------------------- [references]
    _f("references", "n_scenarios", "int", 64, "Train-split scenarios solved by the DDP for the run.", low=1),
    _f("references", "seed", "int", 0, "Seed of the train-split draws.", low=0),
    _f("references", "path", "string", None,
       "Reference-set folder; left out: outputs/references/train[-<preset>]-seed<seed>-n<n>.", optional=True),
    _f("references", "workers", "int", None, "DDP worker processes; left out: one per CPU.", low=1,
       optional=True),
    # ---------------------------------------------------------------- [normalize]
    _f("normalize", "obs", "bool", True, "Normalise observations (SB3 VecNormalize)."),
    _f("normalize", "reward", "bool", True, "Normalise rewards (SB3 VecNormalize)."),
    _f("normalize", "clip_obs", "number", 10.0, "Normalised observations are clipped to [-clip_obs, clip_obs].",
       low=0.0, low_open=True),
    # ---------------------------------------------------------------- [bc]
    _f("bc", "epochs", "int", 30, "Passes over the cloning data.", low=1),
    _f("bc", "batch_size", "int", 256, "Samples per gradient step.", low=1),
    _f("bc", "learning_rate", "number", 1e-3, "Adam step size of the cloning.", low=0.0, low_open=True),
    _f("bc", "rollouts_per_reference", "int", 2, "Expert rollouts recorded per reference.", low=1),
    _f("bc", "action_noise", "number", 0.05,
       "Std of the noise injected into the expert's rollouts, in action units, so the data covers states "
       "off the expert's path.", low=0.0),
    _f("bc", "log_std", "number", -2.0, "PPO's exploration (log std of the Gaussian) after cloning."),
    # ---------------------------------------------------------------- [dagger]
    _f("dagger", "rounds", "int", 4, "DAgger rounds after the cloning round 0.", low=0),
    _f("dagger", "rollouts_per_round", "int", 256, "Policy rollouts labelled by the expert per round.", low=1),
    _f("dagger", "noisy_rollouts_per_reference", "int", 1, "Round 0's noisy (DART) rollouts per reference.",
       low=0),
    _f("dagger", "demo_noise", "number", 0.05, "Std of round 0's DART noise, in action units.", low=0.0,
       low_open=True),
    _f("dagger", "epochs_first", "int", 6, "Passes over the data in round 0.", low=1),
    _f("dagger", "epochs_per_round", "int", 3, "Passes over the aggregated data in later rounds.", low=1),
    _f("dagger", "batch_size", "int", 512, "Samples per gradient step.", low=1),
    _f("dagger", "learning_rate", "number", 1e-3, "Adam step size.", low=0.0, low_open=True),
    _f("dagger", "trust_scale", "number", 1.0, "Scale of the linear labels' trust box.", low=0.0, low_open=True),
    _f("dagger", "max_resolves_per_rollout", "int", 3, "DDP re-solves allowed per labelled rollout.", low=0),
    _f("dagger", "min_resolve_stages", "int", 60, "No re-solve closer than this many stages to the end.", low=1),
    _f("dagger", "workers", "int", 2, "Re-solve processes.", low=1),
    _f("dagger", "validation_episodes", "int", 64, "Train-split draws scored after each round (0: none).", low=0),
    _f("dagger", "validation_seed", "int", 1, "Seed of the validation draws.", low=0),
    _f("dagger", "log_std", "number", -3.0, "PPO's exploration (log std of the Gaussian) after DAgger."),
    _f("dagger", "correction_shrink", "number", 1.0,
       "The fitted multiplier correction is multiplied by it after each round's fit, shrinking the policy "
       "toward the analytic law where the data do not reach.", low=0.0, high=1.0),
)

_BY_NAME = {f.name: f for f in FIELDS}


def field_of(name: str) -> Field:
    """The field ``name`` (``"table.key"`` or a top-level ``"key"``)."""
    return _BY_NAME[name]


def table_defaults(table: str) -> dict[str, Any]:
    """The defaults of one table's keys."""
    return {f.key: f.default for f in FIELDS if f.table == table}


def check_table(table: str, given: Any) -> dict[str, Any]:
    """``given`` merged over the table's defaults, every key checked.

    Raises:
        ValueError: ``given`` is not a table, has a key outside the schema (the allowed keys
            are listed), or a value outside its range (named).
    """
    if not isinstance(given, dict):
        raise ValueError(f"[{table}] must be a table, got {given!r}")
    defaults = table_defaults(table)
    unknown = set(given) - set(defaults)
    if unknown:
        raise ValueError(f"[{table}] has unknown key(s) {sorted(unknown)}; allowed: {sorted(defaults)}")
    merged = {**defaults, **given}
    for key, value in merged.items():
        _BY_NAME[f"{table}.{key}"].check(value)
    return merged


def render_markdown() -> str:
    """``docs/CONFIGURATION.md``: one table of keys per configuration table."""
    lines = ["# Training configuration reference", "",
             "Generated from `training/rl/config_schema.py` by `python -m training.rl.config_schema --write`;",
             "a test fails when this file and the schema differ. A configuration is a TOML file",
             "(`orbit-raising train --config FILE`, or a packaged name from `training/configs/`); every",
             "key below is checked, with its type and range, before a run writes anything, and a key",
             "that is not listed is refused.", ""]
    for table in ("", *TABLES):
        lines += [f"## {'Top level' if not table else f'[{table}]'}", "",
                  "| key | allowed | default | meaning |", "|---|---|---|---|"]
        for f in FIELDS:
            if f.table == table:
                default = "(left out)" if f.default is None else f"`{_toml(f.default)}`"
                lines.append(f"| `{f.key}` | {f.allowed()} | {default} | {f.doc} |")
        lines.append("")
    return "\n".join(lines)


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, dict):
        return "{}"
    return repr(value)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="print or write docs/CONFIGURATION.md from the schema")
    parser.add_argument("--write", action="store_true", help=f"write {DOC_PATH}")
    args = parser.parse_args(argv)
    text = render_markdown()
    if args.write:
        DOC_PATH.write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
