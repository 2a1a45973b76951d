"""The scorer's policy loaders: how each trainer's runs are loaded for scoring.

The scorer knows a trained policy only through this registry, as SB3's ``evaluate_policy``
knows a model only through ``predict``: a trainer registers a :class:`PolicyLoader` (what
its runs look like, how to load one as an :class:`~training.evaluation.evaluate.Agent`), and
:func:`load_policy` asks the loaders in order. The built-in trainers register theirs in the
modules of :data:`BUILTIN_LOADER_MODULES`, imported on first use.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

#: Modules that register the built-in trainers' loaders when imported.
BUILTIN_LOADER_MODULES = ("training.rl.loaders", "training.baselines.loaders")

_LOADERS: list["PolicyLoader"] = []
_BUILTIN_LOADED = False


@dataclass(frozen=True)
class PolicyLoader:
    """How one trainer's runs are loaded.

    Attributes:
        name: The loader's name (unique).
        recognises: ``spec -> bool``: whether a ``--model`` value (a path or a name) is one of
            this trainer's runs. Cheap: it must not import the trainer's heavy dependencies.
        load: ``spec -> Agent``: the run, ready to score (``ValueError`` naming what is wrong).
        describe: ``() -> str``: what the loader accepts, for the error of an unknown spec.
    """

    name: str
    recognises: Callable[[str], bool]
    load: Callable[[str], Any]
    describe: Callable[[], str]


def register_loader(loader: PolicyLoader) -> None:
    """Adds ``loader`` (asked after those registered before it); a second loader of the same
    name replaces the first in its place."""
    if not isinstance(loader, PolicyLoader):
        raise ValueError(f"loader must be a PolicyLoader, got {type(loader).__name__}")
    for i, known in enumerate(_LOADERS):
        if known.name == loader.name:
            _LOADERS[i] = loader
            return
    _LOADERS.append(loader)


def registered_loaders() -> tuple[PolicyLoader, ...]:
    """The loaders in the order they are asked (the built-in ones registered first)."""
    global _BUILTIN_LOADED
    if not _BUILTIN_LOADED:
        _BUILTIN_LOADED = True
        for module in BUILTIN_LOADER_MODULES:
            importlib.import_module(module)
    return tuple(_LOADERS)


def load_policy(spec: str, baselines: tuple[str, ...] = ()) -> Any:
    """The run that ``spec`` names, loaded by the first loader that recognises it.

    Raises:
        ValueError: no loader recognises ``spec`` (the message says what each accepts, and
            the ``baselines`` names).
    """
    loaders = registered_loaders()
    for loader in loaders:
        if loader.recognises(spec):
            return loader.load(spec)
    accepted = ", ".join(loader.describe() for loader in loaders)
    also = f", or one of {baselines}" if baselines else ""
    raise ValueError(f"model must be {accepted}{also}, got {spec!r}")
