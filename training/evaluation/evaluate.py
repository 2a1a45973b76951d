"""The scorer: a policy's transfers against the DDP optimum (``orbit-raising evaluate``).

A policy is a trained agent (:class:`Agent` protocol, loaded by the trainer's registered loader:
:mod:`training.evaluation.loaders`) or a
built-in baseline (:data:`BASELINES`): the DDP solution of each scenario replayed open- or
closed-loop, or the scenario's constant nominal thrust. :func:`evaluate` runs one
deterministic episode per (scenario, repeat) and scores it against the scenario's DDP
reference (solved on the fly and cached by :func:`training.references.sets.reference_for`).

Definitions (all costs ``J = sum_k |u_k|^2 dt`` in N^2 s, the paper's eq. 1):

* ``gap = cost_N2s / ddp_cost_N2s - 1`` per episode, ``ddp_cost_N2s`` the cost of the
  *unperturbed* DDP optimum of the scenario (under a perturbation the gap is the price of
  the perturbation plus the policy's sub-optimality).
* ``mean_gap``: mean gap over the **successful** episodes whose DDP reference converged
  (``None`` if there are none): a failed transfer can be cheap by not getting there, so it
  does not enter the headline number. ``mean_gap_all``: the same mean over every episode
  whose reference converged (successful or not). The percentiles ``gap_p50/p90/p95/max``
  are over the same set as ``mean_gap``.
* ``propellant_gap = propellant_kg / ddp_propellant_kg - 1`` per episode: the propellant used
  (``m0_kg`` minus the final mass) against the reference's. The reference minimises what the
  environment charges: with ``env_kwargs={"cost": "propellant"}`` it is the minimum-propellant
  DDP optimum (``ddp_baseline.solve(..., cost="propellant")``), whose propellant gap is then the
  headline to read; otherwise the energy optimum. ``mean_propellant_gap`` and
  ``propellant_gap_max``: over the same episodes as ``mean_gap``.
* ``mean_abs_terminal_error``: mean ``|terminal_error|`` per Keplerian element over all
  episodes, physical units (``a_km`` km, ``e``, angles in deg); read it with care at
  circular and equatorial targets, where some of those angles are undefined.
* ``mean_score_error``: mean score error (:mod:`orbit_env.score`, the quantities the
  success test compares, defined at every target) over all episodes.
* ``preset``: the scenario preset the episodes were drawn from (``None``: scenarios given).
  A label given to :func:`evaluate` is checked against the scenarios: one that no draw of the
  preset could be (:func:`training.references.scenarios.preset_mismatch`) is refused. A
  policy that declares the presets it is meant for (a trained run's ``presets``) is warned
  about (``UserWarning``) when scored on another preset.
* top level, ``cost``: what the environment charges and the reference minimises
  (``"energy"`` or ``"propellant"``); ``mean_energy_gap``: the summary's ``mean_gap`` (the
  energy ``J`` against the reference's); ``mean_gap``: the gap of what the reference
  minimises, the headline: ``mean_energy_gap`` for the energy, ``mean_propellant_gap`` for
  the propellant (where the energy of a propellant optimum is no optimum to compare with).
* ``policy_stats`` (rows of a policy that keeps them, e.g. ``ddp-mpc``): the episode's
  compute, ``n_solves``, ``n_failed`` and ``solve_wall_s`` of its DDP re-solves.

Episode ``j`` (counting scenario by scenario, repeats inside) is reset with
``seed = episode_seed(seed, j)``, independent of the policy, so every policy scored with the
same ``seed`` meets the same perturbation draws (missed-thrust windows, thrust errors,
initial dispersion).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from orbit_env.envs import ELEMENT_NAMES, OrbitRaisingEnv
from orbit_env.sampler import PRESET_NAMES
from orbit_env.scenario import Scenario
from orbit_env.score import SCORE_NAMES
from orbit_env.validation import check_int

from training.evaluation.loaders import load_policy

FORMAT = "orbit-raising.evaluation/1"
#: Baseline name -> DDPPolicy mode (``nominal``: the scenario's constant nominal thrust;
#: ``mpc``: receding-horizon DDP, :class:`training.experts.mpc.DDPMPCPolicy`).
BASELINE_MODES = {"ddp-open-loop": "open_loop", "ddp-closed-loop": "closed_loop",
                  "ddp-closed-loop-beta": "closed_loop_beta", "ddp-mpc": "mpc", "nominal": None}
BASELINES = tuple(BASELINE_MODES)
COMPARE_WITH = ("ddp-open-loop", "ddp-closed-loop")
SCENARIO_KINDS = ("paper", "random")
PERTURBATIONS = ("none", "missed-thrust", "thrust-errors", "dispersion", "all")
DEFAULT_CACHE = "outputs/references/cache"
#: Environment keyword arguments the scorer sets itself (one scenario per episode).
_ENV_KWARGS_SET_HERE = ("scenario", "sampler", "render_mode")

ReferenceFn = Callable[[Scenario], Any]  # scenario -> ddp_baseline.DDPResult
#: Episodes flown at once by a policy that predicts batches (:func:`evaluate`).
BATCH_EPISODES = 16


# ------------------------------------------------------------------------------ policies
@runtime_checkable
class Agent(Protocol):
    """What the scorer needs of a trained agent (what a registered loader returns).

    Attributes:
        name: Label used in reports.
        env_kwargs: Keyword arguments of :class:`OrbitRaisingEnv` it was trained with
            (``elements``, ``rendezvous``, ``terminal_weight``, ...; ``scenario`` and
            ``sampler`` are ignored: the scorer sets the scenario).

    An agent whose ``predict`` also takes a batch of observations ``(n, obs)`` says so with a
    true ``predicts_batches`` attribute: the scorer then flies many episodes at once
    (:func:`run_episodes`).
    """

    name: str
    env_kwargs: dict[str, Any]

    def wrap_env(self, env: gym.Env, reference_fn: ReferenceFn) -> gym.Env:
        """The env stack the agent acts in (e.g. a residual-on-DDP wrapper around ``env``)."""
        ...

    def predict(self, observation: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """``(action, state)`` for one observation of the wrapped env (normalisation applied)."""
        ...


class Predictor(Protocol):
    def predict(self, observation: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, Any]:
        ...


@dataclass(frozen=True)
class Baseline:
    """A built-in policy, rebuilt for every scenario from that scenario's DDP reference.

    Attributes:
        name: One of :data:`BASELINES`.
        env_kwargs: Environment keyword arguments (empty: the environment defaults, or
            those of the policy it is compared with).
    """

    name: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.name not in BASELINES:
            raise ValueError(f"baseline must be one of {BASELINES}, got {self.name!r}")

    def wrap_env(self, env: gym.Env, reference_fn: ReferenceFn) -> gym.Env:
        return env  # baselines act on the plain (possibly perturbed) environment

    def policy_for(self, scenario: Scenario, reference: Any,
                   observed_scenario: Scenario | None = None) -> Predictor:
        """The per-episode policy: ``DDPPolicy(reference, mode)``, ``NominalPolicy(scenario)`` or
        (``ddp-mpc``) ``DDPMPCPolicy(observed_scenario, reference)``. ``ddp-closed-loop`` on a
        reference without neighbouring-optimal gains (an infeasible target certified by the
        restoration) uses the DDP's own gains (``ddp-closed-loop-beta``).

        ``observed_scenario``: the scenario actually run (``info["scenario"]`` at reset, an
        initial-orbit dispersion of ``scenario`` under a perturbation); it fixes the units
        in which the closed loop decodes the observation.
        """
        from training.experts.ddp_policy import DDPPolicy, NominalPolicy

        if self.name == "nominal":
            return NominalPolicy(scenario)
        mode = BASELINE_MODES[self.name]
        if mode == "mpc":
            from training.experts.mpc import DDPMPCPolicy

            return DDPMPCPolicy(observed_scenario or scenario, reference, dtype=np.float64)
        if mode == "closed_loop" and reference.feedback_neighbouring is None:
            # a reference that ended without a backward sweep at its last control (an
            # infeasible target certified by the restoration) has no neighbouring-optimal
            # gains: the closed loop then uses the DDP's own gains
            mode = "closed_loop_beta"
        # float64 actions: the open loop then replays the DDP solution bit for bit (float32
        # rounding alone would move the cost by ~1e-7 relative).
        return DDPPolicy(reference, mode=mode, observation_scenario=observed_scenario, dtype=np.float64)


Policy = Agent | Baseline


def resolve_policy(spec: str | Policy) -> Policy:
    """A baseline name (:data:`BASELINES`), or a trained run that a registered loader
    recognises (:mod:`training.evaluation.loaders`: by default an RLlib algorithm checkpoint,
    an SB3 run directory or model zip, or the name of a packaged model; an existing path wins
    over a name).

    Raises:
        ValueError: neither a baseline name nor anything a loader recognises.
    """
    if not isinstance(spec, str):
        return spec
    if spec in BASELINES:
        return Baseline(spec)
    return load_policy(spec, BASELINES)


def policy_name(policy: Policy) -> str:
    return str(getattr(policy, "name", type(policy).__name__))


# ------------------------------------------------------------------------------- inputs
def episode_seed(seed: int, episode: int) -> int:
    """Reset seed of episode ``episode`` of a run seeded ``seed`` (a uint32, policy-independent)."""
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1)[0])


def check_preset(preset: Any) -> str:
    """``preset`` if it is one of :data:`orbit_env.sampler.PRESET_NAMES`, else ``ValueError``."""
    if not isinstance(preset, str) or preset not in PRESET_NAMES:
        raise ValueError(f"preset must be one of {list(PRESET_NAMES)}, got {preset!r}")
    return preset


def scenarios_for(kind: str, episodes: int, seed: int, preset: str = "paper",
                  progress: bool = False) -> tuple[list[Scenario], int]:
    """The CLI's scenario sets: ``(scenarios, episodes_per_scenario)``.

    ``"paper"``: the paper case, repeated ``episodes`` times (different reset seeds; this
    matters only under a perturbation; ``preset`` must be ``"paper"``). ``"random"``:
    ``episodes`` held-out scenarios of the sampler preset ``preset``
    (``scenario_set("random", episodes, seed, split="test", preset=preset)``; references
    and training use the other splits), one episode each; ``progress``: a bar while a
    large set is drawn.
    """
    from training.references.scenarios import scenario_set

    if kind not in SCENARIO_KINDS:
        raise ValueError(f"scenarios must be one of {SCENARIO_KINDS}, got {kind!r}")
    check_int("episodes", episodes, 1)
    check_preset(preset)
    if kind == "paper":
        if preset != "paper":
            raise ValueError(f"scenarios 'paper' is the paper case itself; preset {preset!r} needs "
                             "scenarios 'random' (held-out draws of the preset)")
        return scenario_set("paper", 1, seed, split="test"), episodes
    return scenario_set("random", episodes, seed, split="test", preset=preset, progress=progress), 1


def resolve_perturbation(perturbation: Any) -> Any:
    """``None`` / a preset name (:data:`PERTURBATIONS`) / a ``Perturbation`` -> ``Perturbation | None``.

    ``None`` and ``"none"`` give ``None``: the environment is then not wrapped at all.
    """
    if perturbation is None:
        return None
    if isinstance(perturbation, str):
        if perturbation not in PERTURBATIONS:
            raise ValueError(f"perturbation must be one of {PERTURBATIONS}, got {perturbation!r}")
        if perturbation == "none":
            return None
        from orbit_env.wrappers import Perturbation

        return Perturbation.preset(perturbation)
    return perturbation


def perturbation_name(perturbation: Any) -> str:
    """``"none"``, the preset whose values ``perturbation`` has, or ``"custom"``."""
    if perturbation is None:
        return "none"
    from orbit_env.wrappers import Perturbation

    for name in PERTURBATIONS:
        if Perturbation.preset(name) == perturbation:
            return name
    return "custom"


def _perturbation_dict(perturbation: Any) -> dict[str, Any]:
    if perturbation is None:
        try:
            from orbit_env.wrappers import Perturbation

            return dict(Perturbation.preset("none").to_dict())
        except ImportError:  # pragma: no cover - wrappers missing
            return {}
    return dict(perturbation.to_dict())


def _env_kwargs(policy: Policy, env_kwargs: Mapping[str, Any] | None) -> dict[str, Any]:
    """The env kwargs used: ``env_kwargs`` if given, else the policy's, minus those set here."""
    base = dict(env_kwargs if env_kwargs is not None else getattr(policy, "env_kwargs", {}) or {})
    return {k: v for k, v in base.items() if k not in _ENV_KWARGS_SET_HERE}


