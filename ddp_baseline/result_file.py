"""Reading and validating a saved :class:`ddp_baseline.DDPResult` (``.npz``).

A result file is trusted only after it has been checked: a truncated download, a text
file renamed ``.npz``, another program's archive or a hand-edited result must not load as
a solution. Every such file raises :class:`ResultFileError`, naming the file and what is
wrong; nothing else escapes :func:`read_result_file`.

Checks, in order: the file is a readable NumPy ``.npz`` archive without pickled data; its
``meta`` entry is a JSON object whose ``format`` is :data:`RESULT_FORMAT`; the metadata
fields have their types (``elements`` ``"mee"``/``"kepler"``, ``rendezvous`` and
``converged`` bools, ``half_turned`` a bool when present, ``revolution_costs`` (written
after a revolution search only) ``[k, cost or null]`` pairs naming ``revolutions`` when
present, ``cost_N2s`` a finite real >= 0, ``constrained`` the slow elements
``0..4`` or all ``0..5``, ...); the scenario and the solver options are valid; the arrays
present are exactly the expected ones, of floating type, with the shapes the stored
scenario fixes (``N = n_stages``, ``nc = len(constrained)``) and finite values; the thrust
respects ``u_max_N``, the mass stays positive and ``cost_N2s`` is the thrust's cost; and
the ``checksum`` of the metadata and arrays matches (files written before it existed have
none and are read without it), so a hand-edited scenario (a moved epoch, a removed shadow)
does not pass as the scenario its trajectory was solved for.
"""

from __future__ import annotations

import hashlib
import json
import math
import pathlib
import zipfile
from typing import Any

import numpy as np

from orbit_env.validation import is_real
from orbit_env.propagate import control_cost_N2s
from orbit_env.scenario import Scenario

from .outcome import Attempt, Certificate, CertificateKind, TimeSearch
from .solver import DDPOptions, IterationRecord

#: Version of the file :meth:`DDPResult.save` writes (3: adds the neighbouring-optimal
#: gains and the per-stage value blocks they come from; 4: the certificate and the attempts).
RESULT_FORMAT = "ddp_baseline.DDPResult/4"
#: The previous version, still read: no certificate or attempts were recorded, so an
#: infeasible result's certificate is :attr:`~ddp_baseline.outcome.CertificateKind.UNRECORDED`
#: (its status, which says infeasible, holds the evidence) and its attempts are empty.
RESULT_FORMAT_V3 = "ddp_baseline.DDPResult/3"
SLOW = (0, 1, 2, 3, 4)
ALL = (0, 1, 2, 3, 4, 5)
#: Arrays every result holds; the optional ones may be absent (results without gains).
REQUIRED_ARRAYS = ("thrust_N", "t_s", "kepler", "mass_kg", "states", "multipliers",
                   "target_state", "feedback_beta", "feedback_gamma", "terminal_error")
OPTIONAL_ARRAYS = ("feedback_neighbouring", "value_vxb", "value_vbb")


class ResultFileError(ValueError):
    """A file that is not a valid :class:`ddp_baseline.DDPResult`: unreadable, truncated,
    foreign, of another format version, or with inconsistent or non-physical content. The
    message names the file and what is wrong."""


def _shapes(n: int, nc: int) -> dict[str, tuple[int, ...]]:
    return {"thrust_N": (n, 3), "t_s": (n + 1,), "kepler": (n + 1, 6), "mass_kg": (n + 1,),
            "states": (n + 1, 7), "multipliers": (nc,), "target_state": (6,),
            "feedback_beta": (n, 3, 7), "feedback_gamma": (n, 3, nc), "terminal_error": (6,),
            "feedback_neighbouring": (n, 3, 7), "value_vxb": (n, 7, nc), "value_vbb": (n, nc, nc)}


