"""ASCII grid maps: the cell meaning tables, the loader and its validation.

A map is a text grid, one character a cell (SPEC section 2)::

    #  wall       .  floor      S  start      G  goal
    1..9  doors   a..i  buttons (``a`` toggles door ``1``, ``b`` door ``2``, ...)

Coordinates are ``(x, y)`` with ``x`` the column and ``y`` the row, row 0 at the top. A cell's flat
index is ``y * width + x``; the fast kernels work on flat indices and lookup tables only.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

import numpy as np


class Action(IntEnum):
    """The robot's four moves."""

    UP = 0
    DOWN = 1
    LEFT = 2
    RIGHT = 3


N_ACTIONS = len(Action)
# (dx, dy) per action, indexed by Action.
ACTION_DELTAS = ((0, -1), (0, 1), (-1, 0), (1, 0))

WALL, FLOOR, START, GOAL = '#', '.', 'S', 'G'
DOOR_CHARS = '123456789'
BUTTON_CHARS = 'abcdefghi'
KNOWN_CHARS = WALL + FLOOR + START + GOAL + DOOR_CHARS + BUTTON_CHARS


class MapError(ValueError):
    """A map file is malformed; the message names file:line:column."""


@dataclass(frozen=True)
class GridMap:
    """A validated map and the lookup tables the dynamics index into.

    Doors are numbered 0..n_doors-1 in the order of their digits (door ``1`` is index 0); the
    button of door index k is the letter ``BUTTON_CHARS[k]``. Maps may skip digits (doors 1 and 3
    only): indices stay dense, ``door_labels`` keeps the digits.
    """

    name: str
    rows: tuple[str, ...]
    width: int
    height: int
    start: int
    goal: int
    door_labels: tuple[str, ...]
    door_cells: tuple[int, ...]
    button_cells: tuple[int, ...]
    passable: np.ndarray  # bool[n_cells]: not a wall (doors count as passable here)
    door_of: np.ndarray  # int8[n_cells]: door index at the cell, -1 if none
    button_of: np.ndarray  # int8[n_cells]: door index the cell's button toggles, -1 if none
    move: np.ndarray  # int32[n_cells, 4]: the cell an action leads to, ignoring doors

    @property
    def n_cells(self) -> int:
        return self.width * self.height

    @property
    def n_doors(self) -> int:
        return len(self.door_cells)

    def xy(self, cell: int) -> tuple[int, int]:
        return cell % self.width, cell // self.width

    def cell(self, x: int, y: int) -> int:
        return y * self.width + x

    def render_ascii(self, robot: int | None = None, closed_mask: int | None = None) -> str:
        """The map as text; ``R`` marks the robot; with a mask, open doors are drawn as ``_``."""
        chars = [list(row) for row in self.rows]
        if closed_mask is not None:
            for k, c in enumerate(self.door_cells):
                if not (closed_mask >> k) & 1:
                    x, y = self.xy(c)
                    chars[y][x] = '_'
        if robot is not None:
            x, y = self.xy(robot)
            chars[y][x] = 'R'
        return '\n'.join(''.join(r) for r in chars)