def reference_fn_for(cache_root: str | pathlib.Path, env_kwargs: Mapping[str, Any],
                     ddp_options: Mapping[str, Any] | None = None) -> ReferenceFn:
    """``scenario -> DDPResult``: the cached DDP reference in the env's elements/rendezvous,
    minimising the env's ``cost``."""
    from training.references.sets import ReferenceSet, reference_for

    refs = cache_root if isinstance(cache_root, ReferenceSet) else ReferenceSet(cache_root)
    elements = env_kwargs.get("elements", "mee")
    rendezvous = bool(env_kwargs.get("rendezvous", True))
    cost = env_kwargs.get("cost", "energy")  # the reference minimises what the env charges
    memo: dict[str, Any] = {}

    def fn(scenario: Scenario) -> Any:
        key = json.dumps(scenario.to_dict(), sort_keys=True)
        if key not in memo:  # also spare the index lookups within one evaluation
            memo[key] = reference_for(scenario, refs, elements=elements, rendezvous=rendezvous,
                                      ddp_options=dict(ddp_options) if ddp_options else None, cost=cost)
        return memo[key]

    return fn


def build_env(policy: Policy, scenario: Scenario, env_kwargs: Mapping[str, Any], perturbation: Any,
              reference_fn: ReferenceFn) -> gym.Env:
    """``policy.wrap_env(PerturbationWrapper(OrbitRaisingEnv(scenario, **env_kwargs)))``."""
    env: gym.Env = OrbitRaisingEnv(scenario=scenario, **env_kwargs)
    if perturbation is not None:
        from orbit_env.wrappers import PerturbationWrapper

        env = PerturbationWrapper(env, perturbation)
    return policy.wrap_env(env, reference_fn)


