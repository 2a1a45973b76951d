"""Files written by the long jobs: atomic writes (a reader sees the old file or the new one,
never half of one) and advisory folder locks (two writers to one folder are detected)."""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import secrets
from typing import Any, Callable, Iterable, Iterator, Mapping


def check_output_dir(path: str | os.PathLike, what: str) -> pathlib.Path:
    """``path`` as a directory a job can write into, created now if missing; a file is
    really created in it and removed again (``os.access`` says yes to root on any folder).

    Raises:
        ValueError: ``path`` (or a folder above it) is a file, or it cannot be created or
            written (one line naming the path and ``what`` it is for).
    """
    path = pathlib.Path(path)
    for part in (path, *path.parents):
        if _is_file(part):
            raise ValueError(f"{what} {str(path)!r}: {str(part)!r} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = temp_name(path / "write-probe", ".probe")
        with open(probe, "x"):
            pass
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"{what} {str(path)!r}: the folder cannot be created or written "
                         f"({exc.strerror or exc})") from None
    return path


def check_output_file(path: str | os.PathLike, what: str) -> pathlib.Path:
    """``path`` as a file a job can write at its end, so that a long job does not find out
    after its work: not a folder, its folder created now and writable, and the file itself
    opened for appending now (an existing file is left as it was; one created by the check is
    removed again).

    Raises:
        ValueError: as :func:`check_output_dir`, or ``path`` is a folder or cannot be opened
            for writing.
    """
    path = pathlib.Path(path)
    if _is_dir(path):
        raise ValueError(f"{what} {str(path)!r} is a folder; give a file name")
    check_output_dir(path.parent, what)
    existed = os.path.lexists(path)
    try:
        with open(path, "a"):
            pass
    except OSError as exc:
        raise ValueError(f"{what} {str(path)!r}: the file cannot be written ({exc.strerror or exc})") from None
    if not existed:
        with contextlib.suppress(OSError):
            os.unlink(path)
    return path


def check_distinct_outputs(outputs: Mapping[str, str | os.PathLike | None]) -> None:
    """Refuses two outputs of one command that name the same path (compared resolved, so
    ``out.json`` and ``./dir/../out.json`` are the same): one would overwrite the other.

    Args:
        outputs: Option name (``"--json"``) -> the path it was given (``None``: not given).

    Raises:
        ValueError: two options name one path (both named).
    """
    seen: dict[pathlib.Path, str] = {}
    for option, path in outputs.items():
        if path is None:
            continue
        resolved = pathlib.Path(path).expanduser().resolve()
        if resolved in seen:
            raise ValueError(f"{seen[resolved]} and {option} both name {str(path)!r}; give each output "
                             "its own path")
        seen[resolved] = option


def check_own_folder(path: str | os.PathLike, what: str, kind: str,
                     is_own: Callable[[pathlib.Path], bool], ignore: Iterable[str] = ()) -> pathlib.Path:
    """Refuses to write into a folder of another program or command: ``path`` must be
    missing, empty (but for the names in ``ignore``: the job's own lock files, folders it
    makes first), or a folder of ``kind`` (``is_own(path)``: it holds the job's marker).

    Raises:
        ValueError: ``path`` holds other files and is not ``kind`` (the path, some of the
            files and what to do, in one line).
    """
    path = pathlib.Path(path)
    if not _is_dir(path) or is_own(path):
        return path
    ignore = set(ignore)
    try:
        names = sorted(p.name for p in path.iterdir() if p.name not in ignore or _non_empty_dir(p))
    except OSError:
        return path  # unreadable: check_output_dir says what is wrong with it
    if names:
        shown = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
        raise ValueError(f"{what} {str(path)!r} is not {kind} and is not empty (it holds {shown}); "
                         "give a new or empty folder")
    return path


def _is_file(path: pathlib.Path) -> bool:
    """Whether ``path`` exists and is not a folder (``False`` where it cannot be looked at)."""
    try:
        return path.exists() and not path.is_dir()
    except OSError:
        return False


def _is_dir(path: pathlib.Path) -> bool:
    try:
        return path.is_dir()
    except OSError:
        return False


def _non_empty_dir(path: pathlib.Path) -> bool:
    try:
        return path.is_dir() and any(path.iterdir())
    except OSError:
        return True


def temp_name(path: pathlib.Path, suffix: str) -> pathlib.Path:
    """A fresh hidden name next to ``path`` (same file system, so ``os.replace`` is atomic).
    Created with ``open(..., "x")`` rather than ``mkstemp`` so the umask sets the mode."""
    return path.parent / f".{path.stem}.{os.getpid()}.{secrets.token_hex(4)}{suffix}"


def write_json_atomic(path: pathlib.Path, obj: Any, indent: int = 1) -> None:
    """Writes ``obj`` as strict JSON (``indent``) to ``path`` so a reader sees the old file or
    the new one, never half."""
    text = json.dumps(obj, indent=indent, allow_nan=False) + "\n"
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
