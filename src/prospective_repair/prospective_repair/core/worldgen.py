"""The world generator of ``prospective-worlds generate``: rooms, doors and buttons from a seed.

One candidate world, from one sub-seed:

1. Rooms by recursive division: the inside of the border is split by a 1-cell wall at a random
   place where both parts can still hold their share of the rooms, and so on down to ``rooms``
   rooms, each at least 2 x 2.
2. A spanning tree of the rooms (a growing tree that follows its newest room with a random bias,
   so some trees are long corridors and some are bushy); the start and goal rooms a pair at
   least ``doors_on_path`` openings apart in the tree, far apart more often; ``loops`` extra
   openings between neighbouring rooms. Each opening is one cell at a random place in the wall
   the two rooms share. The start and the goal sit at the far ends of their rooms.
3. Doors in openings: ``doors_on_path`` of the openings that cut the all-open shortest path
   (closing one alone lengthens the way); then, for ``depth`` 1, a guard: an opening into a side
   region reachable before one of those doors, whose region will hold that door's button; for
   ``depth`` 2, a second guard into another side region that holds the first guard's button; the
   remaining doors close dead-end regions, sit on parallel routes (loops) or guard the buttons of
   further path doors.
4. Buttons in the order the doors can be opened from the start with every door closed (path doors
   in path order, each after its guards): each at a random cell reachable by then, inside its
   guard's region if it has one, outside every off-path door's region otherwise, and where the
   ``buttons`` mode allows.

The candidate is then checked as ``prospective-worlds check`` would (``mapinfo.describe``: the
oracle over every door configuration and ``door_lessons``): every configuration solvable, no
button only behind its own door, the deepest lesson ``depth``, ``doors_on_path`` doors of depth 0,
the button mode kept. A candidate that fails is dropped and the next sub-seed tried;
``SeedSequence(seed, spawn_key=(attempt,))``, so the same parameters and seed give the same bytes.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field, fields, replace
from itertools import combinations
import json
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from . import paths
from .config import check_value, ConfigError, load_yaml
from .curriculum import auto_episodes, derive_stages
from .gridmap import BUTTON_CHARS, DOOR_CHARS, GOAL, GridMap, parse_map, START
from .mapinfo import (describe, distances, MapReport, near_cells, NEXT_TO_PATH, OFF_PATH,
                      ON_PATH, optimal_json, path_cells)
from .oracle import optimal_steps

MIN_SIDE = 2  # the narrowest room, in floor cells
MIN_SIZE, MAX_SIZE = 4, 64  # map width and height, border walls included
BUTTON_MODES = ('off-path', 'near-path', 'anywhere')
MAX_DEPTH = 2


class WorldParamsError(ValueError):
    """Generator parameters that cannot make a world; the message names the parameter."""


class GenerationError(ValueError):
    """No candidate world passed the checks within ``tries``; the message names the parameters."""


def _doc(default: object, doc: str) -> Any:
    return field(default=default, metadata={'doc': doc})


@dataclass(frozen=True)
class WorldParams:
    """What to generate. ``resolved()`` validates and fills the defaults that depend on others."""

    width: int = _doc(20, f'map columns, border walls included ({MIN_SIZE}..{MAX_SIZE})')
    height: int = _doc(12, f'map rows, border walls included ({MIN_SIZE}..{MAX_SIZE})')
    rooms: int = _doc(5, f'rooms, separated by 1-cell walls; each at least {MIN_SIDE} x '
                         f'{MIN_SIDE} cells')
    doors: int = _doc(3, 'doors (1..9), each in an opening between two rooms, each with its '
                         'button')
    depth: int = _doc(0, 'nesting depth (0..2), the deepest door lesson: 0 every door that '
                         "matters cuts the path; 1 a path door's button lies behind another "
                         "door; 2 that door's button lies behind a third")
    doors_on_path: int | None = _doc(None, 'doors that cut the all-open start-goal path '
                                           '(1..doors-depth; default doors-depth); the others '
                                           'guard buttons, close side rooms or sit on parallel '
                                           'routes')
    loops: int = _doc(0, 'openings beyond a spanning tree of the rooms: each closes a cycle, so '
                         'some routes are parallel')
    buttons: str = _doc('off-path', 'where buttons go: off-path (never on or next to the '
                                    'all-open shortest path), near-path (never on it, at least '
                                    'one next to it), anywhere (at least one on it)')
    tries: int = _doc(400, 'candidate worlds (sub-seeds) tried before giving up')

    def resolved(self) -> WorldParams:
        """These parameters checked, with ``doors_on_path`` filled in; raise WorldParamsError."""
        for f in fields(self):
            value = getattr(self, f.name)
            kind = str if f.name == 'buttons' else int
            if value is None and f.name == 'doors_on_path':
                continue
            if not isinstance(value, kind) or isinstance(value, bool):
                what = 'a word' if kind is str else 'an integer'
                raise WorldParamsError(f'{f.name}: expected {what}, got {value!r}')
        for name in ('width', 'height'):
            value = getattr(self, name)
            if not MIN_SIZE <= value <= MAX_SIZE:
                raise WorldParamsError(
                    f'{name} {value}: must be {MIN_SIZE}..{MAX_SIZE} (border walls around rooms '
                    f'at least {MIN_SIDE} cells wide)')
        most = max_rooms(self.width, self.height)
        if not 1 <= self.rooms <= most:
            raise WorldParamsError(
                f'rooms {self.rooms}: a {self.width} x {self.height} map holds 1..{most} rooms '
                f'(each at least {MIN_SIDE} x {MIN_SIDE} inside 1-cell walls)')
        if not 1 <= self.doors <= len(DOOR_CHARS):
            raise WorldParamsError(f'doors {self.doors}: must be 1..{len(DOOR_CHARS)} (door '
                                   f'digits 1-9, one button letter a-i each)')
        if not 0 <= self.depth <= MAX_DEPTH:
            raise WorldParamsError(f'depth {self.depth}: must be 0..{MAX_DEPTH}')
        on_path = self.doors - self.depth if self.doors_on_path is None else self.doors_on_path
        if not 1 <= on_path <= self.doors - self.depth:
            raise WorldParamsError(
                f'doors_on_path {on_path}: with {self.doors} doors and depth {self.depth} it must '
                f'be 1..{self.doors - self.depth} (each nesting level needs a door off the path)')
        if self.loops < 0:
            raise WorldParamsError(f'loops {self.loops}: must be at least 0')
        if self.doors > self.rooms - 1 + self.loops:
            raise WorldParamsError(
                f'doors {self.doors}: {self.rooms} rooms and {self.loops} loops give only '
                f'{self.rooms - 1 + self.loops} openings to put doors in (rooms - 1 + loops)')
        if self.rooms < on_path + 1 + self.depth:
            raise WorldParamsError(
                f'rooms {self.rooms}: {on_path} doors on the path need {on_path + 1} rooms along '
                f'it, and depth {self.depth} needs {self.depth} side room(s) more')
        if self.buttons not in BUTTON_MODES:
            raise WorldParamsError(f'buttons {self.buttons!r}: must be one of '
                                   f'{", ".join(BUTTON_MODES)}')
        if self.tries < 1:
            raise WorldParamsError(f'tries {self.tries}: must be at least 1')
        return replace(self, doors_on_path=on_path)

    def summary(self) -> str:
        """``width=20 height=12 ...``: the parameters as an error message names them."""
        return ' '.join(f'{f.name}={getattr(self, f.name)}' for f in fields(self)
                        if f.name != 'tries')


def max_rooms(width: int, height: int) -> int:
    """The most rooms of at least MIN_SIDE x MIN_SIDE a width x height map can be divided into."""
    return _capacity(_Room(1, 1, width - 2, height - 2))


def params_from_mapping(data: object, where: str) -> WorldParams:
    """WorldParams from a YAML mapping; unknown keys and bad values raise ConfigError."""
    if not isinstance(data, dict):
        raise ConfigError(f'{where}: expected a mapping of generator parameters')
    known = {f.name: f for f in fields(WorldParams)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f'{where}: unknown key {unknown[0]!r} (known: {", ".join(known)})')
    values = {k: check_value(f'{where}.{k}', v, str if k == 'buttons' else int, {})
              for k, v in data.items()}
    try:
        return WorldParams(**values).resolved()
    except WorldParamsError as exc:
        raise ConfigError(f'{where}: {exc}') from None


@dataclass(frozen=True)
class World:
    """A generated world that passed every check."""

    params: WorldParams  # resolved
    seed: int
    attempt: int  # the sub-seed that made it: SeedSequence(seed, spawn_key=(attempt,))
    text: str  # the map
    gmap: GridMap
    optimum: np.ndarray  # oracle.optimal_steps
    report: MapReport  # mapinfo.describe


def generate(params: WorldParams, seed: int) -> str:
    """The map text of the world ``generate_world`` makes."""
    return generate_world(params, seed).text


def generate_world(params: WorldParams, seed: int) -> World:
    """The first candidate of ``params.tries`` sub-seeds of ``seed`` that passes every check;
    raise WorldParamsError for bad parameters, GenerationError when no candidate passes."""
    p = params.resolved()
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise WorldParamsError(f'seed {seed!r}: must be an integer >= 0')
    rejected: Counter[str] = Counter()
    for attempt in range(p.tries):
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(attempt,)))
        try:
            text = _candidate(p, rng)
            gmap = parse_map(text, name=f'seed {seed} attempt {attempt}')
            opt = optimal_steps(gmap)
            report = describe(gmap, opt)
            _accept(p, report)
        except _Reject as exc:
            rejected[str(exc)] += 1
            continue
        return World(p, seed, attempt, text, gmap, opt, report)
    why = '; '.join(f'{reason} ({n}x)' for reason, n in rejected.most_common(3))
    raise GenerationError(f'no valid world for {p.summary()} seed={seed} in {p.tries} tries; '
                          f'most frequent rejections: {why}')


class _Reject(Exception):
    """A candidate fails; the message is the reason, counted for the final error."""


def _accept(p: WorldParams, rep: MapReport) -> None:
    """Raise _Reject unless the checked world is what ``p`` asks for."""
    if rep.unsolvable:
        raise _Reject('some door configuration has no solution')
    if any(d.button_behind_door for d in rep.doors):
        raise _Reject('a button is reachable only through its own door')
    if rep.depth != p.depth:
        raise _Reject(f'nesting depth came out {rep.depth}')
    if sum(d.depth == 0 for d in rep.doors) != p.doors_on_path:
        raise _Reject('another number of doors on the path')
    places = [d.button_place for d in rep.doors]
    if p.buttons == 'off-path' and any(pl != OFF_PATH for pl in places):
        raise _Reject('a button on or next to the path')
    if p.buttons == 'near-path' and (ON_PATH in places or NEXT_TO_PATH not in places):
        raise _Reject('no button next to the path, or one on it')
    if p.buttons == 'anywhere' and ON_PATH not in places:
        raise _Reject('no button on the path')


@dataclass(frozen=True)
class _Room:
    x0: int  # floor cells x0..x1, y0..y1 (inclusive)
    y0: int
    x1: int
    y1: int

    @property
    def w(self) -> int:
        return self.x1 - self.x0 + 1

    @property
    def h(self) -> int:
        return self.y1 - self.y0 + 1

    def center(self) -> tuple[float, float]:
        return (self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2

    def cells(self, width: int) -> list[int]:
        return [y * width + x for y in range(self.y0, self.y1 + 1)
                for x in range(self.x0, self.x1 + 1)]


def _divide(room: _Room, n: int, rng: np.random.Generator) -> list[_Room]:
    """Recursive division of ``room`` into ``n`` rooms: a wall at a random place (across the
    longer side more often) where both parts can still hold their share of the rooms, each
    part's share about its share of the area."""
    if n == 1:
        return [room]
    options, weights = [], []
    for across in (True, False):
        size = room.w if across else room.h
        for a in range(MIN_SIDE, size - MIN_SIDE):
            if across:
                parts = (_Room(room.x0, room.y0, room.x0 + a - 1, room.y1),
                         _Room(room.x0 + a + 1, room.y0, room.x1, room.y1))
            else:
                parts = (_Room(room.x0, room.y0, room.x1, room.y0 + a - 1),
                         _Room(room.x0, room.y0 + a + 1, room.x1, room.y1))
            if sum(_capacity(r) for r in parts) >= n:
                options.append(parts)
                weights.append(size)
    if not options:  # not reached while n <= _capacity(room)
        raise _Reject(f'recursive division stopped before {n} rooms')
    weights = np.array(weights, dtype=float)
    first, second = options[int(rng.choice(len(options), p=weights / weights.sum()))]
    lo, hi = max(1, n - _capacity(second)), min(_capacity(first), n - 1)
    share = n * first.w * first.h / (first.w * first.h + second.w * second.h)
    k = int(np.clip(round(share + rng.normal(0.0, 0.5)), lo, hi))
    return _divide(first, k, rng) + _divide(second, n - k, rng)