# ----------------------------------------------------------------------------- episodes
def _final_mass_kg(env: gym.Env) -> float | None:
    base = env.unwrapped
    try:
        return float(base.state[6] * base.scenario.reference.mass_kg)
    except (AttributeError, IndexError):  # pragma: no cover - a foreign env
        return None


class EpisodeRun:
    """One deterministic episode in progress: what :func:`run_episode` and
    :func:`run_episodes` record of it, step by step.

    Args:
        env: The (wrapped) environment, reset here with ``seed`` and ``scenario``.
        scenario: Passed as ``reset(options={"scenario": scenario})``.
        seed: The reset seed.
        record: Keep the per-step history.
    """

    def __init__(self, env: gym.Env, scenario: Scenario, seed: int, record: bool = False) -> None:
        self.t0 = time.perf_counter()
        self.env, self.scenario, self.record = env, scenario, record
        self.obs, self.info = env.reset(seed=seed, options={"scenario": scenario})
        self.elements = [np.asarray(self.info["elements"], float)]
        self.thrust: list[np.ndarray] = []
        self.cost = [0.0]
        self.missed: list[bool] = []
        self.total_reward, self.steps, self.done = 0.0, 0, False
        self.wall_s = 0.0
        self.max_steps = 2 * scenario.n_stages + 10  # the env ends at n_stages; this guards a bad wrapper

    def step(self, action: np.ndarray) -> bool:
        """Steps the environment with ``action``; returns whether the episode ended."""
        self.obs, reward, terminated, truncated, info = self.env.step(
            np.asarray(action, dtype=np.float64).reshape(3))
        self.info = info
        self.total_reward += float(reward)
        self.steps += 1
        self.done = bool(terminated or truncated)
        if self.record:
            self.elements.append(np.asarray(info["elements"], float))
            self.thrust.append(np.asarray(info["thrust_N"], float))
            self.cost.append(float(info["cost_N2s"]))
            self.missed.append(bool(info.get("missed_thrust", False)))
        if self.steps > self.max_steps:
            raise RuntimeError(f"episode did not end after {self.steps} steps")
        if self.done:
            self.wall_s = time.perf_counter() - self.t0
        return self.done

    def outcome(self, predictor: Any = None) -> tuple[dict[str, Any], dict[str, np.ndarray] | None]:
        """The raw outcome of the finished episode and (``record``) its history (see
        :func:`run_episode`)."""
        info = self.info
        err = np.asarray(info.get("terminal_error", np.full(6, np.nan)), dtype=float)
        score = np.asarray(info.get("score_error", np.full(6, np.nan)), dtype=float)
        outcome = {
            "is_success": bool(info.get("is_success", False)),
            "end_reason": str(info.get("end_reason", "truncated")),
            "terminal_error": dict(zip(ELEMENT_NAMES, err.tolist())),
            "score_error": dict(zip(SCORE_NAMES, score.tolist())),
            "cost_N2s": float(info["cost_N2s"]),
            "final_mass_kg": _final_mass_kg(self.env),
            "steps": self.steps,
            "return": self.total_reward,
            "wall_s": self.wall_s,
        }
        stats = getattr(predictor, "stats", None)
        if isinstance(stats, Mapping):  # a policy that counts its own work (ddp-mpc's solves)
            outcome["policy_stats"] = {k: v for k, v in stats.items()
                                       if k in ("n_solves", "n_failed", "solve_wall_s")}
        history = None
        if self.record:
            dt = self.scenario.stage_duration_s
            history = {"t_s": np.arange(self.steps + 1) * dt, "elements": np.array(self.elements),
                       "thrust_N": np.array(self.thrust).reshape(-1, 3), "cost_N2s": np.array(self.cost),
                       "missed_thrust": np.array(self.missed, dtype=bool)}
        return outcome, history


