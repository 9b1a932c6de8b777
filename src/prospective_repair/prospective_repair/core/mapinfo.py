"""What a map contains: its all-open path, where its buttons lie, its door lessons and every door
configuration's optimum, with the unsolvable ones named and, where it is simple, explained.

``prospective-worlds check`` prints ``describe``; the world generator (``worldgen``) validates
every candidate with the same functions, so "the generator never writes a map that check would
report" holds by construction. Geometry here ignores doors (every door open) unless told which
cells to block; the oracle (``oracle.optimal_steps``) is the one that knows doors and buttons.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass
from itertools import combinations
import json

import numpy as np

from .curriculum import door_lessons
from .gridmap import BUTTON_CHARS, DOOR_CHARS, GridMap
from .oracle import mask_label, optimal_steps, UNREACHABLE

# Where a button lies relative to the all-open shortest path (see ``button_places``).
ON_PATH, NEXT_TO_PATH, OFF_PATH = 'on-path', 'next-to-path', 'off-path'


def distances(gmap: GridMap, src: int, blocked: Iterable[int] = ()) -> np.ndarray:
    """int64[n_cells]: steps from ``src`` to every cell with every door open and the cells in
    ``blocked`` impassable (-1: unreachable)."""
    dist = [-1] * gmap.n_cells
    for c in blocked:
        dist[c] = -2  # never entered
    dist[src] = 0
    queue = [src]
    move = gmap.move.tolist()
    for c in queue:
        for n in move[c]:
            if dist[n] == -1:
                dist[n] = dist[c] + 1
                queue.append(n)
    out = np.array(dist, dtype=np.int64)
    out[out == -2] = -1
    return out


def path_cells(gmap: GridMap) -> np.ndarray:
    """bool[n_cells]: the cells on some shortest start-goal path with every door open.

    The union of all shortest paths, so "off the path" does not depend on how a tie is broken:
    in an open room that is the whole rectangle between the way in and the way out."""
    from_start = distances(gmap, gmap.start)
    to_goal = distances(gmap, gmap.goal)
    length = from_start[gmap.goal]
    return (from_start >= 0) & (to_goal >= 0) & (from_start + to_goal == length)


def near_cells(gmap: GridMap, cells: np.ndarray) -> np.ndarray:
    """bool[n_cells]: the passable cells one move away from a cell of ``cells``, not in it."""
    near = np.zeros(gmap.n_cells, dtype=bool)
    near[gmap.move[np.flatnonzero(cells)]] = True
    return near & ~cells


def button_places(gmap: GridMap) -> list[str]:
    """Per door index: its button ``on-path``, ``next-to-path`` (one move from a path cell) or
    ``off-path``, the path being ``path_cells``."""
    on = path_cells(gmap)
    near = near_cells(gmap, on)
    return [ON_PATH if on[b] else NEXT_TO_PATH if near[b] else OFF_PATH
            for b in gmap.button_cells]


def behind_own_door(gmap: GridMap) -> list[bool]:
    """Per door index: True if its button can be reached from the start only through the door
    itself (every other door open). Such a door, closed, can never be opened."""
    return [bool(distances(gmap, gmap.start, [d])[b] < 0)
            for d, b in zip(gmap.door_cells, gmap.button_cells)]


def why_unsolvable(gmap: GridMap, mask: int, own: list[bool] | None = None) -> str:
    """A short reason why no sequence of moves reaches the goal from the start with the doors of
    ``mask`` closed, where a simple one exists: press every button that can be reached, open its
    door, repeat; the doors left closed and their buttons are the reason."""
    own = behind_own_door(gmap) if own is None else own
    closed = {k for k in range(gmap.n_doors) if (mask >> k) & 1}
    while True:
        reach = distances(gmap, gmap.start, [gmap.door_cells[k] for k in closed])
        if reach[gmap.goal] >= 0:
            return ('every button on the way can be reached, but pressing them closes doors '
                    'again (a button toggles its door)')
        opened = {k for k in closed if reach[gmap.button_cells[k]] >= 0}
        if not opened:
            break
        closed -= opened
    stuck = sorted(closed)
    # The stuck doors the goal cannot be reached around, if any; else all of them.
    stuck = [k for k in stuck if distances(gmap, gmap.start, [gmap.door_cells[k]])[gmap.goal] < 0
             ] or stuck
    simple = [k for k in stuck if own[k]]
    if simple:
        return '; '.join(f'button {_button(gmap, k)} is reachable only through '
                         f'door {gmap.door_labels[k]}' for k in simple)
    buttons = ', '.join(_button(gmap, k) for k in stuck)
    doors = ', '.join(gmap.door_labels[k] for k in stuck)
    return f'buttons {buttons} lie only behind closed doors {doors}'


def _button(gmap: GridMap, k: int) -> str:
    """The letter of door index k's button."""
    return BUTTON_CHARS[DOOR_CHARS.index(gmap.door_labels[k])]


