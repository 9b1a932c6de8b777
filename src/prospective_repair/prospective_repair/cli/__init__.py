"""Command-line entry points (console scripts), and what they share."""

from __future__ import annotations

from collections.abc import Callable
import functools
import os
import select
import signal
import sys
from typing import Any

EXIT_STDOUT_CLOSED = 128 + signal.SIGPIPE  # 141, what a program killed by SIGPIPE reports


def stdout_closed() -> bool:
    """Whether the reader of stdout has gone (``prog | head`` after head exited): a pipe whose
    read end is closed polls as an error."""
    try:
        poll = select.poll()
        poll.register(sys.stdout.fileno(), select.POLLOUT)
        return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poll.poll(0))
    except (OSError, ValueError, AttributeError):  # no fd (captured): not a closed pipe
        return False


def quiet_on_closed_stdout(main: Callable[..., int]) -> Callable[..., int]:
    """Wrap a ``main``: when the reader of stdout goes away (``prospective-analyze BAG | head``),
    stop quietly with exit code 141 (128 + SIGPIPE, as a program killed by SIGPIPE) instead of a
    traceback or an error line. Files already written stay (they are written atomically); a
    BrokenPipeError that is not stdout's (a worker's pipe) is raised as before."""

    @functools.wraps(main)
    def wrapper(*args: Any, **kwargs: Any) -> int:
        try:
            code = main(*args, **kwargs)
            sys.stdout.flush()
            return code
        except BrokenPipeError:
            if not stdout_closed():
                raise
            # Python flushes stdout again at exit: point it at /dev/null so that it is quiet.
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
            return EXIT_STDOUT_CLOSED

    return wrapper


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread (``raise_terminated``), so that a program stops as
    Ctrl-C stops it: one ``except KeyboardInterrupt`` serves both."""


def raise_terminated(signum: int, frame: object) -> None:
    """A SIGTERM handler: ignore further stops (``ignore_stops``), raise ``Terminated``."""
    ignore_stops()
    raise Terminated()


def ignore_stops() -> None:
    """Ignore SIGINT and SIGTERM from here on: a second Ctrl-C or kill must not cut short what
    a program does on its way out (a table, a pool's end)."""
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)


def stopped_status(exc: KeyboardInterrupt) -> int:
    """The exit status of a program stopped so: 143 (128 + SIGTERM) for ``Terminated``, 130
    (128 + SIGINT) for Ctrl-C."""
    return 128 + (signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)
