"""How the runs of this package's trainers are loaded for scoring (registered with
:mod:`training.evaluation.loaders`): RLlib algorithm checkpoints, then SB3 runs (a run
directory, its ``model.zip``, or a packaged model's name)."""

from __future__ import annotations

import pathlib

from training.evaluation.loaders import PolicyLoader, register_loader
from training.rl.packaged import model_names
from training.rl.rllib import is_checkpoint


def _is_sb3_run(spec: str) -> bool:
    # an existing path wins over a packaged model's name; what is wrong with a path that is
    # not a run is for load_agent to say
    return pathlib.Path(spec).exists() or spec in model_names()


def _load_sb3_run(spec: str):
    from training.rl.train import load_agent  # lazy: pulls in torch / stable-baselines3

    return load_agent(spec)


def _load_rllib_checkpoint(spec: str):
    from training.rl.rllib import load_checkpoint_agent  # lazy: pulls in ray / torch

    return load_checkpoint_agent(spec)


register_loader(PolicyLoader("rllib-checkpoint", is_checkpoint, _load_rllib_checkpoint,
                             lambda: "an RLlib checkpoint"))
register_loader(PolicyLoader("sb3-run", _is_sb3_run, _load_sb3_run,
                             lambda: f"a path to a trained run or model zip, a packaged model {model_names()}"))