def configuration_labels(gmap: GridMap) -> list[tuple[int, str]]:
    """Every door configuration as (mask, label), fewest closed doors first, then in digit
    order: the order of ``paper_30x30.optimal.json``."""
    out = []
    for r in range(gmap.n_doors + 1):
        for doors in combinations(range(gmap.n_doors), r):
            mask = sum(1 << k for k in doors)
            out.append((mask, mask_label(gmap, mask)))
    return out


def optimal_json(gmap: GridMap, map_name: str, optimum: np.ndarray | None = None) -> str:
    """The oracle file: the optimal steps of every door configuration (closed at the start;
    -1 where there is no solution), laid out as ``paper_30x30.optimal.json``."""
    opt = optimal_steps(gmap) if optimum is None else optimum
    table = {label: int(opt[mask]) for mask, label in configuration_labels(gmap)}
    return json.dumps({'map': map_name, 'doors_closed_at_start -> optimal_steps': table},
                      indent=1) + '\n'


@dataclass(frozen=True)
class DoorReport:
    door: str  # the door's digit
    cell: tuple[int, int]  # (x, y)
    button: str  # its button's letter
    button_cell: tuple[int, int]
    button_place: str  # on-path, next-to-path or off-path
    button_behind_door: bool  # its button is reachable only through the door itself
    cuts_path: bool  # closed alone, the way to the goal that presses no button is longer
    extra_steps_without_buttons: int | None  # how much longer (None: no such way at all)
    depth: int | None  # door_lessons: 0 on the path, d + 1 nested, None never matters
    context: tuple[str, ...]  # door_lessons: the doors its lesson closes with it
    extra_steps: int | None  # optimal steps its lesson's stage adds to its context's (None:
    #   that stage is unsolvable); may be negative: a button on the way opens the door


@dataclass(frozen=True)
class MapReport:
    map: str
    width: int
    height: int
    start: tuple[int, int]
    goal: tuple[int, int]
    doors: tuple[DoorReport, ...]
    all_open_optimum: int  # buttons working, every door open
    configurations: int
    unsolvable: tuple[tuple[str, str], ...]  # (closed doors, why)
    mean_optimum: float | None  # over the solvable configurations
    max_optimum: int | None

    @property
    def doors_on_path(self) -> int:
        return sum(d.cuts_path for d in self.doors)

    @property
    def depth(self) -> int | None:
        """The deepest lesson (None: no door ever matters)."""
        return max((d.depth for d in self.doors if d.depth is not None), default=None)

    def to_json(self) -> dict:
        out = asdict(self)
        out['doors_on_path'] = self.doors_on_path
        out['depth'] = self.depth
        out['unsolvable'] = [{'closed': c, 'why': w} for c, w in self.unsolvable]
        return out


