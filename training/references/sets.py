"""Reference sets: DDP solutions of many scenarios, on disk, generated in parallel.

On-disk format (``"orbit-raising.references/2"``)
--------------------------------------------------

A reference set is a directory::

    <root>/index.json          # the index (below)
    <root>/results/<key>.npz   # one DDPResult.save() file per finished scenario

``index.json`` is a JSON object ``{"format": "orbit-raising.references/2", "entries":
{key: entry}}``. Opening a directory whose index has another ``format`` raises
``ValueError``, except format 1 (the same without ``size`` and ``sha256``): its results are
loaded and validated once, their checksums recorded, and the index is rewritten as format 2
(a result that fails is treated as missing and solved again). ``key = scenario_key(scenario, elements, rendezvous, ddp_options)``: the
first 16 hex digits of the SHA-256 of the canonical JSON (sorted keys, no spaces) of
``{"scenario": Scenario.to_dict(), "elements", "rendezvous", "ddp_options"}``, where
``ddp_options`` is the *complete* :class:`ddp_baseline.DDPOptions` (defaults filled in, as
by ``DDPOptions.to_dict()``; the options of :data:`KEYED_ONLY_IF_SET` only where they differ
from the solver's defaults), so ``{}`` and the explicit defaults are the same reference and
any changed solver option is a different one. The defaults of a reference are the solver's
but for :data:`REFERENCE_OPTIONS`: a reference is solved with the revolution search
(``"revolution_search": 1``, the cheapest of the revolution counts ``k - 1, k, k + 1``)
unless ``ddp_options`` sets it; a set solved before the search existed holds the references
of ``{"revolution_search": 0}``, under their old keys. Each entry holds:

=============== =================================================================
``key``         the entry's key (16 hex digits)
``scenario``    ``Scenario.to_dict()`` (physical units: kg, s, km, deg, N)
``elements``    ``"mee"`` or ``"kepler"``: the solver's state representation
``rendezvous``  bool: whether the fast angle (true anomaly / longitude) was constrained
``ddp_options`` the complete ``DDPOptions.to_dict()`` the key was computed from
``cost``        ``"propellant"`` for a minimum-propellant reference (absent for the
                energy's: the payload of its key has no ``cost`` either, so energy
                references keep their keys)
``status``      the solver's ``DDPResult.status`` (``"converged"``, or the failing
                phase and reason), or ``"error"`` when no result exists
``converged``   bool: ``DDPResult.converged`` (``false`` for errors)
``cost_N2s``    ``sum |u|^2 dt`` [N^2 s] of the result; ``null`` for errors
``iterations``  total DDP iterations; ``null`` for errors
``wall_s``      solve wall time [s]; for errors the time until the exception,
                ``null`` when the worker died
``file``        path of the result relative to ``<root>``: exactly
                ``"results/<key>.npz"``, or ``null`` for errors
``error``       ``null``, the exception text (``"TypeName: message"``), or
                ``"worker died"``
``size``        size of the result file in bytes; ``null`` for errors
``sha256``      SHA-256 hex digest of the result file; ``null`` for errors
=============== =================================================================

Nothing read from disk is trusted. Every entry is validated when the index is read (its
fields and their types, ``file`` naming its own key's result and nothing else, the stored
scenario and settings hashing to the key); an invalid entry is reported (logged, and
listed by :meth:`ReferenceSet.problems`) and ignored, so its scenario is solved again and
the entry rewritten. An entry is *finished* when ``error`` is null and its file exists
*and* has the recorded size and SHA-256; a missing, truncated or replaced file is reported
the same way and solved again by the next run, never counted as done, and readers
(:meth:`ReferenceSet.converged_results`, :meth:`ReferenceSet.lookup`) skip it instead of
failing. Non-converged results are finished (saved and listed with ``converged: false``);
errors are not, so a new run retries them. Entries are listed in a deterministic order: after a run, the scenarios
it was given come last, in the order given (``converged_results`` follows it).

Writes are atomic: a result goes to a temporary file in ``results/`` that is then
``os.replace``\\ d onto ``<key>.npz``; the index likewise (temporary file + ``os.replace``),
rewritten by the parent process after every completed scenario, under an advisory lock
(POSIX ``flock`` of ``<root>/.index.lock``) and merged with what is on disk, so concurrent
writers (several evaluators calling :func:`reference_for`) do not drop each other's
entries. An interrupted run loses at most the solves in flight and never leaves a
half-written file (a result saved just before an interrupt may be left unlisted; it is
overwritten when its scenario is solved again).

Generation (:func:`generate_references`) runs on spawned worker processes by default
(:mod:`training.jobs.parallel`): a script calling it must guard its entry point with ``if
__name__ == "__main__":``, or every worker dies on start (recorded as ``"worker died"``).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import functools
import hashlib
import json
import logging
import math
import os
import pathlib
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ddp_baseline import DDPOptions, DDPResult, ResultFileError
from ddp_baseline.result_file import COSTS, RESULT_FORMAT_V3
from orbit_env.sampler import PRESET_NAMES
from orbit_env.scenario import Scenario

from training.jobs.files import exclusive_lock, temp_name, waiting_lock, write_json_atomic
from training.jobs.parallel import BACKENDS, Outcome, Task, check_backend, check_workers, run_tasks
from training.references.index import CHECKSUM_FIELDS, check_entry, check_file, file_digest, result_file_name

logger = logging.getLogger(__name__)

FORMAT = "orbit-raising.references/2"
#: The previous format (no checksums), still read: see the module docstring.
FORMAT_V1 = "orbit-raising.references/1"
ELEMENT_SETS = ("mee", "kepler")
INDEX_NAME = "index.json"
RESULTS_DIR = "results"
LOCK_NAME = ".index.lock"
#: Held by an ``orbit-raising references`` run for its whole duration: a second run into the same
#: folder is refused at once instead of solving the same scenarios again beside it.
RUN_LOCK_NAME = ".run.lock"

#: ``solve_fn(scenario, elements, rendezvous, **ddp_options) -> DDPResult``.
SolveFn = Callable[..., DDPResult]


# ------------------------------------------------------------------------------------- keys
#: Options of the robust solver that enter a key only when set to a non-default value: at
#: their defaults a converged solve reaches the same optimum as before they existed, so the
#: reference sets solved before keep their keys instead of being solved again.
#: ``revolution_search`` is among them: at 0 (the solver's default, the nearest revolution
#: count only) a key is the one of a set solved before the search existed, so such a set stays
#: valid for ``ddp_options={"revolution_search": 0}``.
KEYED_ONLY_IF_SET = ("gauss_newton_switch_mu", "short_step", "fallback", "certify_infeasible",
                     "gauss_newton_return", "second_order_correction", "penalty_ratio", "penalty_max",
                     "bound_step", "continuation_tol_cost", "converged_mu", "revolution_search",
                     "hessian_step_rad")

#: The options a reference is solved with where ``ddp_options`` does not set them, unlike the
#: solver's defaults: the revolution search over the counts ``k - 1, k, k + 1`` around the
#: nearest one (:attr:`ddp_baseline.DDPOptions.revolution_search`), so that a reference is the
#: cheapest of the three converged transfers (a policy flew one transfer 21 % cheaper than the
#: nearest count's optimum; the count below cost 22 % less). It enters every key, so the sets
#: solved before it are not mistaken for searched ones (they are
#: ``ddp_options={"revolution_search": 0}``).
REFERENCE_OPTIONS: dict[str, Any] = {"revolution_search": 1}


def reference_options(ddp_options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The options a reference of ``ddp_options`` is solved with: :data:`REFERENCE_OPTIONS`,
    then ``ddp_options`` (not validated)."""
    return {**REFERENCE_OPTIONS, **dict(ddp_options or {})}


