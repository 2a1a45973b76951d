"""DDPResult.load refuses every broken or foreign file with one error type, naming the file."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

from ddp_baseline import DDPResult, ResultFileError, solve
from orbit_env import Scenario


@pytest.fixture(scope="module")
def saved(tmp_path_factory) -> pathlib.Path:
    result = solve(Scenario.paper(n_stages=40, tof_s=86_400.0), max_iterations=20)
    return result.save(tmp_path_factory.mktemp("result") / "good.npz")


def _contents(path: pathlib.Path) -> tuple[dict, dict]:
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    return json.loads(str(arrays.pop("meta"))), arrays


def _write(path: pathlib.Path, meta: dict, arrays: dict) -> pathlib.Path:
    np.savez(path, meta=np.array(json.dumps(meta)), **arrays)
    return path


def _refused(path: pathlib.Path, *fragments: str) -> str:
    with pytest.raises(ResultFileError) as info:
        DDPResult.load(path)
    message = str(info.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_a_good_file_loads_and_the_error_is_a_value_error(saved):
    result = DDPResult.load(saved)
    assert result.thrust_N.shape == (40, 3)
    assert issubclass(ResultFileError, ValueError)


def test_truncated_and_foreign_files(saved, tmp_path):
    data = saved.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) // 2])
    _refused(cut, "not a readable .npz")
    text = tmp_path / "text.npz"
    text.write_text("hello, I am a text file\n")
    _refused(text, "not a readable .npz")
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    _refused(empty)
    _refused(tmp_path / "missing.npz", "no such file")
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    _refused(other, "no 'meta'")
    single = tmp_path / "single.npy"
    np.save(single, np.zeros(3))
    _refused(single)


@pytest.mark.parametrize("change, fragment", [
    (lambda m: m.update(format="something/99"), "format 'something/99'"),
    (lambda m: m.pop("format"), "format None"),
    (lambda m: m.update(cost_N2s="cheap"), "'cost_N2s'"),
    (lambda m: m.update(converged="yes"), "'converged'"),
    (lambda m: m.update(iterations=2.5), "'iterations'"),
    (lambda m: m.update(elements="cartesian"), "'elements'"),
    (lambda m: m.update(constrained=[0, 7]), "'constrained'"),
    (lambda m: m.pop("status"), "'status' is missing"),
    (lambda m: m["scenario"].update(n_stages=10), "shape"),
    (lambda m: m["scenario"].pop("tof_s"), "missing key(s) ['tof_s']"),
    (lambda m: m["options"].update(max_iterations="many"), "'options'"),
    (lambda m: m["history"].append("a record"), "history["),
    (lambda m: m.update(certificate={"kind": "hunch"}), "certificate"),
    (lambda m: m.update(certificate={**dict.fromkeys(("bound_N", "relaxed_peak_N", "relaxed_rms_N", "relaxed_cost_N2s",
                                                      "violation", "measure", "solved_down_to_N")),
                                     "kind": "hunch"}), "certificate.kind"),
    (lambda m: m.update(attempts=[{"phase": "slow"}]), "attempts"),
    (lambda m: m.update(attempts="none"), "attempts"),
    (lambda m: m.pop("attempts"), "attempts"),
])
def test_bad_metadata(saved, tmp_path, change, fragment):
    meta, arrays = _contents(saved)
    change(meta)
    _refused(_write(tmp_path / "bad.npz", meta, arrays), fragment)


def _nan(a):
    a["thrust_N"][:] = np.nan


def _over(a):
    a["thrust_N"][3] = [101.5, 0.0, 0.0]


@pytest.mark.parametrize("change, fragment", [
    (_nan, "not finite"),
    (_over, "u_max_N"),
    (lambda a: a.update(thrust_N=np.zeros((5, 3))), "shape (5, 3)"),
    (lambda a: a.update(states=a["states"][:-1]), "'states'"),
    (lambda a: a.pop("kepler"), "missing array(s) ['kepler']"),
    (lambda a: a.update(extra=np.zeros(2)), "unknown array(s) ['extra']"),
    (lambda a: a.update(t_s=np.array(["x"] * len(a["t_s"]))), "floats"),
    (lambda a: a["mass_kg"].__setitem__(-1, -0.5), "mass_kg"),
])
def test_bad_arrays(saved, tmp_path, change, fragment):
    meta, arrays = _contents(saved)
    change(arrays)
    _refused(_write(tmp_path / "bad.npz", meta, arrays), fragment)


def test_cost_must_be_the_cost_of_the_thrust(saved, tmp_path):
    meta, arrays = _contents(saved)
    arrays["thrust_N"] = arrays["thrust_N"] * 0.5
    _refused(_write(tmp_path / "bad.npz", meta, arrays), "not the cost of thrust_N")


def test_the_certificate_and_attempts_round_trip(tmp_path):
    """An infeasible result keeps its certificate and attempts through a file."""
    result = solve(Scenario.paper(u_max_N=0.05, nominal_thrust_N=(0.05, 0.0, 0.0)))
    assert result.certificate is not None and result.certificate.kind == "energy"
    back = DDPResult.load(result.save(tmp_path / "infeasible.npz"))
    assert back.certificate == result.certificate and back.attempts == result.attempts
    assert back.outcome == result.outcome == "infeasible"


def test_a_converged_result_with_a_certificate_is_refused(saved, tmp_path):
    meta, arrays = _contents(saved)
    meta["certificate"] = {"kind": "energy", "bound_N": 1.0, **dict.fromkeys(
        ("relaxed_peak_N", "relaxed_rms_N", "relaxed_cost_N2s", "violation", "measure", "solved_down_to_N"))}
    assert meta["converged"]
    _refused(_write(tmp_path / "both.npz", meta, arrays), "cannot carry a certificate")


@pytest.mark.parametrize("status, kind", [("converged", None), ("infeasible: the old evidence", "unrecorded"),
                                          ("slow: line_search_failed", None)])
def test_a_version_3_file_is_read_without_its_outcome_data(saved, tmp_path, status, kind):
    """Files of the previous version hold no certificate or attempts: an infeasible one's
    certificate is ``unrecorded`` (its status holds the evidence)."""
    meta, arrays = _contents(saved)
    meta.update(format="ddp_baseline.DDPResult/3", status=status, converged=status == "converged")
    del meta["certificate"], meta["attempts"], meta["checksum"]  # none of them in version 3
    back = DDPResult.load(_write(tmp_path / "v3.npz", meta, arrays))
    assert back.attempts == []
    assert (None if back.certificate is None else back.certificate.kind) == kind
    assert back.outcome == ("converged" if status == "converged" else "infeasible" if kind else "failed")


def test_save_into_a_directory_is_refused_and_writes_nothing(saved, tmp_path):
    result = DDPResult.load(saved)
    folder = tmp_path / "results"
    folder.mkdir()
    with pytest.raises(ValueError, match=r"is a directory; give a file name, for example .*results/result.npz"):
        result.save(folder)
    assert list(tmp_path.iterdir()) == [folder] and not any(folder.iterdir())
    assert result.save(folder / "result").name == "result.npz"  # the suffix is added


@pytest.mark.parametrize("edit", [
    lambda m: m["scenario"].update(epoch_utc="2025-06-01T00:00:00.000000Z"),
    lambda m: m["scenario"]["initial"].update(raan_deg=m["scenario"]["initial"]["raan_deg"] + 1.0),
    lambda m: m.update(iterations=m["iterations"] + 1),
])
def test_edited_metadata_is_refused_by_the_checksum(saved, tmp_path, edit):
    """Metadata edited after saving (a moved epoch, another orbit) passes every field check
    but not the checksum: the trajectory no longer belongs to the scenario."""
    meta, arrays = _contents(saved)
    assert isinstance(meta["checksum"], str)
    edit(meta)
    _refused(_write(tmp_path / "edited.npz", meta, arrays), "checksum does not match")


def test_edited_arrays_are_refused_by_the_checksum(saved, tmp_path):
    meta, arrays = _contents(saved)
    arrays["feedback_beta"] = arrays["feedback_beta"] * 1.5  # no physics check sees this one
    _refused(_write(tmp_path / "edited.npz", meta, arrays), "checksum does not match")


def test_a_file_without_a_checksum_still_loads(saved, tmp_path):
    """Results saved before they carried a checksum."""
    meta, arrays = _contents(saved)
    del meta["checksum"]
    back = DDPResult.load(_write(tmp_path / "old.npz", meta, arrays))
    assert np.array_equal(back.thrust_N, DDPResult.load(saved).thrust_N)