def _capacity(room: _Room) -> int:
    """The most rooms a recursive division of ``room`` can make."""
    return ((room.w + 1) // (MIN_SIDE + 1)) * ((room.h + 1) // (MIN_SIDE + 1))


def _shared_walls(rooms: list[_Room], width: int) -> dict[tuple[int, int], list[int]]:
    """(room i, room j) -> the wall cells between them, each with i's floor on one side and j's
    on the other: where an opening between them may go."""
    out = {}
    for i, j in combinations(range(len(rooms)), 2):
        a, b = rooms[i], rooms[j]
        if a.x1 + 2 == b.x0 or b.x1 + 2 == a.x0:
            x = min(a.x1, b.x1) + 1
            cells = [y * width + x for y in range(max(a.y0, b.y0), min(a.y1, b.y1) + 1)]
        elif a.y1 + 2 == b.y0 or b.y1 + 2 == a.y0:
            y = min(a.y1, b.y1) + 1
            cells = [y * width + x for x in range(max(a.x0, b.x0), min(a.x1, b.x1) + 1)]
        else:
            cells = []
        if cells:
            out[(i, j)] = cells
    return out


def _spanning_tree(n: int, walls: dict, root: int,
                   rng: np.random.Generator) -> list[tuple[int, int]]:
    """A growing-tree spanning tree of the room graph from ``root``: it extends its newest room
    with probability ``bias`` (drawn per world) and a random earlier one otherwise."""
    neighbours: dict[int, list[int]] = {i: [] for i in range(n)}
    for i, j in walls:
        neighbours[i].append(j)
        neighbours[j].append(i)
    bias = rng.uniform(0.3, 1.0)
    seen, active, edges = {root}, [root], []
    while active:
        k = len(active) - 1 if rng.random() < bias else int(rng.integers(len(active)))
        free = [s for s in neighbours[active[k]] if s not in seen]
        if not free:
            active.pop(k)
            continue
        s = free[int(rng.integers(len(free)))]
        edges.append((min(active[k], s), max(active[k], s)))
        seen.add(s)
        active.append(s)
    return edges


def _tree_depths(n: int, edges: list[tuple[int, int]], root: int) -> list[int]:
    neighbours: dict[int, list[int]] = {i: [] for i in range(n)}
    for i, j in edges:
        neighbours[i].append(j)
        neighbours[j].append(i)
    depth = [-1] * n
    depth[root] = 0
    queue = [root]
    for r in queue:
        for s in neighbours[r]:
            if depth[s] < 0:
                depth[s] = depth[r] + 1
                queue.append(s)
    return depth


def _render(width: int, height: int, chars: dict[int, str]) -> str:
    grid = ['#'] * (width * height)
    for c, ch in chars.items():
        grid[c] = ch
    return '\n'.join(''.join(grid[y * width:(y + 1) * width]) for y in range(height)) + '\n'


def _pick(rng: np.random.Generator, items: list):
    return items[int(rng.integers(len(items)))]


def _candidate(p: WorldParams, rng: np.random.Generator) -> str:
    """One candidate map text (steps 1-4 of the module docstring); raise _Reject on a dead end."""
    w, h = p.width, p.height
    n_off = p.doors - p.doors_on_path
    rooms = _divide(_Room(1, 1, w - 2, h - 2), p.rooms, rng)
    walls = _shared_walls(rooms, w)
    tree = _spanning_tree(len(rooms), walls, int(rng.integers(len(rooms))), rng)
    depth = [_tree_depths(len(rooms), tree, r) for r in range(len(rooms))]
    need_side = max(p.depth, n_off - p.loops)
    ends = [(a, b) for a in range(len(rooms)) for b in range(len(rooms))
            if depth[a][b] >= p.doors_on_path and len(rooms) - 1 - depth[a][b] >= need_side]
    if not ends:
        raise _Reject(f'no rooms {p.doors_on_path} openings apart in the tree with side rooms '
                      f'to spare')
    far = np.array([np.hypot(*np.subtract(rooms[a].center(), rooms[b].center())) ** 2 + 1.0
                    for a, b in ends])
    start_room, goal_room = ends[int(rng.choice(len(ends), p=far / far.sum()))]
    extra = sorted(set(walls) - set(tree))
    if len(extra) < p.loops:
        raise _Reject(f'only {len(extra)} room pairs left for loops')
    loops = [extra[i] for i in sorted(rng.choice(len(extra), size=p.loops, replace=False))]
    openings = sorted(_pick(rng, walls[e]) for e in tree + loops)

    # The layout with every opening open: the start and the goal at the far ends of their rooms.
    floor = {c: '.' for r in rooms for c in r.cells(w)}
    floor.update({c: '.' for c in openings})
    start_cells, goal_cells = rooms[start_room].cells(w), rooms[goal_room].cells(w)
    start = _pick(rng, start_cells)
    probe = parse_map(_render(w, h, {**floor, start: START, goal_cells[0]: GOAL}), 'layout')
    goal = _farthest(rng, distances(probe, start), goal_cells)
    start = _farthest(rng, distances(probe, goal), start_cells)
    layout = parse_map(_render(w, h, {**floor, start: START, goal: GOAL}), 'layout')
    on_path = path_cells(layout)
    near = near_cells(layout, on_path)
    length = distances(layout, start)[goal]
    from_start = distances(layout, start)

    # Openings that cut the path; for the others, the region only they lead to.
    cutting, region = [], {}
    for o in openings:
        around = distances(layout, start, [o])
        if on_path[o] and (around[goal] < 0 or around[goal] > length):
            cutting.append(o)
        else:
            region[o] = frozenset(np.flatnonzero((around < 0) & layout.passable).tolist()) - {o}
    if len(cutting) < p.doors_on_path:
        raise _Reject(f'only {len(cutting)} openings cut the path')
    path_doors = sorted((cutting[i] for i in rng.choice(len(cutting), size=p.doors_on_path,
                                                        replace=False)),
                        key=lambda c: (from_start[c], c))

    def before(door: int) -> np.ndarray:
        """Cells reachable with this path door and every later one closed."""
        later = path_doors[path_doors.index(door):]
        return distances(layout, start, later) >= 0

    def enters(o: int, cells: np.ndarray) -> bool:
        return bool(cells[layout.move[o]].any())

    # Guards: guard_of[g] = the door whose button lies in g's region.
    guard_of: dict[int, int] = {}
    side = [o for o in region if region[o]]
    if p.depth:
        guarded = _pick(rng, path_doors)
        reach = before(guarded)
        chain = [guarded]
        for _ in range(p.depth):
            taken = chain[1:]
            fits = [o for o in side if o not in taken and enters(o, reach)
                    and all(o not in region[g] and g not in region[o] and
                            not region[o] & region[g] for g in taken)]
            if not fits:
                raise _Reject('no side region for a guard')
            guard = _pick(rng, fits)
            guard_of[guard] = chain[-1]
            chain.append(guard)
    guards = list(guard_of)

    # The other off-path doors: dead-end rooms mostly, parallel routes sometimes, and (with
    # depth >= 1) now and then a depth-1 guard for another path door's button.
    def harmless(o: int) -> bool:
        return o not in guards and not any(g in region[o] for g in guards)

    others: list[int] = []
    for _ in range(n_off - len(guards)):
        dead_ends = [o for o in side if harmless(o) and o not in others]
        loose = [o for o in region if not region[o] and harmless(o) and o not in others]
        if p.depth and rng.random() < 0.4:
            free = [d for d in path_doors if d not in guard_of.values()]
            if free:
                door = _pick(rng, free)
                reach = before(door)
                fits = [o for o in dead_ends if enters(o, reach) and
                        all(o not in region[g] and not region[o] & region[g] for g in guards)]
                if fits:
                    guard = _pick(rng, fits)
                    guard_of[guard] = door
                    guards.append(guard)
                    continue
        prefer = 0.9 if p.depth == 0 else 0.7
        pool = dead_ends if dead_ends and (not loose or rng.random() < prefer) else loose
        if not pool:
            raise _Reject('not enough openings off the path for the doors')
        others.append(_pick(rng, pool))
    doors = sorted(path_doors + guards + others, key=lambda c: (from_start[c], c))
    off_path = guards + others

    # Buttons, in the order the doors can be opened with every door closed at the start.
    guard_for = {d: g for g, d in guard_of.items()}
    order = []
    for door in path_doors:
        chain = [door]
        while chain[-1] in guard_for:
            chain.append(guard_for[chain[-1]])
        order += reversed(chain)
    order += others
    room_floor = sorted(set(floor) - set(openings) - {start, goal})
    candidates: dict[int, list[int]] = {}
    opened: set[int] = set()
    for door in order:
        reach = distances(layout, start, [d for d in doors if d not in opened]) >= 0
        cells = []
        for c in room_floor:
            if not reach[c] or p.buttons == 'off-path' and (on_path[c] or near[c]) or \
                    p.buttons == 'near-path' and on_path[c]:
                continue
            behind = {g for g in off_path if c in region[g]}
            if door in guard_for:
                if behind != {guard_for[door]}:
                    continue
            elif door in path_doors or door in guard_of:
                if behind:
                    continue
            cells.append(c)
        if not cells:
            raise _Reject('no cell left for a button')
        candidates[door] = cells
        opened.add(door)
    button: dict[int, int] = {}
    target = {'near-path': near & ~on_path, 'anywhere': on_path}.get(p.buttons)
    if target is not None:
        fit = [d for d in order if any(target[c] for c in candidates[d])]
        if not fit:
            raise _Reject(f'no button can go {"next to" if p.buttons == "near-path" else "on"} '
                          f'the path')
        d = _pick(rng, fit)
        button[d] = _pick(rng, [c for c in candidates[d] if target[c]])
    for door in order:
        if door not in button:
            free = [c for c in candidates[door] if c not in button.values()]
            if not free:
                raise _Reject('no cell left for a button')
            button[door] = _pick(rng, free)

    chars = {**floor, start: START, goal: GOAL}
    for k, door in enumerate(doors):
        chars[door] = DOOR_CHARS[k]
        chars[button[door]] = BUTTON_CHARS[k]
    return _render(w, h, chars)


def _farthest(rng: np.random.Generator, dist: np.ndarray, cells: list[int]) -> int:
    """A random cell among ``cells`` at most one step short of the farthest from ``dist``'s
    source."""
    best = max(int(dist[c]) for c in cells)
    return _pick(rng, [c for c in cells if dist[c] >= best - 1])


# --- the files of a world -------------------------------------------------------------------

def world_command(params: WorldParams, seed: int, name: str) -> str:
    """The ``prospective-worlds generate`` command line that makes this world."""
    args = [f'--seed {seed}']
    for f in fields(WorldParams):
        if f.name != 'tries' or params.tries != WorldParams.tries:
            args.append(f'--{f.name.replace("_", "-")} {getattr(params, f.name)}')
    return f'prospective-worlds generate {" ".join(args)} --out DIR --name {name}'


def curriculum_yaml(gmap: GridMap, name: str, report: MapReport,
                    template: Path | None = None) -> str:
    """The derived curriculum written out: ``derive_stages``'s stages with the advance rule,
    stage defaults and budget of ``config/curriculum/derived.yaml`` (``episodes: auto``
    resolved), so that a user can edit it."""
    template = template or paths.config_dir() / 'curriculum' / 'derived.yaml'
    data = load_yaml(template)
    episodes = data.get('episodes', 'auto')
    budget = auto_episodes(gmap) if episodes == 'auto' else episodes
    lessons = {d.door: d for d in report.doors}
    lines = [f'# Curriculum for {name}.txt, written by prospective-worlds: the stages',
             '# core.curriculum.derive_stages derives from the map (what `stages: from_map`',
             f'# gives), with the advance rule and stage defaults of {template.name}.',
             '# Doors are named by their map digit; edit freely.',
             f'name: {name}',
             f'episodes: {budget}' + (f'  # {template.name}: auto' if episodes == 'auto' else ''),
             'advance:']
    lines += [f'  {k}: {json.dumps(v)}' for k, v in (data.get('advance') or {}).items()]
    lines.append('defaults:')
    lines += [f'  {k}: {json.dumps(v)}' for k, v in (data.get('defaults') or {}).items()]
    lines.append('stages:')
    for stage in derive_stages(gmap):
        st = dict(stage)
        note = ''
        if 'closed' in st:
            st['closed'] = [int(d) for d in st['closed']]
            if st['closed']:
                lesson = lessons[str(st['closed'][-1])]
                note = ('  # never lengthens the optimum' if lesson.depth is None else
                        f'  # depth {lesson.depth}, ' + (
                            'unsolvable' if lesson.extra_steps is None else
                            f'{lesson.extra_steps:+d} optimal steps'))
        flow = yaml.safe_dump(st, default_flow_style=True, sort_keys=False, width=1000).strip()
        lines.append(f'  - {flow}{note}')
    return '\n'.join(lines) + '\n'


def world_info(world: World, name: str) -> dict:
    """``NAME.json``: how the world was made and what it is."""
    rep = world.report
    return {
        'name': name,
        'command': world_command(world.params, world.seed, name),
        'params': asdict(world.params),
        'seed': world.seed,
        'attempt': world.attempt,
        'size': [rep.width, rep.height],
        'doors': [{'door': d.door, 'depth': d.depth, 'context': list(d.context),
                   'cuts_path': d.cuts_path, 'button_place': d.button_place}
                  for d in rep.doors],
        'doors_on_path': rep.doors_on_path,
        'depth': rep.depth,
        'all_open_optimum': rep.all_open_optimum,
        'mean_optimum': rep.mean_optimum,
        'max_optimum': rep.max_optimum,
    }


def world_files(world: World, name: str) -> dict[str, str]:
    """File name -> text of the four files of a world: the map, its curriculum, its oracle and
    its description."""
    gmap = parse_map(world.text, name=f'{name}.txt')
    return {
        f'{name}.txt': world.text,
        f'{name}.curriculum.yaml': curriculum_yaml(gmap, name, world.report),
        f'{name}.optimal.json': optimal_json(gmap, f'{name}.txt', world.optimum),
        f'{name}.json': json.dumps(world_info(world, name), indent=1) + '\n',
    }