def canonical_ddp_options(ddp_options: Mapping[str, Any] | None = None, *,
                          reference: bool = True) -> dict[str, Any]:
    """The JSON-stable :class:`DDPOptions` dict of ``ddp_options`` (validated): every option,
    except those of :data:`KEYED_ONLY_IF_SET` left at their solver defaults.

    ``reference`` (default): ``ddp_options`` is a request, the options it leaves unset taking
    the references' :data:`REFERENCE_OPTIONS` (``{}`` gives ``"revolution_search": 1``);
    ``False``: ``ddp_options`` is complete or canonical already (an index entry's), an option
    it leaves out taking the solver's default.

    Raises:
        ValueError: an unknown option or an invalid value.
    """
    given = reference_options(ddp_options) if reference else dict(ddp_options or {})
    unknown = set(given) - set(DDPOptions.__dataclass_fields__)
    if unknown:
        raise ValueError(f"unknown DDP option(s) {sorted(unknown)}; valid: "
                         f"{sorted(DDPOptions.__dataclass_fields__)}")
    options = DDPOptions(**given).to_dict()
    for name, spec in DDPOptions.__dataclass_fields__.items():
        options[name] = _json_scalar(options[name], float_field=isinstance(spec.default, float))
        if name in KEYED_ONLY_IF_SET and options[name] == spec.default:
            del options[name]
    return options


