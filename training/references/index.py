"""Validation of a reference set's index entries and of the result files they point at.

An index is data on disk that anything may have touched (an editor, a disk full, a copy
gone wrong, an older version): nothing in it is trusted. :func:`check_entry` says what is
wrong with an entry, if anything; :func:`file_digest` gives the ``size``/``sha256`` pair
recorded for every result file, which must still match for the entry to be *finished*.
"""

from __future__ import annotations

import hashlib
import math
import os
import pathlib
import re
from typing import Any, Callable

from orbit_env.validation import is_real

#: Fields of an index entry (format 2; format 1 had neither ``size`` nor ``sha256``).
ENTRY_FIELDS = ("key", "scenario", "elements", "rendezvous", "ddp_options", "status", "converged",
                "cost_N2s", "iterations", "wall_s", "file", "error", "size", "sha256")
#: Fields an entry may hold besides :data:`ENTRY_FIELDS` (``cost``: a minimum-propellant reference's).
OPTIONAL_FIELDS = ("cost",)
CHECKSUM_FIELDS = ("size", "sha256")
_KEY = re.compile(r"[0-9a-f]{16}")
_SHA256 = re.compile(r"[0-9a-f]{64}")
_CHUNK = 1 << 20


def result_file_name(results_dir: str, key: str) -> str:
    """The only ``file`` an entry may name: ``<results_dir>/<key>.npz`` (no other path)."""
    return f"{results_dir}/{key}.npz"


def file_digest(path: str | os.PathLike) -> tuple[int, str]:
    """``(size in bytes, SHA-256 hex digest)`` of a file."""
    sha = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            sha.update(chunk)
            size += len(chunk)
    return size, sha.hexdigest()


def _optional(check: Callable[[Any], bool]) -> Callable[[Any], bool]:
    return lambda v: v is None or check(v)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _is_finite(v: Any) -> bool:
    return is_real(v) and math.isfinite(v)


_TYPES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "scenario": (lambda v: isinstance(v, dict), "an object"),
    "elements": (lambda v: v in ("mee", "kepler"), "'mee' or 'kepler'"),
    "rendezvous": (lambda v: isinstance(v, bool), "a bool"),
    "ddp_options": (lambda v: isinstance(v, dict), "an object"),
    "status": (lambda v: isinstance(v, str), "a string"),
    "converged": (lambda v: isinstance(v, bool), "a bool"),
    "cost_N2s": (_optional(_is_finite), "a finite number or null"),
    "iterations": (_optional(_is_int), "an integer >= 0 or null"),
    "wall_s": (_optional(_is_finite), "a finite number or null"),
    "error": (_optional(lambda v: isinstance(v, str)), "a string or null"),
    "size": (_optional(_is_int), "an integer >= 0 or null"),
    "sha256": (_optional(lambda v: isinstance(v, str) and bool(_SHA256.fullmatch(v))),
               "64 hex digits or null"),
}


def check_entry(key: Any, entry: Any, results_dir: str, key_of: Callable[[dict], str]) -> str | None:
    """What is wrong with one index entry, or ``None`` if nothing is.

    Args:
        key: The entry's key in the index.
        entry: The entry (any JSON value).
        results_dir: The results folder name (``file`` must be ``<results_dir>/<key>.npz``).
        key_of: Recomputes the key from an entry's ``scenario``, ``elements``,
            ``rendezvous`` and ``ddp_options`` (raising ``ValueError``/``TypeError`` if they
            are invalid); it must give ``key`` back.
    """
    if not isinstance(key, str) or not _KEY.fullmatch(key):
        return f"key {key!r} is not 16 hex digits"
    if not isinstance(entry, dict):
        return f"entry is a {type(entry).__name__}, not an object"
    missing = [f for f in ENTRY_FIELDS if f not in entry]
    extra = sorted(str(f) for f in entry if f not in ENTRY_FIELDS and f not in OPTIONAL_FIELDS)
    if missing or extra:
        return f"missing field(s) {missing}, unknown field(s) {extra}"
    if entry["key"] != key:
        return f"field 'key' is {entry['key']!r}, not its index key"
    for name, (check, what) in _TYPES.items():
        if not check(entry[name]):
            return f"field {name!r} must be {what}, got {entry[name]!r}"
    expected_file = result_file_name(results_dir, key)
    if entry["error"] is None:
        if entry["file"] != expected_file:
            return f"field 'file' must be {expected_file!r} for a result, got {entry['file']!r}"
    elif entry["file"] is not None:
        return f"field 'file' must be null for an error, got {entry['file']!r}"
    try:
        recomputed = key_of(entry)
    except (ValueError, TypeError) as exc:
        return f"invalid scenario or settings: {exc}"
    if recomputed != key:
        return f"the stored scenario and settings have key {recomputed}, not {key}"
    return None


def check_file(root: pathlib.Path, entry: dict) -> str | None:
    """What is wrong with a (valid) entry's result file, or ``None`` if it matches."""
    if entry["error"] is not None:
        return f"recorded error: {entry['error']}"
    if entry["sha256"] is None or entry["size"] is None:
        return "no checksum recorded"
    path = root / entry["file"]
    try:
        size, digest = file_digest(path)
    except FileNotFoundError:
        return f"result file {entry['file']} is missing"
    except OSError as exc:
        return f"result file {entry['file']} is unreadable: {exc}"
    if size != entry["size"]:
        return f"result file {entry['file']} has {size} bytes, the index records {entry['size']}"
    if digest != entry["sha256"]:
        return f"result file {entry['file']} does not match its recorded SHA-256 (corrupt or replaced)"
    return None
