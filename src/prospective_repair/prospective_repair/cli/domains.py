"""ROS_DOMAIN_IDs reserved machine-wide, so that runs of this project never share a domain.

The ROS tests and the benches (``bench_ros``, ``bench_recording``, ``bench_foxglove``) each
start their own nodes and need a domain no other run uses at the same time; ``run_stack.sh``
takes the same lock files in bash (``flock``). The nodes themselves never use this: it lives
here, beside the benches that do, and the tests import it from here.
"""

from __future__ import annotations

import errno
import fcntl
import os
import random

DOMAIN_LOCK_DIR = '/tmp/prospective_repair_domains'
DOMAIN_RANGE = (10, 100)


def reserve_domain_id(ids: list[int] | None = None) -> tuple[int, int]:
    """A ROS_DOMAIN_ID no other run of this project holds: ``(id, fd)``; the id stays reserved
    while ``fd`` is open (a ``flock`` on ``DOMAIN_LOCK_DIR/<id>.lock``, the same lock the
    launch scripts take). ``ids``: the ones to try, in order (default: ``DOMAIN_RANGE``,
    shuffled)."""
    os.makedirs(DOMAIN_LOCK_DIR, exist_ok=True)
    if ids is None:
        ids = list(range(DOMAIN_RANGE[0], DOMAIN_RANGE[1] + 1))
        random.SystemRandom().shuffle(ids)
    for i in ids:
        fd = os.open(os.path.join(DOMAIN_LOCK_DIR, f'{i}.lock'), os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EAGAIN, errno.EACCES):
                continue
            raise
        return i, fd
    raise RuntimeError(f'no free ROS_DOMAIN_ID among {min(ids)}-{max(ids)} (locks in '
                       f'{DOMAIN_LOCK_DIR})')
