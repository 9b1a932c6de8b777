"""Helpers of the sweep tests: a small sweep file, rows without wall times, and the processes
a sweep started (Ray's), found by parentage and ended by their pids."""

from __future__ import annotations

import os
from pathlib import Path
import signal
import time

import yaml

from conftest import DOOR_MAP, SERIES_MAP


def write_sweep(folder: Path, trials: int = 2, methods: tuple[str, ...] = ('prospective',
                                                                           'flat-full'),
                **extra: object) -> Path:
    """Two small maps (one door, two doors in series) and a generated one, the derived
    curriculum, short budgets: a sweep of a few seconds per cell at most."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / 'door.txt').write_text(DOOR_MAP, encoding='utf-8')
    (folder / 'series.txt').write_text(SERIES_MAP, encoding='utf-8')
    doc = {'name': 'small', 'seed': 3, 'trials': trials, 'methods': list(methods),
           'episodes': {m: (400 if m == 'prospective' else 2000) for m in methods},
           'maps': ['door.txt', 'series.txt',
                    {'name': 'gen', 'seed': 5,
                     'generate': {'width': 12, 'height': 8, 'rooms': 3, 'doors': 1}}]}
    doc.update(extra)
    path = folder / 'sweep.yaml'
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding='utf-8')
    return path


def without_wall(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != 'wall_s'} for r in rows]


def descendants(pid: int) -> list[int]:
    """Every living process below ``pid`` (children, their children, ...)."""
    parent: dict[int, int] = {}
    for name in os.listdir('/proc'):
        if name.isdigit():
            try:
                with open(f'/proc/{name}/stat', encoding='utf-8') as fh:
                    parent[int(name)] = int(fh.read().rsplit(')', 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out += kids
        todo += kids
    return out


def cmdline(pid: int) -> str:
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as fh:
            return fh.read().replace(b'\0', b' ').decode(errors='replace').strip()
    except OSError:
        return ''


def alive(pid: int) -> bool:
    try:
        with open(f'/proc/{pid}/stat', encoding='utf-8') as fh:
            return fh.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except (OSError, IndexError):
        return False


def kill_all(pids: list[int]) -> None:
    """End these processes (ours: the sweep's Ray processes) by pid, then wait a little."""
    for p in pids:
        try:
            os.kill(p, signal.SIGKILL)
        except OSError:
            pass
    deadline = time.monotonic() + 5
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
