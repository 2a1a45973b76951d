"""The ``references``, ``train``, ``evaluate`` and ``models`` subcommands of ``orbit-raising``."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    """Adds the training subcommands (called by :func:`orbit_env.cli.build_parser`)."""
    from . import evaluate, packaged, references, train

    references.register_cli(subparsers)
    train.register_cli(subparsers)
    evaluate.register_cli(subparsers)
    packaged.register_cli(subparsers)