def run_episode(env: gym.Env, predictor_for: Callable[[dict[str, Any]], Predictor], scenario: Scenario,
                seed: int, record: bool = False) -> tuple[dict[str, Any], dict[str, np.ndarray] | None]:
    """One deterministic episode; returns its raw outcome and (``record``) per-step history.

    Args:
        env: The (wrapped) environment.
        predictor_for: Reset ``info`` -> the policy acting in this episode.
        scenario: Passed as ``reset(options={"scenario": scenario})``.
        seed: The reset seed.
        record: Keep the per-step history.

    The history holds ``t_s (steps+1,)`` [s], ``elements (steps+1, 6)`` (``a_km, e, i_deg,
    raan_deg, argp_deg, nu_deg``), ``cost_N2s (steps+1,)``, ``thrust_N (steps, 3)`` TNH [N]
    as executed by the environment (after any perturbation) and ``missed_thrust (steps,)``
    (bool; all false without a :class:`~orbit_env.wrappers.PerturbationWrapper`).
    """
    run = EpisodeRun(env, scenario, seed, record)
    predictor = predictor_for(run.info)
    while not run.done:
        action, _ = predictor.predict(run.obs, deterministic=True)
        run.step(action)
    return run.outcome(predictor)


def run_episodes(envs: Sequence[gym.Env], predictor: Predictor, scenarios: Sequence[Scenario],
                 seeds: Sequence[int], record: bool = False) -> list[tuple[dict[str, Any], Any]]:
    """:func:`run_episode` of several episodes at once, for a policy that predicts batches
    (:func:`predicts_batches`): every step stacks the observations of the episodes still
    running into one ``predict`` call. Episode ``i`` flies ``envs[i]`` on ``scenarios[i]``
    from seed ``seeds[i]``; its ``wall_s`` is the wall time of the whole batch up to its end.

    The actions are those of the policy's batched forward pass, which may differ from the
    single-observation one in the last bits (a network's matrix products are summed in
    another order): an episode's figures then agree with :func:`run_episode`'s to round-off,
    not bit for bit.
    """
    runs = [EpisodeRun(env, sc, s, record) for env, sc, s in zip(envs, scenarios, seeds)]
    active = list(range(len(runs)))
    while active:
        obs = np.stack([runs[i].obs for i in active])
        actions, _ = predictor.predict(obs, deterministic=True)
        actions = np.asarray(actions).reshape(len(active), 3)
        active = [i for i, a in zip(active, actions) if not runs[i].step(a)]
    return [run.outcome(predictor) for run in runs]


def predicts_batches(policy: Any) -> bool:
    """Whether ``policy.predict`` takes a batch of observations ``(n, obs)`` and returns ``(n, 3)``
    actions, each as for its row alone (a policy says so with ``predicts_batches = True``)."""
    return bool(getattr(policy, "predicts_batches", False))


def _gap(cost: float, ddp_cost: float) -> float:
    return cost / ddp_cost - 1.0 if ddp_cost > 0.0 else math.nan


