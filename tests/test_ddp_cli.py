"""The ``orbit-raising paper`` subcommand (ddp_baseline.cli)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

import ddp_baseline.cli as ddp_cli
from ddp_baseline import DDPResult
from ddp_baseline.cli import register, timed_solve


def _parser():
    parser = argparse.ArgumentParser(prog="orbit-raising")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    return parser


def test_register_adds_paper_with_defaults():
    args = _parser().parse_args(["paper"])
    assert args.command == "paper" and args.out == "outputs/paper" and args.elements == "mee"
    assert callable(args.handler)
    args = _parser().parse_args(["paper", "--out", "x", "--elements", "kepler", "--variant", "global"])
    assert (args.out, args.elements, args.variant) == ("x", "kepler", "global")
    with pytest.raises(SystemExit):
        _parser().parse_args(["paper", "--elements", "cartesian"])


def test_paper_writes_figures_result_and_summary(tmp_path, capsys):
    out = tmp_path / "paper"
    args = _parser().parse_args(["paper", "--out", str(out)])
    assert args.handler(args) == 0
    printed = capsys.readouterr().out
    assert "it   1" in printed and "converged" in printed  # progress display and summary
    # the warm-up solve prints no progress: iteration 1 is displayed once per phase
    assert printed.count("[            slow] it   1 ") == 1
    for name in ("fig4_trajectory.png", "fig5_nominal_control.png", "fig6_optimal_control.png",
                 "fig7_elements.png", "result.npz", "summary.txt", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    res = DDPResult.load(out / "result.npz")
    assert summary["converged"] and summary["cost_N2s"] == res.cost_N2s
    assert summary["constraint_violation"] <= 1e-9
    assert np.isfinite(res.thrust_N).all()
    # compilation is reported apart from the solve, in the JSON and in the text
    assert summary["solve_s"] == summary["wall_s"] == res.wall_s
    assert summary["compile_s"] >= 0.0
    text = (out / "summary.txt").read_text()
    assert f"solve time          : {res.wall_s:.2f} s" in text and text in printed
    assert f"one-off compilation : {summary['compile_s']:.2f} s" in text


class _FakeResult:
    def __init__(self, wall_s):
        self.wall_s = wall_s


@pytest.mark.parametrize(("walls", "compile_s"), [((72.5, 0.5), 72.0), ((0.5, 0.625), 0.0)])
def test_timed_solve_reports_the_second_solve(monkeypatch, walls, compile_s):
    calls, results = [], [_FakeResult(w) for w in walls]

    def fake_solve(scenario, callback=None, **kwargs):
        calls.append((scenario, callback, kwargs))
        return results[len(calls) - 1]

    monkeypatch.setattr(ddp_cli, "solve", fake_solve)
    callback = print
    result, got = timed_solve("scenario", callback=callback, elements="kepler", variant="global")
    assert result is results[1] and got == compile_s
    # the same problem twice; only the reported solve displays its progress
    assert calls == [("scenario", None, {"elements": "kepler", "variant": "global"}),
                     ("scenario", callback, {"elements": "kepler", "variant": "global"})]


def test_orbit_raising_main_knows_paper():
    """The project CLI picks the subcommand up through ddp_baseline.cli.register."""
    from training import cli

    args = cli.build_parser().parse_args(["paper", "--no-plots", "--quiet"])
    assert args.handler.__module__ == "ddp_baseline.cli"
