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
