"""The ``orbit-raising`` command line: the application layer on top of the three packages.

It owns the parser and the error and interrupt handling; each package contributes its
subcommands through a ``register(subparsers)`` function, and nothing below this module
knows of it:

* ``simulate`` (:func:`orbit_env.cli.register`);
* ``paper`` (:func:`ddp_baseline.cli.register`);
* ``references``, ``train``, ``evaluate``, ``models`` (:func:`register` here) and
  ``ddp-suite`` (:func:`training.ddp_suite.register`).

The long ones (references, train, evaluate, ddp-suite) set an ``interrupted`` default,
``args -> str``: the line :func:`main` prints after ``Ctrl-C`` or ``SIGTERM`` (what was kept,
how to resume). The subcommands of the lower packages, which cannot use
:mod:`training.jobs.files`, get a ``check_outputs`` default here, ``args -> None``: their
outputs are checked (``ValueError``) before the handler runs.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

import ddp_baseline.cli
import orbit_env.cli

from training import ddp_suite
from training.jobs.interrupt import Terminated, exit_status, sigterm_raises


def build_parser() -> argparse.ArgumentParser:
    """The parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="orbit-raising",
        description="Low-thrust orbit raising: dynamics, Gymnasium environment and DDP optimiser.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    orbit_env.cli.register(sub).set_defaults(check_outputs=_simulate_outputs)
    ddp_baseline.cli.register(sub).set_defaults(check_outputs=_paper_outputs)
    register(sub)
    ddp_suite.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Runs one subcommand (after its ``check_outputs``, where it has one); returns its exit
    status (2: bad input, one line; 130 after ``Ctrl-C``, 143 after ``SIGTERM``, with one
    line saying what was kept and how to resume)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with sigterm_raises():
            if getattr(args, "check_outputs", None) is not None:
                args.check_outputs(args)
            return int(args.handler(args) or 0)
    except ValueError as exc:  # bad user input: say what and exit non-zero, no traceback
        print(f"orbit-raising {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, Terminated) as exc:
        how = "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted (Ctrl-C)"
        hint = getattr(args, "interrupted", None)
        kept = hint(args) if hint is not None else "nothing was kept; run the command again"
        print(f"orbit-raising {args.command}: {how}; {kept}", file=sys.stderr)
        return exit_status(exc)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Adds the training subcommands: ``references``, ``train``, ``evaluate``, ``models``."""
    from training.evaluation import evaluate
    from training.rl import packaged
    from training.references import sets as references
    from training.rl import train

    references.register_cli(subparsers).set_defaults(interrupted=_references_kept)
    train.register_cli(subparsers).set_defaults(interrupted=_train_kept)
    evaluate.register_cli(subparsers).set_defaults(interrupted=_evaluate_kept)
    packaged.register_cli(subparsers)


#: The files ``paper`` writes in its ``--out`` besides the figures.
PAPER_FILES = ("result.npz", "summary.txt", "summary.json")


def _simulate_outputs(args: argparse.Namespace) -> None:
    """``simulate``'s ``--json`` can be written (not a folder; opened now)."""
    from training.jobs.files import check_output_file

    if args.json:
        check_output_file(args.json, "--json")


def _paper_outputs(args: argparse.Namespace) -> None:
    """``paper``'s ``--out`` is a folder it can write (created now), its files not folders."""
    from training.jobs.files import check_output_dir, check_output_file

    out = check_output_dir(args.out, "--out")
    for name in PAPER_FILES:
        check_output_file(out / name, "--out")


def _references_kept(args: argparse.Namespace) -> str:
    from training.references.sets import out_of

    out = out_of(args)
    return (f"kept: every result finished before the interrupt, in {out}; resume: run the same "
            "command again (finished scenarios are skipped)")


def _train_kept(args: argparse.Namespace) -> str:
    from training.rl.train import run_dir_of

    try:
        out = run_dir_of(args)
    except (OSError, ValueError):  # the configuration itself could not be read
        return "nothing was kept; run the command again"
    return (f"kept: the checkpoints in {out / 'checkpoints'} and the model reached, "
            f"{out / 'interrupted.zip'}; resume: orbit-raising train --out {out} --resume")


def _evaluate_kept(args: argparse.Namespace) -> str:
    return (f"kept: the DDP references solved so far, in the cache {args.cache} (no report "
            "written); resume: run the same command again (cached references are reused)")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
