"""Trained agents and rl-zoo3 hyperparameter files shipped with the package, by name.

A packaged model is a run directory under ``training/models/<name>/`` (installed with the
package: ``pip install .`` puts it in site-packages) holding at least ``config.toml`` and
``model.zip``. Wherever a trained run is expected (``orbit-raising evaluate --model``,
``orbit-raising train --init-from``, :func:`training.rl.train.load_agent`), its name stands for
its directory. An existing path always wins over a name.
"""

from __future__ import annotations

import argparse
import pathlib
import tomllib
from typing import Any

#: Where the packaged models live.
MODELS_DIR = pathlib.Path(__file__).parents[1] / "models"
#: rl-zoo3 hyperparameter files, one per algorithm (``<algo>.yml``, keyed by the env id).
ZOO_DIR = pathlib.Path(__file__).parents[1] / "zoo"
ZOO_ALGOS = ("ppo", "sac")


def zoo_file(algo: str) -> pathlib.Path:
    """The rl-zoo3 hyperparameter file of ``algo`` (``"ppo"`` or ``"sac"``), for ``-conf``."""
    if algo not in ZOO_ALGOS:
        raise ValueError(f"algo must be one of {ZOO_ALGOS}, got {algo!r}")
    return ZOO_DIR / f"{algo}.yml"


def _root(root: pathlib.Path | None) -> pathlib.Path:
    return MODELS_DIR if root is None else pathlib.Path(root)


def model_names(root: pathlib.Path | None = None) -> list[str]:
    """The packaged models' names, sorted (directories of ``root`` with a config and a model)."""
    base = _root(root)
    if not base.is_dir():
        return []
    return sorted(p.name for p in base.iterdir()
                  if (p / "config.toml").is_file() and (p / "model.zip").is_file())


def resolve_model(spec: str | pathlib.Path, root: pathlib.Path | None = None) -> pathlib.Path:
    """The run directory or model zip that ``spec`` names.

    Args:
        spec: An existing path (run directory or model zip; wins over a name), or the name
            of a packaged model (:func:`model_names`).
        root: Directory of the packaged models (default :data:`MODELS_DIR`).

    Raises:
        ValueError: ``spec`` is neither an existing path nor a packaged model's name (the
            message lists the names).
    """
    path = pathlib.Path(spec)
    if path.exists():
        return path
    names = model_names(root)
    if str(spec) in names:
        return _root(root) / str(spec)
    raise ValueError(f"no model file or run directory {str(spec)!r}, and no packaged model of that "
                     f"name; packaged models: {names}")


def description(config_path: pathlib.Path) -> str:
    """The first comment line of a configuration file, or ``""``."""
    for line in config_path.read_text().splitlines():
        if line.startswith("#"):
            return line.lstrip("#").strip()
        if line.strip():
            return ""
    return ""


def describe(name: str, root: pathlib.Path | None = None) -> dict[str, Any]:
    """``name``, ``algo``, ``mode``, ``total_timesteps``, ``description`` and ``path`` of a packaged model."""
    if name not in model_names(root):
        raise ValueError(f"model must be one of the packaged models {model_names(root)}, got {name!r}")
    path = _root(root) / name
    config_path = path / "config.toml"
    with open(config_path, "rb") as fh:
        config = tomllib.load(fh)
    return {"name": name, "algo": config.get("algo"), "mode": config.get("mode"),
            "total_timesteps": config.get("total_timesteps"), "description": description(config_path),
            "path": str(path)}


def _cli(args: argparse.Namespace) -> int:
    rows = [describe(n) for n in model_names()]
    if not rows:
        print(f"no packaged models in {MODELS_DIR}")
        return 0
    width = max(len(r["name"]) for r in rows)
    print(f"{'name':<{width}}  {'algo':<4}  {'mode':<8}  {'steps':>9}  description")
    for r in rows:
        print(f"{r['name']:<{width}}  {r['algo']:<4}  {r['mode']:<8}  {r['total_timesteps']:>9}  "
              f"{r['description']}")
    print(f"(in {MODELS_DIR}; use a name wherever a run directory is expected, e.g. "
          f"orbit-raising evaluate --model {rows[0]['name']})")
    return 0


def register_cli(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Adds ``models`` (list the packaged models) to the ``orbit-raising`` subcommands."""
    parser = subparsers.add_parser("models", help="list the trained agents shipped with the package",
                                   description=__doc__.split("\n\n")[0])
    parser.set_defaults(handler=_cli)
    return parser
