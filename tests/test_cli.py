"""The ``orbit-raising simulate`` command (``training.cli.main``)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from orbit_env import Scenario, propagate
from training.cli import main
from orbit_env.envs import ELEMENT_NAMES

NOMINAL_COST_N2S = 0.6**2 * 86400.0  # 0.6 N for 24 h


def _number_after(label: str, text: str) -> float:
    match = re.search(rf"^{re.escape(label)}\s*([-+0-9.eE]+)", text, flags=re.MULTILINE)
    assert match, f"no line starting with {label!r} in:\n{text}"
    return float(match.group(1))


def test_simulate_prints_final_mass_and_cost(capsys):
    assert main(["simulate"]) == 0
    out = capsys.readouterr().out
    traj = propagate(Scenario.paper())
    assert _number_after("final mass:", out) == pytest.approx(traj.mass_kg[-1], abs=1e-6)
    assert _number_after("cost:", out) == pytest.approx(NOMINAL_COST_N2S, abs=1e-6)
    assert "600 stages" in out and "elements=mee" in out
    # One row per element: initial, final, target, error.
    final = traj.kepler[-1]
    for name, value in zip(ELEMENT_NAMES, final):
        row = re.search(rf"^\s*{name}\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)$", out, flags=re.MULTILINE)
        assert row, name
        assert float(row.group(2)) == pytest.approx(value, abs=1e-6)


@pytest.mark.parametrize("elements", ["mee", "kepler"])
def test_simulate_json(tmp_path, capsys, elements):
    path = tmp_path / "summary.json"
    assert main(["simulate", "--elements", elements, "--json", str(path)]) == 0
    assert str(path) in capsys.readouterr().out
    summary = json.loads(path.read_text())
    assert summary["cost_N2s"] == pytest.approx(NOMINAL_COST_N2S, rel=1e-9)
    assert summary["elements"] == elements
    traj = propagate(Scenario.paper(), elements=elements)
    assert summary["final_mass_kg"] == pytest.approx(traj.mass_kg[-1], rel=1e-14)
    final = np.array([summary["final_kepler"][n] for n in ELEMENT_NAMES])
    np.testing.assert_allclose(final, traj.kepler[-1], rtol=1e-14)
    target = Scenario.paper().target.as_array()
    err = np.array([summary["terminal_error"][n] for n in ELEMENT_NAMES])
    np.testing.assert_allclose(err[:3], final[:3] - target[:3], rtol=1e-12)
    assert np.all(np.abs(err[3:]) <= 180.0)
    assert Scenario.from_dict(summary["scenario"]) == Scenario.paper()


def test_simulate_n_stages(tmp_path, capsys):
    path = tmp_path / "s.json"
    assert main(["simulate", "--n-stages", "100", "--json", str(path)]) == 0
    out = capsys.readouterr().out
    assert "100 stages" in out
    summary = json.loads(path.read_text())
    assert summary["scenario"]["n_stages"] == 100
    assert summary["cost_N2s"] == pytest.approx(NOMINAL_COST_N2S, rel=1e-9)  # same thrust, same tof
    traj = propagate(Scenario.paper(n_stages=100))
    assert summary["final_mass_kg"] == pytest.approx(traj.mass_kg[-1], rel=1e-14)


@pytest.mark.parametrize("value", ["0", "-3"])
def test_invalid_n_stages_is_an_error_naming_the_field(capsys, value):
    assert main(["simulate", "--n-stages", value]) == 2
    captured = capsys.readouterr()
    assert "n_stages" in captured.err and "error" in captured.err
    assert "Traceback" not in captured.err
    assert "final mass" not in captured.out


def test_bad_arguments_exit_with_usage(capsys):
    for argv in (["simulate", "--elements", "cartesian"], ["simulate", "--n-stages", "ten"], []):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
    assert "usage" in capsys.readouterr().err