def describe(gmap: GridMap, optimum: np.ndarray | None = None) -> MapReport:
    """Everything ``prospective-worlds check`` reports about a (loaded, hence valid) map."""
    opt = optimal_steps(gmap) if optimum is None else optimum
    walk = optimal_steps(gmap, buttons_live=False)
    lessons = {lesson.door: lesson for lesson in door_lessons(gmap, opt)}
    own = behind_own_door(gmap)
    places = button_places(gmap)
    doors = []
    for k, label in enumerate(gmap.door_labels):
        closed_alone = int(walk[1 << k])
        lesson = lessons[label]
        cuts = closed_alone < 0 or closed_alone > walk[0]
        ctx = sum(1 << gmap.door_labels.index(c) for c in lesson.context)
        extra = None if opt[ctx | 1 << k] < 0 else int(opt[ctx | 1 << k] - opt[ctx])
        doors.append(DoorReport(
            door=label, cell=gmap.xy(gmap.door_cells[k]),
            button=_button(gmap, k), button_cell=gmap.xy(gmap.button_cells[k]),
            button_place=places[k], button_behind_door=own[k], cuts_path=bool(cuts),
            extra_steps_without_buttons=None if closed_alone < 0 else closed_alone - int(walk[0]),
            depth=lesson.depth, context=lesson.context, extra_steps=extra))
    unsolvable = tuple((label, why_unsolvable(gmap, mask, own))
                       for mask, label in configuration_labels(gmap)
                       if opt[mask] == UNREACHABLE)
    solved = opt[opt != UNREACHABLE]
    return MapReport(
        map=gmap.name, width=gmap.width, height=gmap.height, start=gmap.xy(gmap.start),
        goal=gmap.xy(gmap.goal), doors=tuple(doors), all_open_optimum=int(opt[0]),
        configurations=len(opt), unsolvable=unsolvable,
        mean_optimum=round(float(solved.mean()), 2) if solved.size else None,
        max_optimum=int(solved.max()) if solved.size else None)


def format_report(rep: MapReport, max_listed: int = 32) -> str:
    """The report as text, one fact a line."""
    n = len(rep.doors)
    lines = [f'{rep.map}: {rep.width} x {rep.height}, {n} door{"s" * (n != 1)}, '
             f'start {_xy(rep.start)}, goal {_xy(rep.goal)}']
    for d in rep.doors:
        if not d.cuts_path:
            cut = 'off the path'
        elif d.extra_steps_without_buttons is None:
            cut = 'cuts the path (no way around)'
        else:
            cut = f'cuts the path (+{d.extra_steps_without_buttons} steps around it)'
        if d.depth is None:
            lesson = 'never matters'
        else:
            ctx = f' once {",".join(d.context)} closed' if d.context else ''
            extra = 'unsolvable' if d.extra_steps is None else f'{d.extra_steps:+d} steps'
            lesson = f'depth {d.depth}{ctx} ({extra})'
        behind = f' (only through door {d.door})' if d.button_behind_door else ''
        lines.append(f'  door {d.door} at {_xy(d.cell)}, button {d.button} at '
                     f'{_xy(d.button_cell)} {d.button_place}{behind}; {cut}; lesson {lesson}')
    lines.append(f'all-open optimum: {rep.all_open_optimum} steps; doors on the path: '
                 f'{rep.doors_on_path}; nesting depth: '
                 f'{"-" if rep.depth is None else rep.depth}')
    if rep.unsolvable:
        names = [c for c, _ in rep.unsolvable]
        listed = '; '.join(f'closed {c}' for c in names[:max_listed])
        more = f'; ... and {len(names) - max_listed} more (--json lists all)' \
            if len(names) > max_listed else ''
        lines.append(f'unsolvable: {len(names)} of {rep.configurations} door configurations: '
                     f'{listed}{more}')
        for c, why in rep.unsolvable[:max_listed]:
            lines.append(f'  closed {c}: {why}')
    else:
        lines.append(f'door configurations: {rep.configurations}, all solvable')
    if rep.mean_optimum is not None:
        lines.append(f'optimum over the solvable configurations: mean {rep.mean_optimum:.2f}, '
                     f'max {rep.max_optimum} steps')
    return '\n'.join(lines)


def _xy(p: tuple[int, int]) -> str:
    return f'({p[0]},{p[1]})'