def evaluate(
    policy: str | Policy,
    scenarios: Sequence[Scenario] | Scenario,
    *,
    episodes_per_scenario: int = 1,
    seed: int = 0,
    perturbation: Any = None,
    cache_root: str | pathlib.Path = DEFAULT_CACHE,
    env_kwargs: Mapping[str, Any] | None = None,
    trajectories: bool = False,
    ddp_options: Mapping[str, Any] | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
    preset: str | None = None,
    batch_episodes: int = BATCH_EPISODES,
) -> dict[str, Any]:
    """Scores ``policy`` on ``scenarios`` (``episodes_per_scenario`` episodes each).

    Args:
        policy: An :class:`Agent`, a :class:`Baseline`, or a spec for :func:`resolve_policy`.
        scenarios: The scenarios (each must have ``u_max_N``).
        episodes_per_scenario: Repeats per scenario (differ only by the reset seed).
        seed: Base seed of :func:`episode_seed`.
        perturbation: ``None``, a preset name or a ``orbit_env.wrappers.Perturbation``.
        cache_root: Reference cache directory (:func:`training.references.sets.reference_for`).
        env_kwargs: :class:`OrbitRaisingEnv` keyword arguments; default the policy's.
        trajectories: Also return per-step histories (key ``"trajectories"``, numpy arrays,
            not written to JSON) for :mod:`training.evaluation.plots`.
        ddp_options: DDP options of the references (``None``: the defaults).
        progress: Called with every finished episode row (plus its ``policy`` name).
        preset: The sampler preset the scenarios were drawn from, recorded in the
            evaluation (``None``: not from a preset; :func:`evaluate_preset` draws them);
            checked: a scenario that no draw of the preset could be is refused
            (:func:`check_preset_label`).
        batch_episodes: Episodes flown at once by a policy that predicts batches
            (:func:`predicts_batches`; the others fly one at a time): each step's
            observations go through one forward pass (:func:`run_episodes`). 1: one at a time.

    Returns:
        The evaluation (see :func:`write_json` for the format): ``policy``, ``seed``,
        ``episodes_per_scenario``, ``perturbation`` (dict), ``env_kwargs``, ``scenarios``
        (``Scenario.to_dict`` list), ``episodes`` (rows), ``summary``, ``success_rate``,
        ``cost``, ``mean_gap``, ``mean_energy_gap``, ``preset``, ``format`` (the headline
        keys: module docstring).

    Raises:
        ValueError: a bad argument (named), or a ``preset`` the scenarios disagree with.
    """
    policy = resolve_policy(policy)
    scenarios = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
    if not scenarios:
        raise ValueError("scenarios must not be empty")
    if preset is not None:
        check_preset_label(preset, scenarios)
        warn_if_preset_undeclared(policy, preset)
    check_int("episodes_per_scenario", episodes_per_scenario, 1)
    check_int("seed", seed, 0)
    check_int("batch_episodes", batch_episodes, 1)
    perturbation = resolve_perturbation(perturbation)
    kwargs = _env_kwargs(policy, env_kwargs)
    ref_fn = reference_fn_for(cache_root, kwargs, ddp_options)
    t0 = time.perf_counter()
    rows, histories = [], []

    def add_row(i: int, r: int, reference: Any, outcome: dict[str, Any], history: Any) -> None:
        j = len(rows)
        mass = outcome["final_mass_kg"]
        propellant = math.nan if mass is None else scenarios[i].m0_kg - mass
        row = {"episode": j, "scenario": i, "repeat": r, "seed": episode_seed(seed, j), **outcome,
               "ddp_cost_N2s": float(reference.cost_N2s),
               "gap": _gap(outcome["cost_N2s"], float(reference.cost_N2s)),
               "propellant_kg": propellant, "ddp_propellant_kg": reference.propellant_kg,
               "propellant_gap": _gap(propellant, reference.propellant_kg),
               "ddp_converged": bool(reference.converged)}
        rows.append(row)
        if trajectories:
            histories.append(_with_reference(history, row, reference, policy_name(policy)))
        if progress:
            progress({**row, "policy": policy_name(policy)})

    episodes = [(i, r) for i in range(len(scenarios)) for r in range(episodes_per_scenario)]
    if predicts_batches(policy) and len(episodes) > 1:
        # many episodes at once: one batched forward pass of the policy per step
        for start in range(0, len(episodes), batch_episodes):
            chunk = episodes[start:start + batch_episodes]
            references = [ref_fn(scenarios[i]) for i, _ in chunk]
            envs = [build_env(policy, scenarios[i], kwargs, perturbation, ref_fn) for i, _ in chunk]
            results = run_episodes(envs, policy, [scenarios[i] for i, _ in chunk],
                                   [episode_seed(seed, start + q) for q in range(len(chunk))], record=trajectories)
            for (i, r), reference, (outcome, history), env in zip(chunk, references, results, envs):
                add_row(i, r, reference, outcome, history)
                env.close()
    else:
        for i, scenario in enumerate(scenarios):
            reference = ref_fn(scenario)
            env = build_env(policy, scenario, kwargs, perturbation, ref_fn)
            predictor_for = _predictor_factory(policy, scenario, reference)
            for r in range(episodes_per_scenario):
                outcome, history = run_episode(env, predictor_for, scenario, episode_seed(seed, len(rows)),
                                               record=trajectories)
                add_row(i, r, reference, outcome, history)
            env.close()
    out: dict[str, Any] = {
        "format": FORMAT,
        "policy": policy_name(policy),
        "seed": seed,
        "episodes_per_scenario": episodes_per_scenario,
        "perturbation": _perturbation_dict(perturbation),
        "perturbation_name": perturbation_name(perturbation),
        "preset": preset,
        "env_kwargs": kwargs,
        "scenarios": [s.to_dict() for s in scenarios],
        "episodes": rows,
        "summary": summarize(rows, wall_s=time.perf_counter() - t0),
    }
    out["success_rate"] = out["summary"]["success_rate"]
    out.update(headline_gaps(out["summary"], kwargs.get("cost", "energy")))
    if trajectories:
        out["trajectories"] = histories
    return out


def evaluate_preset(policy: str | Policy, preset: str = "paper", episodes: int = 100, seed: int = 0,
                    **kwargs: Any) -> dict[str, Any]:
    """Scores ``policy`` on ``episodes`` held-out scenarios of the sampler preset ``preset``
    (:func:`scenarios_for` ``("random", episodes, seed, preset)``, one episode each);
    ``kwargs`` are those of :func:`evaluate`. The evaluation records the preset."""
    scenarios, per = scenarios_for("random", episodes, seed, check_preset(preset))
    return evaluate(policy, scenarios, episodes_per_scenario=per, seed=seed, preset=preset, **kwargs)


def headline_gaps(summary: Mapping[str, Any], cost: str) -> dict[str, Any]:
    """The evaluation's top-level gaps of a ``summary`` scored under the env ``cost``:
    ``cost``, ``mean_energy_gap`` (the energy against the reference's) and ``mean_gap`` (the
    gap of what the reference minimises: the energy's, or the propellant's for
    ``cost="propellant"``)."""
    headline = summary["mean_propellant_gap"] if cost == "propellant" else summary["mean_gap"]
    return {"cost": cost, "mean_gap": headline, "mean_energy_gap": summary["mean_gap"]}


def check_preset_label(preset: str, scenarios: Sequence[Scenario]) -> str:
    """``preset`` if every scenario could be a draw of it, else ``ValueError`` naming the
    first scenario that could not and why."""
    from training.references.scenarios import preset_mismatch

    check_preset(preset)
    for i, scenario in enumerate(scenarios):
        why = preset_mismatch(scenario, preset)
        if why is not None:
            raise ValueError(f"preset {preset!r} does not describe the scenarios: scenario {i} is no draw "
                             f"of it ({why}); give the preset the scenarios were drawn from, or none")
    return preset


def declared_presets(policy: Any) -> list[str] | None:
    """The sampler presets a policy says it is meant for: its ``presets``, or its training
    configuration's (a trained run's ``config.presets``); ``None`` where it says none."""
    presets = getattr(policy, "presets", None)
    if presets is None:
        presets = getattr(getattr(policy, "config", None), "presets", None)
    return None if presets is None else [str(p) for p in presets]


class UndeclaredPresetWarning(UserWarning):
    """A policy is scored on a preset it does not declare (:func:`warn_if_preset_undeclared`)."""


