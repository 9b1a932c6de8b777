"""Writing files whole or not at all: every result, report, figure and checkpoint goes here.

A reader (a figure script, ``prospective-analyze``, a resumed learner, a person with ``cat``)
must never find half a file, even after a crash or a kill in the middle of a write. So each
file is written to a temporary name in the same folder and renamed into place, which POSIX
makes atomic. ``atomic_write`` is that step for any writer; ``write_json``, ``write_text`` and
``write_npz`` use it for the formats the project writes. ``write_npz`` also fixes the zip
timestamps, so the same seed gives a byte-identical ``curves.npz``.

This module imports nothing of the project, so any module (core, cli, bag, nodes) can use it.
"""

from __future__ import annotations

from collections.abc import Callable
import json
import os
from pathlib import Path
import zipfile

import numpy as np

# Zip members carry a modification time; a fixed one makes equal arrays equal bytes.
ZIP_DATE = (1980, 1, 1, 0, 0, 0)

PathLike = str | os.PathLike


def temporary_path(path: PathLike) -> Path:
    """Where ``atomic_write`` writes before the rename: hidden, in the same folder (a rename
    across file systems is not atomic), named by process, ending in the final suffix (writers
    such as ``np.savez`` add their own suffix to a name without it)."""
    path = Path(path)
    return path.with_name(f'.{path.name}.tmp-{os.getpid()}{path.suffix}')


def atomic_write(path: PathLike, writer: Callable[[Path], None], *, durable: bool = False,
                 before_replace: Callable[[], None] | None = None) -> Path:
    """Call ``writer(tmp)`` to write the whole file at a temporary path, then rename it to
    ``path``. If the writer raises, ``path`` is left as it was and the temporary file removed.

    ``durable`` also fsyncs the file before the rename and the folder after it, for files that
    must survive a power cut (checkpoints), not only a crash. ``before_replace`` runs once the
    new file is complete, just before the rename (the checkpoint moves the current file to its
    ``.prev`` there). Returns ``path``.
    """
    path = Path(path)
    tmp = temporary_path(path)
    try:
        writer(tmp)
        if durable:
            _fsync_file(tmp)
        if before_replace is not None:
            before_replace()
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    if durable:
        _fsync_folder(path.parent)
    return path


def write_text(path: PathLike, text: str) -> Path:
    """``text`` to ``path`` in UTF-8, atomically."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding='utf-8'))


def write_json(path: PathLike, data: object, allow_nan: bool = False) -> Path:
    """``data`` as indented JSON, atomically. NaN is refused by default: it is not JSON, and
    a reader in another language would fail on it."""
    return write_text(path, json.dumps(data, indent=1, allow_nan=allow_nan) + '\n')


def write_npz(path: PathLike, arrays: dict[str, np.ndarray]) -> Path:
    """Like ``np.savez_compressed``, atomically and with fixed zip timestamps, so equal arrays
    give equal bytes (numpy stamps each member with the current time)."""
    return atomic_write(path, lambda tmp: _dump_npz(tmp, arrays))


def _dump_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    with zipfile.ZipFile(path, 'w', compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f'{name}.npy', date_time=ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, 'w', force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.ascontiguousarray(arrays[name]),
                                          allow_pickle=False)


def _fsync_file(path: Path) -> None:
    """Flush a file's data to disk (an error is raised: the file may not be there after a power
    cut, and the caller asked that it be)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_folder(folder: Path) -> None:
    """Flush a folder's entries (the rename) to disk; a file system that cannot (some network
    ones) is let be: the rename is still atomic, only not durable."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
