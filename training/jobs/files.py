"""Files written by the long jobs: atomic writes (a reader sees the old file or the new one,
never half of one) and advisory folder locks (two writers to one folder are detected)."""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import secrets
from typing import Any, Iterator


def check_output_dir(path: str | os.PathLike, what: str) -> pathlib.Path:
    """``path`` as a directory a job can write into, created now if missing.

    Raises:
        ValueError: ``path`` (or a folder above it) is a file, or it cannot be created or
            written (one line naming the path and ``what`` it is for).
    """
    path = pathlib.Path(path)
    for part in (path, *path.parents):
        if part.exists() and not part.is_dir():
            raise ValueError(f"{what} {str(path)!r}: {str(part)!r} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{what} {str(path)!r}: cannot create the folder ({exc.strerror})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ValueError(f"{what} {str(path)!r}: the folder is not writable")
    return path


def check_output_file(path: str | os.PathLike, what: str) -> pathlib.Path:
    """``path`` as a file a job can write at its end: not a folder, its folder created now
    and writable (so that a long job does not find out after its work).

    Raises:
        ValueError: as :func:`check_output_dir`, or ``path`` is a folder.
    """
    path = pathlib.Path(path)
    if path.is_dir():
        raise ValueError(f"{what} {str(path)!r} is a folder; give a file name")
    check_output_dir(path.parent, what)
    return path


def temp_name(path: pathlib.Path, suffix: str) -> pathlib.Path:
    """A fresh hidden name next to ``path`` (same file system, so ``os.replace`` is atomic).
    Created with ``open(..., "x")`` rather than ``mkstemp`` so the umask sets the mode."""
    return path.parent / f".{path.stem}.{os.getpid()}.{secrets.token_hex(4)}{suffix}"


def write_json_atomic(path: pathlib.Path, obj: Any) -> None:
    """Writes ``obj`` as JSON to ``path`` so a reader sees the old file or the new one, never half."""
    text = json.dumps(obj, indent=1, allow_nan=False) + "\n"
    tmp = temp_name(path, ".tmp")
    try:
        with open(tmp, "x") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def waiting_lock(lock_file: pathlib.Path) -> Iterator[None]:
    """Holds an advisory exclusive lock on ``lock_file``, waiting for another holder to let go
    (no-op where ``fcntl`` is missing)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(lock_file, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


@contextlib.contextmanager
def exclusive_lock(lock_file: pathlib.Path, busy: str) -> Iterator[None]:
    """Holds an advisory exclusive lock on ``lock_file``, or raises ``ValueError(busy)`` at once
    when another process holds it."""
    import fcntl

    with open(lock_file, "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ValueError(busy) from None
        yield
