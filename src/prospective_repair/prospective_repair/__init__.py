"""Prospective repair of robot behaviour (Ou & Grupen) as a ROS 2 package.

``prospective_repair.core`` is the pure core (numpy, numba, scikit-learn; never rclpy);
``prospective_repair.cli`` holds the command lines; the ROS nodes are thin layers over the core.

Importing the package points numba's cache at a directory of its own for this version of the
source (``numba_cache_dir``), unless ``NUMBA_CACHE_DIR`` is set already.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
import sys


def numba_cache_dir(root: Path, base: Path) -> Path:
    """numba's cache directory for the package source under ``root``: ``base`` /
    ``numba-<hash of every module's path and bytes>``. numba checks a cached function against
    its own file only, so a compiled caller (the batch runner's ``run_plain``, the nodes' lanes)
    kept its old copy of a rule it compiles in from another module (``rules.py``,
    ``executor.py``, the slot numbers of ``repair/plain.py``) after that module changed. With
    one directory per version of the source, a change compiles everything afresh (about 10 s);
    the directories of older versions are left for the user to delete."""
    digest = hashlib.sha1()
    for path in sorted(root.rglob('*.py')):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return base / f'numba-{digest.hexdigest()[:16]}'


def _use_own_numba_cache() -> None:
    if 'NUMBA_CACHE_DIR' in os.environ:
        return
    home = os.environ.get('XDG_CACHE_HOME') or str(Path.home() / '.cache')
    where = numba_cache_dir(Path(__file__).parent, Path(home) / 'prospective_repair')
    try:
        where.mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # not writable: numba's own places (beside the source, or none)
    os.environ['NUMBA_CACHE_DIR'] = str(where)
    if 'numba' in sys.modules:  # imported first: it read its configuration already
        sys.modules['numba'].config.CACHE_DIR = str(where)


_use_own_numba_cache()