def warn_if_preset_undeclared(policy: Any, preset: str) -> None:
    """An :class:`UndeclaredPresetWarning` (a ``UserWarning``) when ``policy`` declares its
    presets and ``preset`` is not among them (the scores are then of scenarios it was not made
    for)."""
    declared = declared_presets(policy)
    if declared and preset not in declared:
        warnings.warn(f"model {policy_name(policy)!r} declares presets {declared}; scored on preset "
                      f"{preset!r}, which it was not trained for", UndeclaredPresetWarning, stacklevel=3)


def _predictor_factory(policy: Policy, scenario: Scenario, reference: Any) -> Callable[[dict[str, Any]], Predictor]:
    if isinstance(policy, Baseline):
        return lambda info: policy.policy_for(scenario, reference, info.get("scenario", scenario))
    return lambda info: policy


def _with_reference(history: dict[str, np.ndarray], row: dict[str, Any], reference: Any,
                    name: str) -> dict[str, Any]:
    return {**history, "policy": name, "episode": row["episode"], "scenario": row["scenario"],
            "seed": row["seed"], "is_success": row["is_success"],
            "target": reference.scenario.target.as_array(),
            "ddp": {"t_s": np.asarray(reference.t_s), "thrust_N": np.asarray(reference.thrust_N),
                    "kepler": np.asarray(reference.kepler), "cost_N2s": float(reference.cost_N2s)}}


def summarize(rows: Sequence[Mapping[str, Any]], wall_s: float | None = None) -> dict[str, Any]:
    """Summary statistics of episode rows (definitions in the module docstring)."""
    n = len(rows)
    ok = [r for r in rows if r["is_success"]]
    gaps_ok = np.array([r["gap"] for r in ok if r["ddp_converged"] and math.isfinite(r["gap"])])
    gaps_all = np.array([r["gap"] for r in rows if r["ddp_converged"] and math.isfinite(r["gap"])])
    propellant_ok = np.array([r["propellant_gap"] for r in ok if r["ddp_converged"]
                              and math.isfinite(r.get("propellant_gap", math.nan))])

    def stat(fn, values):
        return float(fn(values)) if len(values) else None

    def finite_abs(key: str, names: Sequence[str]) -> dict[str, list[float]]:
        values = {name: [] for name in names}
        for r in rows:
            for name, v in (r.get(key) or {}).items():
                if name in values and v is not None and math.isfinite(v):
                    values[name].append(abs(v))
        return values

    errors = finite_abs("terminal_error", ELEMENT_NAMES)
    scores = finite_abs("score_error", SCORE_NAMES)
    reasons: dict[str, int] = {}
    for r in rows:
        reasons[r["end_reason"]] = reasons.get(r["end_reason"], 0) + 1
    return {
        "n_episodes": n,
        "n_success": len(ok),
        "success_rate": len(ok) / n if n else 0.0,
        "n_ddp_converged": sum(bool(r["ddp_converged"]) for r in rows),
        "mean_gap": stat(np.mean, gaps_ok),
        "mean_gap_all": stat(np.mean, gaps_all),
        "gap_p50": stat(lambda g: np.percentile(g, 50), gaps_ok),
        "gap_p90": stat(lambda g: np.percentile(g, 90), gaps_ok),
        "gap_p95": stat(lambda g: np.percentile(g, 95), gaps_ok),
        "gap_max": stat(np.max, gaps_ok),
        "mean_propellant_gap": stat(np.mean, propellant_ok),
        "propellant_gap_max": stat(np.max, propellant_ok),
        "mean_cost_N2s": stat(np.mean, [r["cost_N2s"] for r in rows]),
        "mean_ddp_cost_N2s": stat(np.mean, [r["ddp_cost_N2s"] for r in rows]),
        "mean_abs_terminal_error": {k: stat(np.mean, v) for k, v in errors.items()},
        "mean_score_error": {k: stat(np.mean, v) for k, v in scores.items()},
        "end_reasons": reasons,
        "wall_s": float(wall_s) if wall_s is not None else float(sum(r["wall_s"] for r in rows)),
    }


# ------------------------------------------------------------------------------ compare
def compare(
    policies: Sequence[str | Policy],
    scenarios: Sequence[Scenario] | Scenario,
    *,
    env_kwargs: Mapping[str, Any] | None = None,
    trajectories: bool = False,
    **kwargs: Any,
) -> dict[str, Any]:
    """Scores several policies on the same scenarios, seeds, perturbation and env settings.

    The first policy is the main one: the result is its evaluation (as :func:`evaluate`)
    plus ``comparison`` (policy name -> summary, main first) and ``comparison_episodes``
    (name -> rows). Unless ``env_kwargs`` is given every policy runs in the main policy's
    environment settings (a baseline has none of its own), so the scores are comparable.
    ``kwargs`` go to :func:`evaluate`. With ``trajectories``, ``comparison_trajectories``
    holds each policy's histories.
    """
    resolved = [resolve_policy(p) for p in policies]
    if not resolved:
        raise ValueError("policies must not be empty")
    names = [policy_name(p) for p in resolved]
    if len(set(names)) != len(names):
        raise ValueError(f"policies must have distinct names, got {names}")
    shared = _env_kwargs(resolved[0], env_kwargs)
    evals = [evaluate(p, scenarios, env_kwargs=shared, trajectories=trajectories, **kwargs) for p in resolved]
    main = dict(evals[0])
    main["comparison"] = {e["policy"]: e["summary"] for e in evals}
    main["comparison_episodes"] = {e["policy"]: e["episodes"] for e in evals}
    if trajectories:
        main["comparison_trajectories"] = {e["policy"]: e["trajectories"] for e in evals}
    return main


# ------------------------------------------------------------------------------- output
_JSON_DROP = ("trajectories", "comparison_trajectories")


