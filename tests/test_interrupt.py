"""Ctrl-C and SIGTERM end the long commands with one line (what was kept, how to resume)
and the shell's exit status, 130 or 143; no traceback."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from training.cli import main
from training.jobs.interrupt import EXIT_SIGINT, EXIT_SIGTERM, Terminated
from training.evaluation import evaluate
from training.references import sets as references
from training.rl import train
from training.references.sets import ReferenceSet


def _raiser(exc: BaseException):
    def handler(*args, **kwargs):
        raise exc
    return handler


@pytest.mark.parametrize("exc, status, how", [(KeyboardInterrupt(), EXIT_SIGINT, "Ctrl-C"),
                                              (Terminated("signal 15"), EXIT_SIGTERM, "SIGTERM")])
def test_each_long_command_says_what_was_kept_and_how_to_resume(exc, status, how, monkeypatch, capsys,
                                                                  tmp_path):
    monkeypatch.setattr(references, "generate_references", _raiser(exc))
    monkeypatch.setattr(evaluate, "evaluate", _raiser(exc))
    monkeypatch.setattr(train, "train", _raiser(exc))
    runs = {
        "references": ["references", "--out", str(tmp_path / "refs")],
        "evaluate": ["evaluate", "--model", "nominal", "--json", str(tmp_path / "e.json"),
                     "--cache", str(tmp_path / "cache")],
        "train": ["train", "--config", "ppo_scratch", "--out", str(tmp_path / "run")],
    }
    for name, argv in runs.items():
        assert main(argv) == status, name
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, err
        assert err[0].startswith(f"orbit-raising {name}: ") and how in err[0]
        assert "kept" in err[0] and "resume" in err[0]
    assert main(runs["train"]) == status
    assert f"orbit-raising train --out {tmp_path / 'run'} --resume" in capsys.readouterr().err


def _listed_results(root) -> int:
    """Results the index lists (a saved file is listed a moment later: wait for the index)."""
    try:
        entries = json.loads((root / "index.json").read_text())["entries"]
    except (OSError, ValueError, KeyError):
        return 0
    return sum(e.get("file") is not None for e in entries.values())


def test_sigterm_during_references_keeps_the_finished_results(tmp_path):
    out = tmp_path / "refs"
    proc = subprocess.Popen(
        [sys.executable, "-m", "training.cli", "references", "--scenarios", "random", "--n", "6",
         "--backend", "serial", "--quiet", "--out", str(out)],
        stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 180
        while time.time() < deadline and proc.poll() is None and not _listed_results(out):
            time.sleep(0.2)
        assert proc.poll() is None, "the run ended before it could be interrupted"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == EXIT_SIGTERM
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == (
        f"orbit-raising references: terminated (SIGTERM); kept: every result finished before the "
        f"interrupt, in {out}; resume: run the same command again (finished scenarios are skipped)")
    refs = ReferenceSet(out)
    finished = [k for k in refs.entries() if k in refs]
    assert finished and all(p.startswith("recorded") for p in refs.problems().values())


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_inside_a_held_section_waits_for_its_end(signum):
    """A SIGTERM (under sigterm_raises) or a Ctrl-C received while a file is being written
    (signals_held) is raised when the section ends, not inside it."""
    import os

    from training.jobs.interrupt import signals_held, sigterm_raises

    expected = Terminated if signum == signal.SIGTERM else KeyboardInterrupt
    finished = []
    with pytest.raises(expected):
        with sigterm_raises():
            with signals_held():
                os.kill(os.getpid(), signum)
                finished.append("inside")  # reached: the signal waited
    assert finished == ["inside"]
    # outside a held section the signal is raised at once
    with pytest.raises(Terminated):
        with sigterm_raises():
            os.kill(os.getpid(), signal.SIGTERM)
            finished.append("not reached")
    assert finished == ["inside"]
