"""The committed suite of generated worlds: its recipe (``config/maps/suite.yaml``), the files of
every world and the suite's README, for ``prospective-worlds suite``.

The recipe is data: a list of named worlds, each a seed and generator parameters. The same recipe
gives the same bytes, so the suite in ``config/maps/suite/`` is what its command makes.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
import re

from .config import check_value, ConfigError, load_yaml
from .worldgen import params_from_mapping, World, WorldParams

NAME = re.compile(r'^[A-Za-z0-9][A-Za-z0-9_.-]*$')


@dataclass(frozen=True)
class SuiteEntry:
    name: str  # file stem: NAME.txt, NAME.curriculum.yaml, ...
    seed: int
    params: WorldParams  # resolved


def load_recipe(path: str | Path) -> list[SuiteEntry]:
    """The recipe's worlds; a bad entry raises ConfigError naming it."""
    where = str(path)
    data = load_yaml(path)
    if not isinstance(data, dict) or not isinstance(data.get('maps'), list) or not data['maps']:
        raise ConfigError(f'{where}: expected a mapping with a non-empty list "maps"')
    unknown = sorted(set(data) - {'maps', 'defaults'})
    if unknown:
        raise ConfigError(f'{where}: unknown key {unknown[0]!r} (known: maps, defaults)')
    defaults = data.get('defaults') or {}
    if not isinstance(defaults, dict):
        raise ConfigError(f'{where}.defaults: expected a mapping of generator parameters')
    out, seen = [], set()
    for i, item in enumerate(data['maps']):
        key = f'{where}.maps[{i}]'
        if not isinstance(item, dict):
            raise ConfigError(f'{key}: expected a mapping with name, seed and parameters')
        item = {**defaults, **item}
        name = item.pop('name', None)
        if not isinstance(name, str) or not NAME.match(name):
            raise ConfigError(f'{key}.name: expected a file stem (letters, digits, _ . -), '
                              f'got {name!r}')
        if name in seen:
            raise ConfigError(f'{key}.name: {name!r} is named twice')
        seen.add(name)
        seed = check_value(f'{key}.seed', item.pop('seed', None), int, {'lo': 0})
        out.append(SuiteEntry(name, seed, params_from_mapping(item, f'{key} ({name})')))
    return out


COLUMNS = ('map', 'size', 'rooms', 'doors', 'on path', 'depth', 'loops', 'buttons',
           'all-open optimum', 'mean optimum', 'max optimum')


def table_row(name: str, world: World) -> list[str]:
    p, rep = world.params, world.report
    return [f'`{name}`', f'{rep.width}x{rep.height}', str(p.rooms), str(len(rep.doors)),
            str(rep.doors_on_path), str(rep.depth), str(p.loops), p.buttons,
            str(rep.all_open_optimum), f'{rep.mean_optimum:.2f}', str(rep.max_optimum)]


# How the README says its worlds are made again: the suite's, and a sample's.
REMAKE_SUITE = (
    'Do not edit these files by hand: change the recipe and run the command again. The same',
    'recipe gives the same bytes (each world is its seed and parameters; the generator tries',
    'sub-seeds of the seed in order, and `NAME.json` records which one made the world).')
REMAKE_SAMPLE = (
    'The recipe makes the same files again (into another folder: this one holds the recipe):',
    '`prospective-worlds suite --recipe recipe.yaml --out OTHER_DIR`. Each world is its seed and',
    'parameters; the generator tries sub-seeds of the seed in order, and `NAME.json` records',
    'which one made the world.')


def readme(entries: list[SuiteEntry], worlds: list[World], recipe: str, command: str,
           sample: bool = False) -> str:
    """The suite's README.md: how it was made, what it covers and a table of its worlds;
    ``sample``: the worlds were drawn at random (``prospective-worlds sample``)."""
    doors = Counter(len(w.report.doors) for w in worlds)
    depths = Counter(w.report.depth for w in worlds)
    modes = Counter(w.params.buttons for w in worlds)
    loops = sum(w.params.loops > 0 for w in worlds)
    rows = [table_row(e.name, w) for e, w in zip(entries, worlds)]
    lines = [
        '# Worlds drawn at random' if sample else '# The suite of generated worlds',
        '',
        (f'{len(worlds)} maps drawn at random, their parameters and seeds kept in `{recipe}`:'
         if sample else
         f'{len(worlds)} maps made by the world generator from the recipe `{recipe}`:'),
        '',
        '```',
        command,
        '```',
        '',
        *(REMAKE_SAMPLE if sample else REMAKE_SUITE),
        '',
        'Each world has four files:',
        '',
        '- `NAME.txt`: the map (`#` wall, `.` floor, `S` start, `G` goal, doors `1`-`9`, buttons',
        '  `a`-`i`, `a` toggling door `1`);',
        '- `NAME.curriculum.yaml`: the curriculum the teacher derives from the map (the stages of',
        '  `stages: from_map`, with the advance rule and defaults of',
        '  `config/curriculum/derived.yaml`), written out so that it can be edited;',
        '- `NAME.optimal.json`: the oracle, the optimal number of steps of every door',
        '  configuration (doors closed at the start, buttons working);',
        '- `NAME.json`: the command, parameters and seed that made it, and per door its lesson',
        '  depth, whether it cuts the path and where its button lies.',
        '',
        'Every map passes `prospective-worlds check` with every door configuration solvable and',
        'no button reachable only through its own door.',
        '',
        '## Coverage',
        '',
        '- doors: ' + ', '.join(f'{d}: {n} maps' for d, n in sorted(doors.items())),
        '- nesting depth: ' + ', '.join(f'{d}: {n} maps' for d, n in sorted(depths.items())),
        '- buttons: ' + ', '.join(f'{m}: {n}' for m, n in sorted(modes.items())),
        f'- parallel routes (loops > 0): {loops} maps',
        '',
        '## Columns',
        '',
        '- *on path*: doors that cut the all-open shortest path (closed alone, the way that',
        '  presses no button is longer); the others close side rooms, guard buttons or sit on',
        '  parallel routes.',
        '- *depth*: the deepest door lesson. 0: every door that matters cuts the path; 1: a path',
        "  door's button lies behind another door (that door matters only once the path door is",
        "  closed); 2: that door's button lies behind a third.",
        '- *buttons*: off-path (no button on or next to any shortest all-open path), near-path',
        '  (none on it, at least one next to it), anywhere (at least one on it: the robot can',
        '  press it by accident).',
        '- *loops*: openings beyond a spanning tree of the rooms (parallel routes).',
        '- optimum columns: optimal steps with every door open, and the mean and max over every',
        '  door configuration.',
        '',
        '## Maps',
        '',
        '| ' + ' | '.join(COLUMNS) + ' |',
        '|' + '|'.join('---' for _ in COLUMNS) + '|',
    ]
    lines += ['| ' + ' | '.join(r) + ' |' for r in rows]
    return '\n'.join(lines) + '\n'