def _jsonable(value: Any) -> Any:
    """Numpy -> Python, non-finite floats -> ``None`` (strict JSON)."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def to_json_dict(evaluation: Mapping[str, Any]) -> dict[str, Any]:
    """The JSON document: the evaluation minus the per-step histories, strict JSON values."""
    return _jsonable({k: v for k, v in evaluation.items() if k not in _JSON_DROP})


def write_json(evaluation: Mapping[str, Any], path: str | pathlib.Path) -> pathlib.Path:
    """Writes :func:`to_json_dict` of ``evaluation`` (format :data:`FORMAT`) atomically: a
    reader sees the old file or the new one, never half of one."""
    from training.jobs.files import write_json_atomic

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, to_json_dict(evaluation), indent=2)
    return path


def _fmt(value: Any, spec: str, scale: float = 1.0) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    text = format(value * scale, spec)
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text  # no "-0.000"


_ERR_COLUMNS = (("a_km", "abs(da) km", ".3f"), ("e", "abs(de)", ".2e"), ("i_deg", "abs(di) deg", ".4f"),
                ("raan_deg", "abs(dRAAN) deg", ".4f"), ("argp_deg", "abs(dargp) deg", ".3f"),
                ("nu_deg", "abs(dnu) deg", ".3f"))


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return lines + ["| " + " | ".join(r) + " |" for r in rows]


def episodes_table(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    header = ["ep", "scenario", "seed", "success", "end", "cost N^2 s", "DDP cost N^2 s", "gap %",
              *[c[1] for c in _ERR_COLUMNS], "final mass kg", "steps"]
    body = [[str(r["episode"]), str(r["scenario"]), str(r["seed"]), "yes" if r["is_success"] else "no",
             r["end_reason"], _fmt(r["cost_N2s"], ".2f"), _fmt(r["ddp_cost_N2s"], ".2f")
             + ("" if r["ddp_converged"] else " (not conv.)"), _fmt(r["gap"], ".3f", 100.0),
             *[_fmt(abs(r["terminal_error"][k]) if r["terminal_error"][k] is not None else None, f)
               for k, _, f in _ERR_COLUMNS],
             _fmt(r["final_mass_kg"], ".3f"), str(r["steps"])] for r in rows]
    return _table(header, body)


def summary_table(summaries: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """One row per policy: success, gap statistics (%), mean |terminal error|, wall time."""
    header = ["policy", "episodes", "success", "mean gap %", "mean gap (all) %", "p50 %", "p90 %", "p95 %",
              "max %", *[c[1] for c in _ERR_COLUMNS], "wall s"]
    body = [[name, str(s["n_episodes"]), f"{s['n_success']}/{s['n_episodes']} ({100 * s['success_rate']:.1f}%)",
             _fmt(s["mean_gap"], ".3f", 100.0), _fmt(s["mean_gap_all"], ".3f", 100.0),
             _fmt(s["gap_p50"], ".3f", 100.0), _fmt(s["gap_p90"], ".3f", 100.0), _fmt(s["gap_p95"], ".3f", 100.0),
             _fmt(s["gap_max"], ".3f", 100.0),
             *[_fmt(s["mean_abs_terminal_error"][k], f) for k, _, f in _ERR_COLUMNS], _fmt(s["wall_s"], ".1f")]
            for name, s in summaries.items()]
    return _table(header, body)


def side_by_side_table(comparison_episodes: Mapping[str, Sequence[Mapping[str, Any]]]) -> list[str]:
    """Per episode, each policy's success and gap (same seeds, so the same perturbations)."""
    names = list(comparison_episodes)
    first = comparison_episodes[names[0]]
    header = ["ep", "scenario", "seed", *[f"{n}: success / gap %" for n in names]]
    body = []
    for j, r in enumerate(first):
        cells = [f"{'yes' if rows[j]['is_success'] else 'no'} / {_fmt(rows[j]['gap'], '.3f', 100.0)}"
                 for rows in comparison_episodes.values()]
        body.append([str(r["episode"]), str(r["scenario"]), str(r["seed"]), *cells])
    return _table(header, body)


def to_markdown(evaluation: Mapping[str, Any], episodes: bool = True) -> str:
    """Markdown report: header, summary table (or the comparison table), per-episode rows."""
    lines = [f"# Evaluation of `{evaluation['policy']}`", "",
             (f"{len(evaluation['episodes'])} episodes on {len(evaluation['scenarios'])} scenario(s), "
              f"seed {evaluation['seed']}, perturbation: {evaluation.get('perturbation_name', 'custom')}; "
              "gap = cost / DDP cost - 1 (mean over successful episodes; 'all': every episode)."), "",
             "## Summary", ""]
    summaries = evaluation.get("comparison") or {evaluation["policy"]: evaluation["summary"]}
    lines += summary_table(summaries)
    if evaluation.get("comparison_episodes") and len(evaluation["comparison_episodes"]) > 1:
        lines += ["", "## Side by side", ""] + side_by_side_table(evaluation["comparison_episodes"])
    if episodes:
        lines += ["", f"## Episodes of `{evaluation['policy']}`", ""] + episodes_table(evaluation["episodes"])
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------- CLI
def _parse_episode_list(text: str | None, n: int) -> list[int]:
    if text is None:
        return [0]
    try:
        chosen = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"plot-episodes must be comma-separated episode indices in [0, {n}), got {text!r}") from None
    bad = [j for j in chosen if not 0 <= j < n]
    if bad or not chosen:
        raise ValueError(f"plot-episodes must be comma-separated episode indices in [0, {n}), got {text!r}")
    return chosen