def content_checksum(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 of a result's metadata (as canonical JSON, without its ``checksum``) and its
    arrays (names, dtypes, shapes and bytes, in name order)."""
    digest = hashlib.sha256()
    body = {k: v for k, v in meta.items() if k != "checksum"}
    digest.update(json.dumps(body, sort_keys=True, allow_nan=True).encode())
    for name in sorted(arrays):
        value = np.ascontiguousarray(arrays[name])
        digest.update(f"|{name}|{value.dtype.str}|{value.shape}|".encode())
        digest.update(value.tobytes())
    return digest.hexdigest()


def _check_checksum(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """Refuses a file whose stored checksum is not that of its content."""
    if "checksum" not in meta:  # written before results carried one
        return
    stored = meta["checksum"]
    if not isinstance(stored, str) or stored != content_checksum(meta, arrays):
        raise ValueError("the checksum does not match the content: the metadata or arrays were edited "
                         "after the result was saved (solve the scenario again)")


def _open(path: pathlib.Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The raw metadata object and arrays of ``path`` (any reading failure: ``ValueError``)."""
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise ValueError("a single .npy array, not a .npz archive")
        with data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise ValueError("no such file") from None
    except (OSError, EOFError, zipfile.BadZipFile, zipfile.LargeZipFile, KeyError,
            NotImplementedError) as exc:
        raise ValueError(f"not a readable .npz archive ({type(exc).__name__}: {exc})") from None
    except ValueError as exc:  # numpy: pickled / malformed arrays, or a text file
        raise ValueError(f"not a readable .npz archive ({exc})") from None
    meta_array = arrays.pop("meta", None)
    if meta_array is None or meta_array.shape != () or meta_array.dtype.kind != "U":
        raise ValueError("no 'meta' entry (a JSON string): not a DDPResult file")
    try:
        meta = json.loads(str(meta_array))
    except json.JSONDecodeError as exc:
        raise ValueError(f"'meta' is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"'meta' must be a JSON object, got {type(meta).__name__}")
    return meta, arrays


#: What a solve can minimise (:attr:`DDPResult.cost`).
COSTS = ("energy", "propellant")


def _field(meta: dict[str, Any], name: str, check, what: str) -> Any:
    if name not in meta:
        raise ValueError(f"metadata field {name!r} is missing")
    value = meta[name]
    if not check(value):
        raise ValueError(f"metadata field {name!r} must be {what}, got {value!r}")
    return value


def _is_int(value: Any, minimum: int = 0) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= minimum


def _finite_real(value: Any, minimum: float = -math.inf) -> bool:
    return is_real(value) and math.isfinite(value) and value >= minimum


def _metadata(meta: dict[str, Any]) -> dict[str, Any]:
    fmt = meta.get("format")
    if fmt not in (RESULT_FORMAT, RESULT_FORMAT_V3):
        raise ValueError(f"format {fmt!r}: this version reads {RESULT_FORMAT!r} and {RESULT_FORMAT_V3!r} only "
                         "(solve the scenario again to write a current file)")
    out: dict[str, Any] = {}
    out["elements"] = _field(meta, "elements", lambda v: v in ("mee", "kepler"), "'mee' or 'kepler'")
    for name in ("rendezvous", "converged"):
        out[name] = _field(meta, name, lambda v: isinstance(v, bool), "a bool")
    if "half_turned" in meta:  # absent from files of results solved in their own frame
        out["half_turned"] = _field(meta, "half_turned", lambda v: isinstance(v, bool), "a bool")
    out["cost_N2s"] = float(_field(meta, "cost_N2s", lambda v: _finite_real(v, 0.0), "a finite number >= 0"))
    out["constraint_violation"] = float(_field(meta, "constraint_violation", lambda v: _finite_real(v, 0.0),
                                               "a finite number >= 0"))
    out["wall_s"] = float(_field(meta, "wall_s", lambda v: _finite_real(v, 0.0), "a finite number >= 0"))
    out["status"] = _field(meta, "status", lambda v: isinstance(v, str), "a string")
    out["iterations"] = _field(meta, "iterations", _is_int, "an integer >= 0")
    out["revolutions"] = _field(meta, "revolutions", lambda v: v is None or _is_int(v, -2**62),
                                "an integer or null")
    if "revolution_costs" in meta:  # absent from files of solves without a revolution search
        out["revolution_costs"] = _revolution_costs(meta["revolution_costs"], out["revolutions"])
    if "cost" in meta:  # absent from files written before the propellant cost existed: energy
        out["cost"] = _field(meta, "cost", lambda v: v in COSTS, f"one of {list(COSTS)}")
        if out["cost"] != "energy":
            for name in ("energy_propellant_kg", "smoothing_N", "propellant_bound_kg"):
                value = _field(meta, name, lambda v: v is None or _finite_real(v, 0.0),
                               "a finite number >= 0 or null")
                out[name] = None if value is None else float(value)
    constrained = _field(meta, "constrained", lambda v: isinstance(v, list) and tuple(v) in (SLOW, ALL),
                         f"{list(SLOW)} or {list(ALL)}")
    out["constrained"] = tuple(constrained)
    history = _field(meta, "history", lambda v: isinstance(v, list), "a list of iteration records")
    out["history"] = [_record(i, r) for i, r in enumerate(history)]
    out["certificate"], out["attempts"] = _outcome(meta, fmt, out)
    for name, build in (("scenario", Scenario.from_dict), ("options", DDPOptions.from_dict)):
        raw = _field(meta, name, lambda v: isinstance(v, dict), "a JSON object")
        try:
            out[name] = build(raw)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"metadata field {name!r} is invalid: {exc}") from None
    if "time_search" in meta:  # absent but from a minimum-time search
        out["time_search"] = _time_search(meta["time_search"], out)
    return out


def _time_search(raw: Any, out: dict[str, Any]) -> TimeSearch:
    """The file's minimum-time bracket, whose feasible end is the stored scenario's time."""
    try:
        search = TimeSearch.from_dict(raw)
    except ValueError as exc:
        raise ValueError(f"metadata field 'time_search' is invalid: {exc}") from None
    if out["converged"] and search.feasible_tof_s != out["scenario"].tof_s:
        raise ValueError(f"metadata field 'time_search' is invalid: its feasible_tof_s {search.feasible_tof_s} "
                         f"is not the scenario's tof_s {out['scenario'].tof_s}")
    return search


def _revolution_costs(raw: Any, revolutions: int | None) -> dict[int, float | None]:
    """``{k: cost_N2s or None}`` from the file's list of ``[k, cost or null]`` pairs."""
    what = ("a list of [revolution count, cost_N2s >= 0 or null] pairs with distinct counts, "
            "the result's revolutions among them")
    ok = isinstance(raw, list) and all(
        isinstance(p, list) and len(p) == 2 and _is_int(p[0], -2**62) and (p[1] is None or _finite_real(p[1], 0.0))
        for p in raw)
    costs = {p[0]: (None if p[1] is None else float(p[1])) for p in raw} if ok else {}
    if not ok or len(costs) != len(raw) or revolutions not in costs:
        raise ValueError(f"metadata field 'revolution_costs' must be {what}, got {raw!r}")
    return costs


def _outcome(meta: dict[str, Any], fmt: str, out: dict[str, Any]) -> tuple[Certificate | None, list[Attempt]]:
    """The certificate and attempts of a file (of a /3 file: see :data:`RESULT_FORMAT_V3`)."""
    if fmt == RESULT_FORMAT_V3:
        legacy = not out["converged"] and out["status"].startswith("infeasible: ")
        return (Certificate(CertificateKind.UNRECORDED, math.nan) if legacy else None), []
    raw = _field(meta, "certificate", lambda v: v is None or isinstance(v, dict), "an object or null")
    listed = _field(meta, "attempts", lambda v: isinstance(v, list), "a list of attempts")
    try:
        certificate = None if raw is None else Certificate.from_dict(raw)
    except ValueError as exc:
        raise ValueError(f"metadata field 'certificate' is invalid: {exc}") from None
    try:
        attempts = [Attempt.from_dict(a) for a in listed]
    except ValueError as exc:
        raise ValueError(f"metadata field 'attempts' is invalid: {exc}") from None
    if certificate is not None and out["converged"]:
        raise ValueError("a converged result cannot carry a certificate of infeasibility")
    return certificate, attempts


def _record(i: int, raw: Any) -> IterationRecord:
    fields = IterationRecord.__dataclass_fields__
    if not isinstance(raw, dict) or set(raw) - set(fields) or set(fields) - set(raw) - {"sweep"}:
        raise ValueError(f"history[{i}] must be an object with the fields {sorted(fields)}, got {raw!r}")
    for name, spec in fields.items():
        value = raw.get(name, "local")
        ok = isinstance(value, str) if spec.type in ("str", str) else (
            _is_int(value) if spec.type in ("int", int) else is_real(value))
        if not ok:
            raise ValueError(f"history[{i}].{name} must be of type {spec.type}, got {value!r}")
    return IterationRecord(**raw)


def _arrays(arrays: dict[str, np.ndarray], scenario: Scenario, nc: int) -> dict[str, np.ndarray]:
    missing = [k for k in REQUIRED_ARRAYS if k not in arrays]
    extra = sorted(set(arrays) - set(REQUIRED_ARRAYS) - set(OPTIONAL_ARRAYS))
    if missing or extra:
        raise ValueError(f"missing array(s) {missing}, unknown array(s) {extra}")
    shapes = _shapes(scenario.n_stages, nc)
    for name, value in arrays.items():
        if value.dtype.kind != "f":
            raise ValueError(f"array {name!r} must hold floats, got dtype {value.dtype}")
        if value.shape != shapes[name]:
            raise ValueError(f"array {name!r} has shape {value.shape}; the stored scenario "
                             f"(n_stages = {scenario.n_stages}, {nc} constraints) needs {shapes[name]}")
        if not np.all(np.isfinite(value)):
            bad = np.argwhere(~np.isfinite(value))[0]
            raise ValueError(f"array {name!r} is not finite at index {tuple(int(j) for j in bad)}")
    return {k: v.astype(float, copy=False) for k, v in arrays.items()}


def _physics(fields: dict[str, Any]) -> None:
    scenario: Scenario = fields["scenario"]
    thrust = fields["thrust_N"]
    if scenario.u_max_N is not None:
        norms = np.linalg.norm(thrust, axis=1)
        k = int(np.argmax(norms))
        if norms[k] > scenario.u_max_N * (1.0 + 1e-9):
            raise ValueError(f"thrust_N: stage {k} has |u| = {norms[k]:.6g} N > u_max_N = "
                             f"{scenario.u_max_N} N")
    if not np.all(fields["mass_kg"] > 0.0):
        k = int(np.argmax(~(fields["mass_kg"] > 0.0)))
        raise ValueError(f"mass_kg: row {k} is {fields['mass_kg'][k]} kg, not > 0")
    cost = control_cost_N2s(thrust, scenario.stage_duration_s)
    if not math.isclose(cost, fields["cost_N2s"], rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError(f"cost_N2s = {fields['cost_N2s']} N^2 s is not the cost of thrust_N "
                         f"({cost} N^2 s)")


def read_result_file(path: str | pathlib.Path) -> dict[str, Any]:
    """The validated fields of a :class:`ddp_baseline.DDPResult` file (its constructor's
    keyword arguments).

    Raises:
        ResultFileError: the file is missing, unreadable or fails a check (module doc).
    """
    path = pathlib.Path(path)
    try:
        meta, raw = _open(path)
        fields = _metadata(meta)
        fields.update(_arrays(raw, fields["scenario"], len(fields["constrained"])))
        _physics(fields)
        _check_checksum(meta, raw)  # last: a broken field is named by its own check
    except ValueError as exc:
        raise ResultFileError(f"{path}: not a valid DDPResult file: {exc}") from None
    return fields
