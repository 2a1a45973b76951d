"""Agent-vs-DDP figures of scored episodes (matplotlib, Agg backend, PNG).

Input: the per-step histories of :func:`training.evaluation.evaluate.evaluate` with
``trajectories=True`` (``t_s (K+1,)`` [s], ``thrust_N (K, 3)`` TNH [N], ``elements (K+1, 6)``
``a_km, e, i_deg, raan_deg, argp_deg, nu_deg``, ``cost_N2s (K+1,)``, and the scenario's DDP
reference under ``"ddp"``). Style follows :mod:`ddp_baseline.plots`.
"""

from __future__ import annotations

import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

THRUST_LABELS = ("u_t (tangential)", "u_n (normal)", "u_h (out of plane)")
ELEMENT_LABELS = ("a [km]", "e [-]", "i [deg]", "RAAN [deg]", "arg. of pericentre [deg]")
COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown")
#: Angle columns of ``elements`` (RAAN, argp): unwrapped so a pass through 0/360 deg is no jump.
_ANGLES = (3, 4)


def _unwrap_deg(values: np.ndarray) -> np.ndarray:
    return np.degrees(np.unwrap(np.radians(values)))


def _series(trajectories: Mapping[str, Mapping[str, Any]]) -> list[tuple[str, Mapping[str, Any], str]]:
    return [(name, tr, COLORS[j % len(COLORS)]) for j, (name, tr) in enumerate(trajectories.items())]


def plot_thrust(trajectories: Mapping[str, Mapping[str, Any]], path: str | pathlib.Path,
                title: str | None = None) -> pathlib.Path:
    """``|u|`` and the TNH components [N] vs time [h]: each policy (solid) and the DDP (dashed black).

    Args:
        trajectories: Policy name -> history of one episode (all of the same episode, so
            the DDP reference of the first is everyone's).
        path: PNG file written.
    """
    path = pathlib.Path(path)
    series = _series(trajectories)
    ddp = series[0][1]["ddp"]
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    t_ddp = np.asarray(ddp["t_s"])[:-1] / 3600.0
    u_ddp = np.asarray(ddp["thrust_N"])
    axes[0].step(t_ddp, np.linalg.norm(u_ddp, axis=1), where="post", color="k", ls="--", lw=0.9,
                 label=f"DDP ({ddp['cost_N2s']:.1f} N$^2$s)")
    for j in range(3):
        axes[j + 1].step(t_ddp, u_ddp[:, j], where="post", color="k", ls="--", lw=0.9, label="DDP")
    for name, tr, color in series:
        t_h = np.asarray(tr["t_s"])[:-1] / 3600.0
        u = np.asarray(tr["thrust_N"])
        axes[0].step(t_h, np.linalg.norm(u, axis=1), where="post", color=color, lw=0.8,
                     label=f"{name} ({tr['cost_N2s'][-1]:.1f} N$^2$s)")
        for j in range(3):
            axes[j + 1].step(t_h, u[:, j], where="post", color=color, lw=0.8, label=name)
    axes[0].set_ylabel("|u| [N]")
    for j, label in enumerate(THRUST_LABELS):
        axes[j + 1].set_ylabel(f"{label} [N]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    axes[-1].set_xlabel("time [h]")
    fig.suptitle(title or "thrust, TNH: policy vs DDP")
    return _save(fig, path)


def _save(fig, path: pathlib.Path) -> pathlib.Path:
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_elements(trajectories: Mapping[str, Mapping[str, Any]], path: str | pathlib.Path,
                  title: str | None = None) -> pathlib.Path:
    """``a, e, i, RAAN, argp`` vs time [h] (policy vs DDP, target dashed red) and the cost so far."""
    path = pathlib.Path(path)
    series = _series(trajectories)
    first = series[0][1]
    ddp, target = first["ddp"], np.asarray(first["target"])
    t_ddp = np.asarray(ddp["t_s"]) / 3600.0
    kep_ddp = np.asarray(ddp["kepler"])
    fig, axes = plt.subplots(3, 2, figsize=(11, 9), sharex=True)
    for j, ax in enumerate(axes.flat[:5]):
        ref = _unwrap_deg(kep_ddp[:, j]) if j in _ANGLES else kep_ddp[:, j]
        ax.plot(t_ddp, ref, color="k", ls="--", lw=0.9, label="DDP")
        for name, tr, color in series:
            values = np.asarray(tr["elements"])[:, j]
            ax.plot(np.asarray(tr["t_s"]) / 3600.0, _unwrap_deg(values) if j in _ANGLES else values,
                    color=color, lw=0.8, label=name)
        goal = target[j]
        if j in _ANGLES:  # draw the target on the branch the DDP curve ends on
            goal += 360.0 * np.round((ref[-1] - goal) / 360.0)
        ax.axhline(goal, color="tab:red", ls=":", lw=0.8, label="target")
        ax.set_ylabel(ELEMENT_LABELS[j])
        ax.grid(alpha=0.3)
    cost_ax = axes.flat[5]
    u_ddp = np.asarray(ddp["thrust_N"])
    dt = np.diff(np.asarray(ddp["t_s"]))
    cost_ax.plot(t_ddp, np.concatenate([[0.0], np.cumsum(np.sum(u_ddp**2, axis=1) * dt)]),
                 color="k", ls="--", lw=0.9, label="DDP")
    for name, tr, color in series:
        cost_ax.plot(np.asarray(tr["t_s"]) / 3600.0, tr["cost_N2s"], color=color, lw=0.8, label=name)
    cost_ax.set_ylabel("cost so far [N$^2$ s]")
    cost_ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [h]")
    fig.suptitle(title or "osculating elements: policy vs DDP")
    return _save(fig, path)


def episode_plots(evaluation: Mapping[str, Any], out_dir: str | pathlib.Path,
                  episodes: Sequence[int] | None = None) -> list[pathlib.Path]:
    """Thrust and element figures of the chosen episodes (default: episode 0).

    With a comparison (``comparison_trajectories``) every compared policy is drawn in the
    same figure. Files: ``episode<j>_thrust.png``, ``episode<j>_elements.png``.

    Raises:
        ValueError: the evaluation has no per-step histories (``trajectories=False``) or an
            episode index is out of range.
    """
    per_policy = evaluation.get("comparison_trajectories")
    if not per_policy:
        if "trajectories" not in evaluation:
            raise ValueError("the evaluation has no per-step histories: run evaluate(..., trajectories=True)")
        per_policy = {evaluation["policy"]: evaluation["trajectories"]}
    n = len(next(iter(per_policy.values())))
    chosen = [0] if episodes is None else list(episodes)
    bad = [j for j in chosen if not 0 <= j < n]
    if bad:
        raise ValueError(f"episodes must be in [0, {n}), got {bad}")
    out = pathlib.Path(out_dir)
    paths = []
    for j in chosen:
        trs = {name: histories[j] for name, histories in per_policy.items()}
        tag = f"episode {j} (scenario {trs[evaluation['policy']]['scenario']}, seed {trs[evaluation['policy']]['seed']})"
        paths.append(plot_thrust(trs, out / f"episode{j}_thrust.png", title=f"thrust, TNH: {tag}"))
        paths.append(plot_elements(trs, out / f"episode{j}_elements.png", title=f"elements: {tag}"))
    return paths
