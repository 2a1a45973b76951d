"""The ``references``, ``train``, ``evaluate`` and ``models`` subcommands of ``orbit-raising``."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    """Adds the training subcommands (called by :func:`orbit_env.cli.build_parser`).

    The long ones (references, train, evaluate) get an ``interrupted`` default, ``args ->
    str``: the line :func:`orbit_env.cli.main` prints after ``Ctrl-C`` or ``SIGTERM`` (what
    was kept, how to resume).
    """
    from . import evaluate, packaged, references, train

    references.register_cli(subparsers).set_defaults(interrupted=_references_kept)
    train.register_cli(subparsers).set_defaults(interrupted=_train_kept)
    evaluate.register_cli(subparsers).set_defaults(interrupted=_evaluate_kept)
    packaged.register_cli(subparsers)


def _references_kept(args: argparse.Namespace) -> str:
    from .references import default_out

    out = args.out or default_out(args.scenarios, args.split, args.seed)
    return (f"kept: every result finished before the interrupt, in {out}; resume: run the same "
            "command again (finished scenarios are skipped)")


def _train_kept(args: argparse.Namespace) -> str:
    from .train import run_dir_of

    try:
        out = run_dir_of(args)
    except (OSError, ValueError):  # the configuration itself could not be read
        return "nothing was kept; run the command again"
    return (f"kept: the checkpoints in {out / 'checkpoints'} and the model reached, "
            f"{out / 'interrupted.zip'}; resume: orbit-raising train --out {out} --resume")


def _evaluate_kept(args: argparse.Namespace) -> str:
    return (f"kept: the DDP references solved so far, in the cache {args.cache} (no report "
            "written); resume: run the same command again (cached references are reused)")