def parse_map(text: str, name: str = '<string>') -> GridMap:
    """Parse and validate map text; raise MapError naming name:line:column on the first problem.

    Lines end at ``\n`` (a ``\r`` before it is dropped), so line numbers are an editor's: any other
    control character is an unknown character where it stands. Blank lines may follow the map,
    not precede or split it.
    """
    lines = [row[:-1] if row.endswith('\r') else row for row in text.split('\n')]
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise MapError(f'{name}:1:1: empty map')
    width = len(lines[0])
    positions: dict[str, list[tuple[int, int]]] = {}
    for y, row in enumerate(lines):
        if not row:
            raise MapError(f'{name}:{y + 1}:1: blank line inside the map '
                           f'(its rows must follow each other)')
        if len(row) != width:
            raise MapError(
                f'{name}:{y + 1}:{min(len(row), width) + 1}: ragged row: {len(row)} characters, '
                f'the first row has {width}')
        for x, ch in enumerate(row):
            if ch not in KNOWN_CHARS:
                raise MapError(f'{name}:{y + 1}:{x + 1}: unknown character {ch!r} '
                               f'(expected one of {KNOWN_CHARS!r})')
            positions.setdefault(ch, []).append((x, y))

    def where(ch: str, i: int = 0) -> str:
        x, y = positions[ch][i]
        return f'{name}:{y + 1}:{x + 1}'

    for ch, label in ((START, 'start S'), (GOAL, 'goal G')):
        found = positions.get(ch, [])
        if not found:
            raise MapError(f'{name}:1:1: missing {label}')
        if len(found) > 1:
            raise MapError(f'{where(ch, 1)}: repeated {label} (first at {where(ch)})')
    for ch in DOOR_CHARS + BUTTON_CHARS:
        if len(positions.get(ch, [])) > 1:
            kind = 'door' if ch in DOOR_CHARS else 'button'
            raise MapError(f'{where(ch, 1)}: repeated {kind} {ch!r} (first at {where(ch)})')
    for door, button in zip(DOOR_CHARS, BUTTON_CHARS):
        if door in positions and button not in positions:
            raise MapError(f'{where(door)}: door {door!r} has no button {button!r}')
        if button in positions and door not in positions:
            raise MapError(f'{where(button)}: button {button!r} has no door {door!r}')

    height = len(lines)
    n_cells = width * height
    flat = ''.join(lines)
    passable = np.array([ch != WALL for ch in flat], dtype=bool)
    door_labels = tuple(d for d in DOOR_CHARS if d in positions)
    door_of = np.full(n_cells, -1, dtype=np.int8)
    button_of = np.full(n_cells, -1, dtype=np.int8)
    door_cells, button_cells = [], []
    for k, label in enumerate(door_labels):
        dx, dy = positions[label][0]
        bx, by = positions[BUTTON_CHARS[DOOR_CHARS.index(label)]][0]
        door_cells.append(dy * width + dx)
        button_cells.append(by * width + bx)
        door_of[door_cells[-1]] = k
        button_of[button_cells[-1]] = k
    move = np.empty((n_cells, len(Action)), dtype=np.int32)
    for c in range(n_cells):
        x, y = c % width, c // width
        for a, (ddx, ddy) in enumerate(ACTION_DELTAS):
            nx, ny = x + ddx, y + ddy
            inside = 0 <= nx < width and 0 <= ny < height
            move[c, a] = ny * width + nx if inside and passable[ny * width + nx] else c
    sx, sy = positions[START][0]
    gx, gy = positions[GOAL][0]
    gmap = GridMap(name=name, rows=tuple(lines), width=width, height=height,
                   start=sy * width + sx, goal=gy * width + gx, door_labels=door_labels,
                   door_cells=tuple(door_cells), button_cells=tuple(button_cells),
                   passable=passable, door_of=door_of, button_of=button_of, move=move)
    if not _reachable(gmap, gmap.start, gmap.goal):
        raise MapError(f'{where(GOAL)}: goal G is unreachable from start S '
                       f'at {where(START)}, even with every door open')
    return gmap


def load_map(path: str | Path) -> GridMap:
    """Load and validate a map file (UTF-8, a leading byte-order mark allowed)."""
    return parse_map(read_map_text(path), name=str(path))


def read_map_text(path: str | Path) -> str:
    """A map file's text (UTF-8, a leading byte-order mark dropped); MapError names the file,
    and the line and column of a byte that is not UTF-8."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MapError(f'{path}: cannot read map: {exc.strerror or exc}') from None
    data = data.removeprefix(b'\xef\xbb\xbf')
    try:
        text = data.decode('utf-8')
    except UnicodeDecodeError as exc:
        before = data[:exc.start]
        line = before.count(b'\n') + 1
        column = len(before[before.rfind(b'\n') + 1:].decode('utf-8', 'replace')) + 1
        raise MapError(f'{path}:{line}:{column}: not UTF-8 text (byte '
                       f'0x{data[exc.start]:02x})') from None
    return text


def _reachable(gmap: GridMap, src: int, dst: int) -> bool:
    seen = np.zeros(gmap.n_cells, dtype=bool)
    seen[src] = True
    queue = deque([src])
    while queue:
        c = queue.popleft()
        if c == dst:
            return True
        for n in gmap.move[c]:
            if not seen[n]:
                seen[n] = True
                queue.append(int(n))
    return False


def door_mask(door_labels: tuple[str, ...], doors: Iterable[int | str]) -> int:
    """The mask (bit k: door index k) of ``doors``, given by their digits (ints or strings).
    ValueError names an unknown door or one listed twice."""
    mask = 0
    for d in doors:
        label = str(d)
        if isinstance(d, bool) or label not in DOOR_CHARS or label not in door_labels:
            raise ValueError(f'unknown door {d!r} (doors on this map: '
                             f'{", ".join(door_labels) or "none"})')
        k = door_labels.index(label)
        if (mask >> k) & 1:
            raise ValueError(f'door {label} listed twice')
        mask |= 1 << k
    return mask
