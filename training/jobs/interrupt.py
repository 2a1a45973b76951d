"""Clean interruption of long jobs: ``SIGTERM`` unwinds the program like ``Ctrl-C`` does.

Python turns ``SIGINT`` (``Ctrl-C``) into :class:`KeyboardInterrupt`, so ``finally`` blocks
run and a job can save what it reached; the default ``SIGTERM`` (what schedulers and
``kill`` send) ends the process at once. Inside :func:`sigterm_raises` a ``SIGTERM`` raises
:class:`Terminated` instead, which unwinds the same way. The command line maps both to one
line on stderr and the shell's exit codes, :data:`EXIT_SIGINT` and :data:`EXIT_SIGTERM`.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator

#: Exit status after ``Ctrl-C`` (``128 + SIGINT``) and after ``SIGTERM`` (``128 + SIGTERM``).
EXIT_SIGINT = 128 + int(signal.SIGINT)
EXIT_SIGTERM = 128 + int(signal.SIGTERM)


class Terminated(BaseException):
    """Raised by a ``SIGTERM`` received inside :func:`sigterm_raises`.

    A ``BaseException`` like :class:`KeyboardInterrupt`: ``except Exception`` handlers let it
    through, so it stops the job instead of being recorded as a failed task.
    """


#: Signals received inside :func:`signals_held` (numbers), raised when it ends.
_held: list[int] = []
_holding = [0]


def _raise_terminated(signum: int, frame: object) -> None:
    if _holding[0]:
        _held.append(signum)
        return
    raise Terminated(f"terminated by signal {signum}")


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """Within the block, a ``SIGTERM`` (inside :func:`sigterm_raises`) or a ``Ctrl-C`` waits
    for the block's end and is raised there: a file being written (a checkpoint) is finished,
    not left truncated. Main thread only (elsewhere the block changes nothing)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)

    def hold_sigint(signum: int, frame: object) -> None:
        _held.append(signum)

    signal.signal(signal.SIGINT, hold_sigint)
    _holding[0] += 1
    try:
        yield
    finally:
        _holding[0] -= 1
        signal.signal(signal.SIGINT, previous)
        if not _holding[0] and _held:
            signum = _held[0]
            _held.clear()
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise Terminated(f"terminated by signal {signum}")


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """Within the block, ``SIGTERM`` raises :class:`Terminated` (main thread only: signal
    handlers cannot be set elsewhere, and there the block changes nothing)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def exit_status(exc: BaseException) -> int:
    """:data:`EXIT_SIGTERM` for :class:`Terminated`, :data:`EXIT_SIGINT` otherwise."""
    return EXIT_SIGTERM if isinstance(exc, Terminated) else EXIT_SIGINT
