"""The ``cpus`` parameter every node has: pinning all of a process's threads to some CPUs.

gridworld_sim and the learner in lock step are fastest on one shared core (README, *Speed*):
the launch scripts pin them with it.
"""

from __future__ import annotations

import os
import re

from .params import Param
from ..core.config import ConfigError

CPUS_PARAM = Param(
    'cpus', '', "CPUs for every thread of this process: '0', '0,2' or '1-3'; '' = the OS "
    'decides. gridworld_sim and learner in lock step are fastest on one shared core (the '
    'launch scripts do that, see README)', as_text=True)


_CPU_PART = re.compile(r'[0-9]+(-[0-9]+)?')
MAX_CPU = 8191  # the largest CPU number Linux builds allow (CONFIG_NR_CPUS <= 8192)


def parse_cpus(spec: str) -> set[int]:
    """``'0'``, ``'0,2'``, ``'1-3'`` -> a CPU set; ``''`` -> the empty set. ConfigError names
    the bad part."""
    if not spec.strip():
        return set()
    cpus: set[int] = set()
    for part in (p.strip() for p in spec.split(',')):
        if not _CPU_PART.fullmatch(part):
            raise ConfigError(f'parameter cpus: {part!r} in {spec!r} is not a CPU number or a '
                              "range like '1-3'")
        lo, _, hi = part.partition('-')
        first, last = int(lo), int(hi or lo)
        if last < first:
            raise ConfigError(f'parameter cpus: {part!r} in {spec!r} is not a valid range')
        if last > MAX_CPU:
            raise ConfigError(f'parameter cpus: CPU {last} in {spec!r} does not exist (CPU '
                              f'numbers go up to {MAX_CPU} at most)')
        cpus.update(range(first, last + 1))
    return cpus


def pin_threads(spec: str) -> set[int] | None:
    """Pin every thread of this process (rclpy's and the middleware's too, which exist before
    the node reads its parameters) to the CPUs of ``spec``; None when ``spec`` is empty.
    Raises ConfigError when a CPU is not available to this process."""
    cpus = parse_cpus(spec)
    if not cpus:
        return None
    allowed = os.sched_getaffinity(0)
    if not cpus <= allowed:
        raise ConfigError(f'parameter cpus: CPU {min(cpus - allowed)} of {spec!r} is not '
                          f'available to this process (it may use {sorted(allowed)})')
    try:
        threads = [int(t) for t in os.listdir('/proc/self/task')]
    except FileNotFoundError:  # no /proc: this thread and those it starts
        threads = [0]
    for tid in threads:
        try:
            os.sched_setaffinity(tid, cpus)
        except ProcessLookupError:  # the thread ended meanwhile
            pass
        except OSError as exc:  # e.g. a cpuset or seccomp policy forbids it
            raise ConfigError(f'parameter cpus: cannot pin to {spec!r}: {exc}') from None
    return cpus