def _cli(args: argparse.Namespace) -> int:
    preset = check_preset(args.preset) if args.preset is not None else None
    if args.scenarios is None:
        args.scenarios = "paper" if preset is None else "random"
    if args.scenarios not in SCENARIO_KINDS:
        raise ValueError(f"scenarios must be one of {SCENARIO_KINDS}, got {args.scenarios!r}")
    if args.perturbation not in PERTURBATIONS:
        raise ValueError(f"perturbation must be one of {PERTURBATIONS}, got {args.perturbation!r}")
    check_int("episodes", args.episodes, 1)
    check_int("seed", args.seed, 0)
    check_int("batch-episodes", args.batch_episodes, 1)
    _check_cli_outputs(args)
    policy = resolve_policy(args.model)
    if not isinstance(policy, Baseline):
        import torch

        torch.set_num_threads(1)  # one observation a step: threads only fight the env for the cores
    scenarios, per = scenarios_for(args.scenarios, args.episodes, args.seed, preset or "paper",
                                   progress=not args.quiet)
    n_total = len(scenarios) * per
    plot_episodes = _parse_episode_list(args.plot_episodes, n_total) if args.plots else []
    others = [b for b in COMPARE_WITH if b != policy_name(policy)] if args.compare else []

    def progress(row: dict[str, Any]) -> None:
        if not args.quiet:
            print(f"  {row['policy']} episode {row['episode']}: success={row['is_success']} end={row['end_reason']} "
                  f"cost={row['cost_N2s']:.2f} N^2 s gap={100 * row['gap']:.3f}%", file=sys.stderr)

    drawn_from = (preset or "paper") if args.scenarios == "random" else None
    if drawn_from is not None:
        _print_preset_warning(policy, drawn_from)
    common = {"episodes_per_scenario": per, "seed": args.seed, "perturbation": args.perturbation,
              "cache_root": args.cache, "trajectories": bool(args.plots), "progress": progress,
              "preset": drawn_from, "batch_episodes": args.batch_episodes}
    with warnings.catch_warnings():  # said once above, before the episodes
        warnings.simplefilter("ignore", UndeclaredPresetWarning)
        if others:
            result = compare([policy, *others], scenarios, **common)
        else:
            result = evaluate(policy, scenarios, **common)
    result["scenario_set"] = {"kind": args.scenarios, "episodes": args.episodes, "seed": args.seed,
                              "split": "test", "preset": drawn_from}
    write_json(result, args.json)
    report = to_markdown(result, episodes=not args.quiet)
    if args.markdown:
        pathlib.Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.markdown).write_text(to_markdown(result))
    if args.plots:
        from training.evaluation.plots import episode_plots

        paths = episode_plots(result, args.plots, episodes=plot_episodes)
        if not args.quiet:
            print(f"{len(paths)} plots written to {args.plots}", file=sys.stderr)
    print(report, end="")
    return 0


def _check_cli_outputs(args: argparse.Namespace) -> None:
    """Refuses, before any episode flies, outputs that would be found unusable after them:
    two outputs of one path, a ``--json``/``--markdown`` file that cannot be opened for writing
    (:func:`~training.jobs.files.check_output_file`), a ``--plots`` folder that cannot be
    written, a ``--cache`` that is a file."""
    from training.jobs.files import check_distinct_outputs, check_output_dir, check_output_file

    check_distinct_outputs({"--json": args.json, "--markdown": args.markdown, "--plots": args.plots,
                            "--cache": args.cache})
    check_output_file(args.json, "--json")
    if args.markdown:
        check_output_file(args.markdown, "--markdown")
    if args.plots:
        check_output_dir(args.plots, "--plots")
    if pathlib.Path(args.cache).exists() and not pathlib.Path(args.cache).is_dir():
        raise ValueError(f"--cache {args.cache!r} is a file, not a folder")


def _print_preset_warning(policy: Policy, preset: str) -> None:
    """Prints :func:`warn_if_preset_undeclared`'s warning, if any, as one line on stderr."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UndeclaredPresetWarning)
        warn_if_preset_undeclared(policy, preset)
    for w in caught:
        print(f"orbit-raising evaluate: warning: {w.message}", file=sys.stderr)


def model_help() -> str:
    """The ``--model`` help: what each registered loader accepts
    (:func:`~training.evaluation.loaders.registered_loaders`) and the baselines."""
    from training.evaluation.loaders import registered_loaders

    accepted = "; ".join(loader.describe() for loader in registered_loaders())
    return f"{accepted}; or a baseline: {', '.join(BASELINES)}".replace("%", "%%")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, help=model_help())
    parser.add_argument("--scenarios", default=None,
                        help="paper (the paper case, repeated --episodes times) or random "
                             "(--episodes held-out scenarios of --preset, split 'test'); default "
                             "paper, or random when --preset is given")
    parser.add_argument("--preset", default=None, metavar="NAME",
                        help=f"sampler preset of the held-out scenarios: {', '.join(PRESET_NAMES)} "
                             "(default paper; implies --scenarios random)")
    parser.add_argument("--episodes", type=int, default=1, help="episodes (see --scenarios); default 1")
    parser.add_argument("--batch-episodes", type=int, default=1, metavar="N",
                        help="episodes flown at once by a model that predicts batches (one forward pass "
                             "a step for all of them), >= 1; default 1")
    parser.add_argument("--seed", type=int, default=0, help="base seed of the scenarios and episode resets")
    parser.add_argument("--json", required=True, metavar="FILE", help="write the evaluation JSON here")
    parser.add_argument("--markdown", metavar="FILE", help="also write the markdown report here")
    parser.add_argument("--plots", metavar="DIR", help="write thrust / element plots (PNG) here")
    parser.add_argument("--plot-episodes", metavar="LIST", help="comma-separated episodes to plot (default 0)")
    parser.add_argument("--perturbation", default="none", help=f"one of {', '.join(PERTURBATIONS)}; default none")
    parser.add_argument("--compare", action="store_true",
                        help="also score ddp-open-loop and ddp-closed-loop on the same episodes")
    parser.add_argument("--cache", default=DEFAULT_CACHE, metavar="DIR",
                        help=f"DDP reference cache (default {DEFAULT_CACHE})")
    parser.add_argument("--quiet", action="store_true", help="print only the summary")


def register_cli(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Adds ``evaluate`` to the ``orbit-raising`` subcommands (handler: ``args.handler``)."""
    parser = subparsers.add_parser("evaluate", help="score a trained agent or a baseline against the DDP optimum",
                                   description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    parser.set_defaults(handler=_cli)
    return parser
