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


def _raise_terminated(signum: int, frame: object) -> None:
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