def _json_scalar(value: Any, float_field: bool) -> Any:
    # numpy scalars to Python, and an int given for a float option (tol=0) hashed as 0.0.
    if isinstance(value, (list, tuple)):
        return [_json_scalar(v, float_field) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if float_field and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def _canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _check_request(elements: str, rendezvous: bool) -> None:
    if elements not in ELEMENT_SETS:
        raise ValueError(f"elements must be one of {ELEMENT_SETS}, got {elements!r}")
    if not isinstance(rendezvous, (bool, np.bool_)):
        raise ValueError(f"rendezvous must be a bool, got {rendezvous!r}")


#: The result format a reference key stands for. Version 4 of the file added only the
#: solve's certificate and attempts, which no use of a reference reads, so a /3 file and a /4
#: file of one solve are the same reference and keep one key.
KEYED_RESULT_FORMAT = RESULT_FORMAT_V3


def scenario_key(scenario: Scenario, elements: str = "mee", rendezvous: bool = True,
                 ddp_options: Mapping[str, Any] | None = None, cost: str = "energy") -> str:
    """16 hex digits naming the reference of ``scenario`` solved with these settings (``cost``:
    what the reference minimises, ``"energy"`` or ``"propellant"``)."""
    return _Request.make(scenario, elements, rendezvous, ddp_options, cost=cost).key


@dataclass(frozen=True)
class _Request:
    """One solve to do: its inputs, the options as given (passed to ``solve_fn``) and the
    canonical ones (hashed and recorded)."""

    key: str
    scenario: Scenario
    elements: str
    rendezvous: bool
    options: dict[str, Any]
    canonical_options: dict[str, Any]
    cost: str = "energy"

    @classmethod
    def make(cls, scenario: Scenario, elements: str, rendezvous: bool,
             ddp_options: Mapping[str, Any] | None, reference: bool = True, cost: str = "energy") -> _Request:
        """``reference``: ``ddp_options`` is a request (:func:`canonical_ddp_options`); the
        options passed to ``solve_fn`` are then :func:`reference_options` of it. ``cost``:
        ``"propellant"`` is hashed and passed to ``solve_fn`` (``cost="propellant"``); the
        energy is neither: its payload, and so its key, has no ``cost``."""
        if not isinstance(scenario, Scenario):
            raise ValueError(f"scenario must be an orbit_env.Scenario, got {type(scenario)!r}")
        _check_request(elements, rendezvous)
        if cost not in COSTS:
            raise ValueError(f"cost must be one of {list(COSTS)}, got {cost!r}")
        canonical = canonical_ddp_options(ddp_options, reference=reference)
        # The result format is hashed too: a cache written by an older solver (missing,
        # e.g., the neighbouring-optimal gains) is not mistaken for a current one.
        payload = {"scenario": scenario.to_dict(), "elements": elements,
                   "rendezvous": bool(rendezvous), "ddp_options": canonical,
                   "result_format": KEYED_RESULT_FORMAT}
        options = reference_options(ddp_options) if reference else dict(ddp_options or {})
        if cost != "energy":
            payload["cost"] = cost
            options["cost"] = cost
        key = hashlib.sha256(_canonical_json(payload).encode()).hexdigest()[:16]
        return cls(key, scenario, elements, bool(rendezvous), options, canonical, cost)

    def entry(self, **fields: Any) -> dict[str, Any]:
        """An index entry for this request (``fields``: the outcome's fields)."""
        base = {"key": self.key, "scenario": self.scenario.to_dict(), "elements": self.elements,
                "rendezvous": self.rendezvous, "ddp_options": self.canonical_options,
                "status": "error", "converged": False, "cost_N2s": None, "iterations": None,
                "wall_s": None, "file": None, "error": None, "size": None, "sha256": None}
        if self.cost != "energy":
            base["cost"] = self.cost
        base.update(fields)
        return base


def _finite_or_none(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None  # JSON has no NaN


# ------------------------------------------------------------------------------ file writing
def _save_result_atomic(result: DDPResult, path: pathlib.Path) -> tuple[int, str]:
    """Saves ``result`` at ``path`` atomically; returns the file's ``(size, sha256)``."""
    # DDPResult.save wants a ".npz" name; the ".tmp.npz" suffix marks it as temporary.
    tmp = temp_name(path, ".tmp.npz")
    try:
        result.save(tmp)
        digest = file_digest(tmp)
        os.replace(tmp, path)
        return digest
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _key_of(entry: dict) -> str:
    scenario = Scenario.from_dict(entry["scenario"])
    # the recorded options are canonical: one left out is at the solver's default (an entry
    # written before revolution_search existed was solved without the search)
    return _Request.make(scenario, entry["elements"], entry["rendezvous"], entry["ddp_options"],
                         reference=False, cost=entry.get("cost", "energy")).key


def _read_index(path: pathlib.Path) -> tuple[dict[str, dict], dict[str, str], str]:
    """``(valid entries, {key: problem} of the invalid ones, format)`` of the index at ``path``.

    Raises:
        ValueError: not JSON, another format, or no ``entries`` object.
    """
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from None
    found = data.get("format") if isinstance(data, dict) else None
    if found not in (FORMAT, FORMAT_V1):
        raise ValueError(f"{path} has format {found!r}; this version reads {FORMAT!r} "
                         f"(and {FORMAT_V1!r})")
    entries = data.get("entries")
    if not isinstance(entries, dict):
        raise ValueError(f"{path}: 'entries' must be an object, got {type(entries).__name__}")
    valid: dict[str, dict] = {}
    problems: dict[str, str] = {}
    for key, entry in entries.items():
        if found == FORMAT_V1 and isinstance(entry, dict):
            entry = _upgrade_v1(path.parent, key, entry)
        problem = check_entry(key, entry, RESULTS_DIR, _key_of)
        if problem is None:
            valid[key] = entry
        else:
            problems[str(key)] = f"invalid index entry: {problem}"
    return valid, problems, found


def _upgrade_v1(root: pathlib.Path, key: str, entry: dict) -> dict:
    """A format-1 entry with the checksum of its result file if that file is a valid result
    of the entry's scenario and settings (else without: the scenario is solved again)."""
    entry = {**entry, **{name: None for name in CHECKSUM_FIELDS if name not in entry}}
    if entry.get("error") is not None or entry.get("file") != result_file_name(RESULTS_DIR, key):
        return entry
    try:
        result = DDPResult.load(root / entry["file"])
        if _result_key(result) == key:
            entry["size"], entry["sha256"] = file_digest(root / entry["file"])
    except (ResultFileError, OSError):
        pass
    return entry


def _result_key(result: DDPResult) -> str:
    return _Request.make(result.scenario, result.elements, result.rendezvous,
                         result.options.to_dict(), reference=False, cost=result.cost).key


# ------------------------------------------------------------------------------ ReferenceSet
@dataclass(frozen=True)
class GenerationSummary:
    """What one :func:`generate_references` call did.

    Attributes:
        requested: Distinct scenarios asked for (duplicates counted once).
        skipped: Already finished before the run.
        done: Solved and saved in this run (converged or not).
        converged: Of ``done``, how many converged.
        failed: Recorded as errors in this run (exception or worker died).
        wall_s: Wall time of the run [s].
        index_path: The index file.
        repaired: Of the scenarios solved, how many had a result that was missing, corrupt
            or did not match its index entry (or an invalid entry).
    """

    requested: int
    skipped: int
    done: int
    converged: int
    failed: int
    wall_s: float
    index_path: pathlib.Path
    repaired: int = 0

    def line(self) -> str:
        return (f"references: {self.done} done ({self.converged} converged), {self.skipped} "
                f"skipped, {self.failed} failed, {self.repaired} repaired of {self.requested} "
                f"in {self.wall_s:.1f} s -> {self.index_path}")


class ReferenceSet:
    """A reference-set directory (format in the module docstring).

    Args:
        root: The directory.
        create: Create an empty set (``results/`` and ``index.json``) if there is none;
            ``False`` raises ``FileNotFoundError`` instead.

    Raises:
        ValueError: ``root`` is a file, or the index has another format or is not valid
            JSON (invalid entries and bad result files do not raise: see :meth:`problems`).

    Attributes:
        root: The directory.
        index_path: ``root / "index.json"``.
        last_run: :class:`GenerationSummary` of the last :func:`generate_references` call
            that returned this object, else ``None``.
    """

    FORMAT = FORMAT

    def __init__(self, root: str | os.PathLike, create: bool = True) -> None:
        self.root = pathlib.Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise ValueError(f"reference set {str(self.root)!r} is a file, not a folder")
        self.index_path = self.root / INDEX_NAME
        self.last_run: GenerationSummary | None = None
        self._invalid: dict[str, str] = {}
        self._verified: dict[str, tuple] = {}  # key -> (size, mtime_ns, inode) checked OK
        if self.index_path.exists():
            self.reload()
            if self._invalid:
                logger.warning("%s: %d invalid index entries ignored (solved again on the next run): %s",
                               self.index_path, len(self._invalid), self._invalid)
            if self._read_format != FORMAT and os.access(self.root, os.W_OK):
                self._commit({})  # rewrite a format-1 index once, with its checksums
        elif create:
            (self.root / RESULTS_DIR).mkdir(parents=True, exist_ok=True)
            self._entries = {}
            self._commit({})
        else:
            raise FileNotFoundError(f"no reference set at {self.root} (no {INDEX_NAME})")

    def __repr__(self) -> str:
        return f"ReferenceSet({str(self.root)!r}, {len(self._entries)} entries)"

    # --------------------------------------------------------------------------- reading
    def entries(self) -> dict[str, dict]:
        """A copy of the index entries, ``{key: entry}``, in index order."""
        return copy.deepcopy(self._entries)

    def __contains__(self, key: object) -> bool:
        """Whether ``key`` is finished: a saved result (converged or not) whose file still has
        the recorded size and SHA-256; errors are not."""
        return isinstance(key, str) and key in self._entries and self._file_problem(key) is None

    def _file_problem(self, key: str) -> str | None:
        entry = self._entries[key]
        if entry["error"] is None:
            try:
                st = os.stat(self.root / entry["file"])
                stamp = (st.st_size, st.st_mtime_ns, st.st_ino, entry["sha256"])
            except OSError:
                stamp = None
            if stamp is not None and self._verified.get(key) == stamp:
                return None  # unchanged since it was hashed
        problem = check_file(self.root, entry)
        if problem is None:
            self._verified[key] = stamp
        return problem

    def problems(self) -> dict[str, str]:
        """``{key: what is wrong}`` for every invalid entry and every entry without a
        matching result (missing, corrupt or replaced file, or a recorded error)."""
        out = dict(self._invalid)
        for key in self._entries:
            problem = self._file_problem(key)
            if problem is not None:
                out[key] = problem
        return out

    def __len__(self) -> int:
        return len(self._entries)

    def reload(self) -> None:
        """Re-reads the index (entries written by other processes)."""
        self._entries, self._invalid, self._read_format = _read_index(self.index_path)

    def load(self, key: str) -> DDPResult:
        """The result of a finished entry.

        Raises:
            KeyError: ``key`` is not finished.
            ddp_baseline.ResultFileError: the file matches its checksum but is not a valid
                result of the entry's scenario and settings.
        """
        if key not in self:
            raise KeyError(f"no finished reference {key!r} in {self.root}")
        path = self.root / self._entries[key]["file"]
        result = DDPResult.load(path)
        if _result_key(result) != key:
            raise ResultFileError(f"{path}: holds the result of another scenario or settings "
                                  f"(key {_result_key(result)}, not {key})")
        return result

    def lookup(self, scenario: Scenario, elements: str = "mee", rendezvous: bool = True,
               ddp_options: Mapping[str, Any] | None = None, cost: str = "energy") -> DDPResult | None:
        """The finished result of this scenario and settings, or ``None``."""
        key = scenario_key(scenario, elements, rendezvous, ddp_options, cost)
        if key not in self and self.index_path.exists():
            self.reload()  # another process may have added it since we read the index
        return self._load_or_none(key) if key in self else None

    def _load_or_none(self, key: str) -> DDPResult | None:
        try:
            return self.load(key)
        except ResultFileError as exc:
            logger.warning("reference %s skipped: %s", key, exc)
            return None

    def converged_results(self) -> list[DDPResult]:
        """Every finished, converged result, in index order (bad files are skipped, logged)."""
        results = (self._load_or_none(k) for k, e in self._entries.items() if e["converged"] and k in self)
        return [r for r in results if r is not None]

    # --------------------------------------------------------------------------- writing
    def _commit(self, changes: Mapping[str, dict], order: Sequence[str] | None = None) -> None:
        """Merges ``changes`` into the on-disk index and rewrites it atomically.

        ``order``: keys to move to the end, in this order (the others keep theirs).
        """
        with waiting_lock(self.root / LOCK_NAME):
            entries = _read_index(self.index_path)[0] if self.index_path.exists() else {}
            entries.update(changes)
            if order is not None:
                moved = {k: entries.pop(k) for k in order if k in entries}
                entries.update(moved)
            write_json_atomic(self.index_path, {"format": FORMAT, "entries": entries})
            self._entries = entries
            self._read_format = FORMAT
            self._invalid = {k: v for k, v in self._invalid.items() if k not in entries}

    def _store(self, request: _Request, result: DDPResult) -> dict[str, Any]:
        """Saves ``result`` as ``request``'s reference and records it; returns the entry."""
        if not isinstance(result, DDPResult):
            raise TypeError(f"solve_fn must return a DDPResult, got {type(result).__name__}")
        rel = result_file_name(RESULTS_DIR, request.key)
        (self.root / RESULTS_DIR).mkdir(parents=True, exist_ok=True)
        size, sha256 = _save_result_atomic(result, self.root / rel)
        entry = request.entry(
            status=str(result.status), converged=bool(result.converged),
            cost_N2s=_finite_or_none(result.cost_N2s), iterations=int(result.iterations),
            wall_s=_finite_or_none(result.wall_s), file=rel, size=size, sha256=sha256)
        self._commit({request.key: entry})
        return entry

    def _record(self, request: _Request, outcome: Outcome) -> dict[str, Any]:
        """Records a task's outcome (result or error); returns the entry. Never raises for a
        bad result: storing failures are recorded as errors too."""
        if outcome.error is None:
            try:
                return self._store(request, outcome.value)
            except Exception as exc:
                error = f"could not store the result: {type(exc).__name__}: {exc}"
        else:
            error = outcome.error
        entry = request.entry(error=error, wall_s=_finite_or_none(outcome.wall_s))
        self._commit({request.key: entry})
        return entry


# -------------------------------------------------------------------------------- generation
def _solve_one(solve_fn: SolveFn, scenario: Scenario, elements: str, rendezvous: bool,
               options: dict[str, Any]) -> DDPResult:
    """The worker's task (module level, so it pickles by reference)."""
    return solve_fn(scenario, elements, rendezvous, **options)


def _default_solve() -> SolveFn:
    """:func:`ddp_baseline.solve` in each scenario's own frame (``half_turn=False``): the frame
    the environment observes, which the experts' and the closed-loop policies' state
    deviations are taken in. It is called with the request's options, which hold
    :data:`REFERENCE_OPTIONS` (the revolution search) unless the request sets them."""
    from ddp_baseline import solve

    return functools.partial(solve, half_turn=False)


def _plan(scenarios: Sequence[Scenario], elements: str, rendezvous: bool,
          ddp_options: Mapping[str, Any] | None, cost: str = "energy") -> list[_Request]:
    """One request per distinct key, in the order given."""
    requests: dict[str, _Request] = {}
    for scenario in scenarios:
        request = _Request.make(scenario, elements, rendezvous, ddp_options, cost=cost)
        requests.setdefault(request.key, request)
    return list(requests.values())


def generate_references(scenarios: Sequence[Scenario], root: str | os.PathLike | ReferenceSet, *,
                        elements: str = "mee", rendezvous: bool = True,
                        ddp_options: Mapping[str, Any] | None = None, workers: int | None = None,
                        backend: str = "process", progress: bool = True,
                        solve_fn: SolveFn | None = None,
                        ray_address: str | None = None, cost: str = "energy") -> ReferenceSet:
    """Solves every scenario not yet finished in the set at ``root``, in parallel.

    Args:
        scenarios: The scenarios (duplicates are solved once).
        root: The set's directory (created if needed) or an open :class:`ReferenceSet`.
        elements: ``"mee"`` or ``"kepler"``.
        rendezvous: Constrain the fast angle too.
        ddp_options: :class:`ddp_baseline.DDPOptions` fields (part of the key); those left
            unset take :data:`REFERENCE_OPTIONS` (the revolution search), then the solver's
            defaults.
        workers: Worker processes / Ray CPUs; default ``os.cpu_count()``.
        backend: ``"process"`` (spawned processes), ``"serial"`` (in this process) or
            ``"ray"`` (optional dependency; local instance or ``ray_address``).
        progress: Show a tqdm progress bar.
        solve_fn: ``solve_fn(scenario, elements, rendezvous, **ddp_options) -> DDPResult``, a
            picklable module-level function; default :func:`ddp_baseline.solve` with
            ``half_turn=False`` (each scenario's own frame, the one the environment observes). Workers
            import its module (spawned processes get this process's ``sys.path``; Ray
            workers need it installed or shipped, e.g. ``ray.cloudpickle``'s
            ``register_pickle_by_value``).
        ray_address: Address of an existing Ray cluster (``backend="ray"`` only).
        cost: What the references minimise: ``"energy"`` (the paper's) or ``"propellant"``
            (part of the key; passed to ``solve_fn`` as ``cost="propellant"``).

    Returns:
        The :class:`ReferenceSet`, with :attr:`ReferenceSet.last_run` set.

    Finished entries are skipped, errors retried. Each completed scenario is recorded at
    once (see the module docstring); an exception raised by ``solve_fn`` is recorded as an
    error, a worker that dies twice as ``"worker died"``.

    Raises:
        ValueError: bad arguments (before anything is solved).
        ImportError: ``backend="ray"`` without ray installed.
    """
    check_backend(backend)
    workers = check_workers(workers)
    if ray_address is not None and backend != "ray":
        raise ValueError(f"ray_address is only used by backend 'ray', got backend {backend!r}")
    requests = _plan(scenarios, elements, rendezvous, ddp_options, cost)  # validates first
    refs = root if isinstance(root, ReferenceSet) else ReferenceSet(root)
    todo = {r.key: r for r in requests if r.key not in refs}
    problems = refs.problems()
    repaired = 0
    for key in todo:
        if key in problems and not problems[key].startswith("recorded error"):
            repaired += 1
            logger.warning("reference %s: %s; solving it again", key, problems[key])
    solve_fn = solve_fn or _default_solve()
    tasks = [Task(r.key, (solve_fn, r.scenario, r.elements, r.rendezvous, r.options))
             for r in todo.values()]
    t0 = time.perf_counter()
    done = converged = failed = 0
    bar = _progress_bar(len(tasks), progress)
    try:
        for outcome in run_tasks(_solve_one, tasks, backend=backend, workers=workers,
                                 ray_address=ray_address):
            entry = refs._record(todo[outcome.key], outcome)
            if entry["error"] is None:
                done += 1
                converged += bool(entry["converged"])
            else:
                failed += 1
                logger.warning("reference %s failed: %s", outcome.key, entry["error"])
            bar.update(1)
            bar.set_postfix(failed=failed, refresh=False)
    finally:
        bar.close()
        if tasks:
            refs._commit({}, order=[r.key for r in requests])
    refs.last_run = GenerationSummary(len(requests), len(requests) - len(tasks), done, converged,
                                      failed, time.perf_counter() - t0, refs.index_path, repaired)
    logger.info(refs.last_run.line())
    return refs


def _progress_bar(total: int, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, disable=not enabled or total == 0, desc="DDP references",
                unit="scenario")


def reference_for(scenario: Scenario, cache_root: str | os.PathLike | ReferenceSet,
                  elements: str = "mee", rendezvous: bool = True,
                  ddp_options: Mapping[str, Any] | None = None, *,
                  solve_fn: SolveFn | None = None, cost: str = "energy") -> DDPResult:
    """The cached reference of ``scenario``, or solve it now (in this process) and cache it.

    Args:
        scenario: The scenario.
        cache_root: A reference-set directory (created if needed) or an open set.
        elements, rendezvous, ddp_options: As for :func:`generate_references` (by default
            the revolution search of :data:`REFERENCE_OPTIONS`).
        solve_fn: As for :func:`generate_references` (default :func:`ddp_baseline.solve`).
        cost: As for :func:`generate_references`.

    Returns:
        The :class:`DDPResult` (possibly not converged: check ``.converged``). A solve that
        raises propagates and is not recorded.
    """
    refs = cache_root if isinstance(cache_root, ReferenceSet) else ReferenceSet(cache_root)
    request = _Request.make(scenario, elements, rendezvous, ddp_options, cost=cost)
    cached = refs.lookup(scenario, elements, rendezvous, ddp_options, cost)
    if cached is not None:
        return cached
    result = _solve_one(solve_fn or _default_solve(), scenario, request.elements,
                        request.rendezvous, request.options)
    refs._store(request, result)
    return result


# ----------------------------------------------------------------------------------- the CLI
def register_cli(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Adds ``orbit-raising references`` to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "references",
        help="solve a scenario set by DDP into a reference set (parallel, resumable)",
        description="Solves every scenario of a set by DDP and stores the results in a "
        "reference-set directory (index.json + results/<key>.npz). Finished scenarios are "
        "skipped, so an interrupted run resumes where it stopped; failed ones are retried.",
    )
    p.add_argument("--scenarios", choices=("paper", "random"), default="paper",
                   help="the paper case or random draws of ScenarioSampler (default paper)")
    p.add_argument("--preset", choices=PRESET_NAMES, default="paper",
                   help="ScenarioSampler preset of the random draws (default paper; see "
                   "orbit_env.sampler.SAMPLER_PRESETS)")
    p.add_argument("--n", type=int, default=16,
                   help="number of random draws, >= 1 (default 16; ignored for paper)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws, >= 0 (default 0)")
    p.add_argument("--split", choices=("train", "test"), default="train",
                   help="scenario stream (default train)")
    p.add_argument("--out", default=None,
                   help="reference-set directory (default outputs/references/"
                   "<scenarios>[-<preset>]-<split>-seed<seed>)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes / Ray CPUs, >= 1 (default: CPU count)")
    p.add_argument("--backend", choices=BACKENDS, default="process",
                   help="process (spawned workers), serial (in process) or ray (default process)")
    p.add_argument("--ray-address", default=None,
                   help="address of an existing Ray cluster (backend ray only)")
    p.add_argument("--elements", choices=ELEMENT_SETS, default="mee",
                   help="state representation of the solver (default mee)")
    p.add_argument("--no-rendezvous", action="store_true",
                   help="constrain the slow elements only (true anomaly free)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=run_cli)
    return p


def default_out(scenarios: str, split: str, seed: int, preset: str = "paper") -> pathlib.Path:
    """``outputs/references/<scenarios>-<split>-seed<seed>``, with ``-<preset>`` after
    ``<scenarios>`` for random draws of a preset other than ``"paper"``."""
    name = scenarios if scenarios == "paper" or preset == "paper" else f"{scenarios}-{preset}"
    return pathlib.Path("outputs") / "references" / f"{name}-{split}-seed{seed}"


def out_of(args: argparse.Namespace) -> pathlib.Path:
    """The folder an ``orbit-raising references`` command writes: ``--out``, else
    :func:`default_out` of its scenarios, split, seed and preset."""
    if args.out:
        return pathlib.Path(args.out)
    return default_out(args.scenarios, args.split, args.seed, getattr(args, "preset", "paper"))


def _check_cli(args: argparse.Namespace) -> None:
    for name, low in (("n", 1), ("seed", 0)):
        value = getattr(args, name)
        if value < low:
            raise ValueError(f"--{name} must be an integer >= {low}, got {value}")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be an integer >= 1, got {args.workers}")
    if args.ray_address is not None and args.backend != "ray":
        raise ValueError(f"--ray-address needs --backend ray, got --backend {args.backend}")


def run_cli(args: argparse.Namespace) -> int:
    """Handler of ``orbit-raising references``: 0 if no scenario failed, else 1."""
    from training.references.scenarios import scenario_set

    from training.jobs.files import check_output_dir, check_own_folder

    _check_cli(args)
    preset = getattr(args, "preset", "paper")
    if args.scenarios == "paper" and preset != "paper":
        raise ValueError(f"--preset {preset} draws random scenarios; it needs --scenarios random "
                         "(--scenarios paper is the paper case itself)")
    out = out_of(args)
    check_own_folder(out, "--out", "a reference set", lambda p: (p / INDEX_NAME).exists(),
                     ignore=(RUN_LOCK_NAME, LOCK_NAME, RESULTS_DIR))
    check_output_dir(out, "--out")  # before the draws and the solves
    busy = (f"another 'orbit-raising references' run is generating into {out} (it holds "
            f"{out / RUN_LOCK_NAME}); wait for it to finish, then run again to add what it did not "
            "solve, or use another --out")
    with exclusive_lock(out / RUN_LOCK_NAME, busy):
        scenarios = scenario_set(args.scenarios, args.n, args.seed, args.split, preset,
                                 progress=not args.quiet)
        t0 = time.perf_counter()
        refs = generate_references(
            scenarios, out, elements=args.elements, rendezvous=not args.no_rendezvous,
            workers=args.workers, backend=args.backend, progress=not args.quiet,
            ray_address=args.ray_address)
    print(format_summary(refs, scenarios, args.elements, not args.no_rendezvous,
                         time.perf_counter() - t0))
    return 0 if refs.last_run is None or refs.last_run.failed == 0 else 1


def format_summary(refs: ReferenceSet, scenarios: Sequence[Scenario], elements: str,
                   rendezvous: bool, wall_s: float) -> str:
    """The end-of-run table: the state of ``scenarios`` in ``refs`` and this run's counts."""
    entries = refs.entries()
    keys = list(dict.fromkeys(scenario_key(s, elements, rendezvous) for s in scenarios))
    finished = [k for k in keys if k in refs]
    n_conv = sum(bool(entries[k]["converged"]) for k in finished)
    n_failed = sum(1 for k in keys if k in entries and entries[k]["error"] is not None)
    run = refs.last_run
    rows = [
        ("scenarios", f"{len(keys)}"),
        ("done", f"{len(finished)}" + (f"  ({run.done} this run, {run.skipped} skipped, "
                                        f"{run.repaired} repaired)" if run else "")),
        ("converged", f"{n_conv}"),
        ("not converged", f"{len(finished) - n_conv}"),
        ("failed", f"{n_failed}"),
        ("total time", f"{wall_s:.1f} s"),
        ("index", f"{refs.index_path}"),
    ]
    return "Reference set\n" + "\n".join(f"  {name:<14}: {value}" for name, value in rows)
