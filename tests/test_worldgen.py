"""The world generator and ``prospective-worlds``: generated worlds are what their parameters ask
for (checked here with a plain reference search, not the generator's own), the same seed gives
the same bytes, the committed suite is what its recipe makes and every map in it is solvable in
every door configuration; ``check`` names unsolvable configurations (exit 1) and refuses a
broken map with one ``file:line:column:`` line (exit 2); bad parameters are refused (exit 2)."""

from __future__ import annotations

from dataclasses import replace
import json
from pathlib import Path
import re
import subprocess

import numpy as np
import pytest

from prospective_repair.cli import worlds as cli
from prospective_repair.core import oracle
from prospective_repair.core.config import ConfigError, load_yaml
from prospective_repair.core.curriculum import door_lessons, load_curriculum, parse_curriculum
from prospective_repair.core.gridmap import GridMap, load_map, parse_map
from prospective_repair.core.worldgen import (BUTTON_MODES, generate, generate_world,
                                              GenerationError, world_files, WorldParams,
                                              WorldParamsError)
from prospective_repair.core.worldsuite import load_recipe

from conftest import PAPER_MAP, PYTHON, REPO_ROOT

SUITE = REPO_ROOT / 'config' / 'maps' / 'suite'
RECIPE = REPO_ROOT / 'config' / 'maps' / 'suite.yaml'
DERIVED = REPO_ROOT / 'config' / 'curriculum' / 'derived.yaml'

# Door 1 cuts the only way to the goal and its button a lies behind it: "closed 1" and
# "closed 1,2" have no solution. Door 2 closes a dead end that holds its own button b.
OWN_BUTTON_MAP = '\n'.join([
    '#######',
    '#S.#..#',
    '#..1.G#',
    '#.##2##',
    '#..#.a#',
    '#..#b.#',
    '#######',
]) + '\n'


# --- a reference search, independent of core.mapinfo --------------------------------------

def bfs(gmap: GridMap, src: int, blocked: tuple[int, ...] = ()) -> np.ndarray:
    """Steps from src with every door open and ``blocked`` cells impassable (-1: unreachable)."""
    dist = np.full(gmap.n_cells, -1)
    dist[src] = 0
    frontier = [src]
    while frontier:
        nxt = []
        for c in frontier:
            for n in gmap.move[c]:
                if dist[n] < 0 and n not in blocked:
                    dist[n] = dist[c] + 1
                    nxt.append(int(n))
        frontier = nxt
    return dist


def path_and_next(gmap: GridMap) -> tuple[set[int], set[int]]:
    """Cells on some shortest all-open start-goal path, and the cells one move off them."""
    ds, dg = bfs(gmap, gmap.start), bfs(gmap, gmap.goal)
    on = {c for c in range(gmap.n_cells) if ds[c] >= 0 and ds[c] + dg[c] == ds[gmap.goal]}
    near = {int(n) for c in on for n in gmap.move[c]} - on
    return on, near


def assert_world_as_asked(text: str, p: WorldParams) -> GridMap:
    gmap = parse_map(text, name='generated')
    assert (gmap.width, gmap.height, gmap.n_doors) == (p.width, p.height, p.doors)
    opt = oracle.optimal_steps(gmap)
    assert (opt >= 0).all(), 'a door configuration without solution'
    lessons = door_lessons(gmap, opt)
    depths = [d.depth for d in lessons if d.depth is not None]
    assert max(depths) == p.depth, lessons
    assert depths.count(0) == p.doors_on_path, lessons
    for k, (door, button) in enumerate(zip(gmap.door_cells, gmap.button_cells)):
        assert bfs(gmap, gmap.start, (door,))[button] >= 0, f'button {k} only behind its door'
    on, near = path_and_next(gmap)
    buttons = set(gmap.button_cells)
    if p.buttons == 'off-path':
        assert not buttons & (on | near)
    elif p.buttons == 'near-path':
        assert not buttons & on and buttons & near
    else:
        assert buttons & on
    return gmap


# --- the generator ------------------------------------------------------------------------

def sweep() -> list[tuple[WorldParams, int]]:
    """Every door count with every depth it allows, button modes and loops in rotation."""
    out = []
    for doors in range(1, 10):
        for depth in range(3):
            if doors - depth < 1:
                continue
            on_path = doors - depth if (doors + depth) % 2 == 0 else (doors - depth + 1) // 2
            p = WorldParams(width=12 + 2 * doors, height=10 + doors // 2,
                            rooms=doors + depth + 2, doors=doors, depth=depth,
                            doors_on_path=on_path, loops=int(doors >= 4 and doors % 2 == 0),
                            buttons=BUTTON_MODES[(doors + depth) % 3])
            out += [(p, seed) for seed in (doors * 10 + depth, doors * 10 + depth + 5)]
    return out


def test_generated_worlds_are_what_the_parameters_ask_for():
    offsets = []
    for p, seed in sweep():
        gmap = assert_world_as_asked(generate(p, seed), p.resolved())
        offsets += [tuple(np.subtract(gmap.xy(b), gmap.xy(d)))
                    for d, b in zip(gmap.door_cells, gmap.button_cells)]
    # Buttons are real choices: not in one place relative to their doors, mostly not beside them.
    assert len(set(offsets)) > 0.8 * len(offsets)
    assert sum(abs(dx) + abs(dy) <= 1 for dx, dy in offsets) < 0.1 * len(offsets)


def test_same_seed_same_bytes_other_seed_other_map():
    p = WorldParams(width=22, height=14, rooms=7, doors=4, depth=1, doors_on_path=2, loops=1)
    a, b = generate_world(p, 5), generate_world(p, 5)
    assert a.text == b.text and a.attempt == b.attempt
    assert world_files(a, 'x') == world_files(b, 'x')
    assert generate(p, 6) != a.text
    # The parameters, not only the seed, make the world.
    assert generate(replace(p, buttons='near-path'), 5) != a.text


def test_world_files_agree_with_the_oracle_and_the_derived_curriculum(tmp_path):
    p = WorldParams(width=24, height=14, rooms=8, doors=5, depth=2, doors_on_path=2)
    world = generate_world(p, 3)
    paths = cli.write_world(world, 'w', tmp_path)
    assert [x.name for x in paths] == ['w.txt', 'w.curriculum.yaml', 'w.optimal.json', 'w.json']
    check_world_files(tmp_path, 'w')
    info = json.loads((tmp_path / 'w.json').read_text())
    assert info['params'] == {**p.__dict__, 'doors_on_path': 2}
    assert (info['seed'], info['attempt'], info['depth'], info['doors_on_path']) == (
        3, world.attempt, 2, 2)
    assert info['command'].startswith('prospective-worlds generate --seed 3 --width 24 ')


def check_world_files(folder: Path, name: str) -> GridMap:
    """The four files of a world agree with the oracle, door_lessons and derive_stages."""
    gmap = load_map(folder / f'{name}.txt')
    opt = oracle.optimal_steps(gmap)
    table = json.loads((folder / f'{name}.optimal.json').read_text())
    assert table['map'] == f'{name}.txt'
    configs = table['doors_closed_at_start -> optimal_steps']
    assert len(configs) == 1 << gmap.n_doors
    for mask in range(1 << gmap.n_doors):
        assert configs[oracle.mask_label(gmap, mask)] == opt[mask]
    written = load_curriculum(folder / f'{name}.curriculum.yaml', gmap)
    derived = parse_curriculum(load_yaml(DERIVED), gmap, str(DERIVED))
    assert written.stages == derived.stages
    assert (written.rule, written.episodes) == (derived.rule, derived.episodes)
    info = json.loads((folder / f'{name}.json').read_text())
    lessons = door_lessons(gmap, opt)
    assert [(d['door'], d['depth'], tuple(d['context'])) for d in info['doors']] == sorted(
        (x.door, x.depth, x.context) for x in lessons)
    assert info['size'] == [gmap.width, gmap.height]
    return gmap


def test_optimal_json_layout_is_the_paper_files():
    """The oracle file of a world is laid out byte for byte as tests/data's paper file."""
    from prospective_repair.core.mapinfo import optimal_json
    expected = (REPO_ROOT / 'tests' / 'data' / 'paper_30x30.optimal.json').read_text()
    assert optimal_json(load_map(PAPER_MAP), 'paper_30x30.txt') == expected


@pytest.mark.parametrize('kw, phrase', [
    ({'doors': 0}, 'doors 0: must be 1..9'),
    ({'doors': 10}, 'doors 10: must be 1..9'),
    ({'depth': 3}, 'depth 3: must be 0..2'),
    ({'width': 3}, 'width 3: must be 4..64'),
    ({'width': 12, 'height': 8, 'rooms': 50}, 'rooms 50: a 12 x 8 map holds 1..6 rooms'),
    ({'doors': 3, 'depth': 1, 'doors_on_path': 3}, 'doors_on_path 3: with 3 doors and depth 1'),
    ({'rooms': 3, 'doors': 4}, 'doors 4: 3 rooms and 0 loops give only 2 openings'),
    ({'rooms': 3, 'doors': 3, 'depth': 1, 'loops': 1}, 'rooms 3: 2 doors on the path need 3'),
    ({'buttons': 'on-top'}, "buttons 'on-top': must be one of off-path, near-path, anywhere"),
    ({'loops': -1}, 'loops -1: must be at least 0'),
    ({'doors': 2.5}, 'doors: expected an integer'),
])
def test_bad_parameters_are_named(kw, phrase):
    with pytest.raises(WorldParamsError, match=re.escape(phrase)):
        generate(WorldParams(**kw), 0)


def test_no_world_found_names_the_parameters():
    p = WorldParams(width=8, height=8, rooms=2, doors=1, loops=3, tries=5)
    with pytest.raises(GenerationError) as err:
        generate(p, 4)
    msg = str(err.value)
    assert 'width=8 height=8 rooms=2 doors=1 depth=0 doors_on_path=1 loops=3' in msg
    assert 'seed=4 in 5 tries' in msg and 'room pairs left for loops' in msg
    with pytest.raises(WorldParamsError, match='seed -1'):
        generate(WorldParams(), -1)


# --- the committed suite ------------------------------------------------------------------

def test_suite_covers_what_it_promises():
    entries = load_recipe(RECIPE)
    assert len(entries) >= 20
    doors = [e.params.doors for e in entries]
    assert all(doors.count(d) >= 2 for d in range(1, 10))
    depths = [e.params.depth for e in entries]
    assert all(depths.count(k) >= 3 for k in range(3))
    modes = [e.params.buttons for e in entries]
    assert modes.count('off-path') > len(entries) / 2
    assert modes.count('near-path') >= 3 and modes.count('anywhere') >= 2
    assert sum(e.params.loops > 0 for e in entries) >= 3
    assert sum(e.params.doors_on_path >= 4 and e.params.doors == e.params.doors_on_path
               for e in entries) >= 2  # doors in series
    sizes = [(e.params.width, e.params.height) for e in entries]
    assert sum(12 <= w <= 30 and 8 <= h <= 30 for w, h in sizes) > 0.8 * len(entries)


def test_every_suite_map_is_as_its_recipe_says_and_passes_check(capsys):
    entries = load_recipe(RECIPE)
    on_disk = sorted(p.name for p in SUITE.iterdir())
    assert on_disk == sorted([f'{e.name}{s}' for e in entries for s in (
        '.txt', '.curriculum.yaml', '.optimal.json', '.json')] + ['README.md'])
    for e in entries:
        gmap = check_world_files(SUITE, e.name)
        assert_world_as_asked((SUITE / f'{e.name}.txt').read_text(), e.params)
        assert f'| `{e.name}` | {gmap.width}x{gmap.height} |' in (SUITE / 'README.md').read_text()
    assert cli.main(['check', *(str(SUITE / f'{e.name}.txt') for e in entries)]) == 0
    out = capsys.readouterr().out
    assert out.count('all solvable') == len(entries) and 'unsolvable' not in out


def test_suite_command_remakes_the_committed_suite(tmp_path, capsys):
    out = tmp_path / 'suite'
    assert cli.main(['suite', '--out', str(out)]) == 0  # the default recipe: config/maps/
    for path in SUITE.iterdir():
        made = (out / path.name).read_text()
        if path.name == 'README.md':
            made = made.replace(f'--out {out}', '--out config/maps/suite')
        assert made == path.read_text(), f'{path.name} differs: run the suite command again'
    assert f'wrote {len(load_recipe(RECIPE))} worlds' in capsys.readouterr().out


def test_bad_recipe_is_refused_naming_the_entry(write_file, capsys):
    path = write_file('r.yaml', 'maps:\n  - {name: a, seed: 1, doors: 3}\n'
                                '  - {name: b, seed: 2, doors: 12}\n')
    with pytest.raises(ConfigError, match=r'r\.yaml\.maps\[1\] \(b\): doors 12'):
        load_recipe(path)
    assert cli.main(['suite', '--out', str(path.parent / 'o'), '--recipe', str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith('prospective-worlds: error: ') and 'doors 12' in err
    assert not (path.parent / 'o').exists()
    dup = write_file('d.yaml', 'maps:\n  - {name: a, seed: 1}\n  - {name: a, seed: 2}\n')
    with pytest.raises(ConfigError, match="'a' is named twice"):
        load_recipe(dup)


# --- prospective-worlds check -------------------------------------------------------------

def test_check_names_unsolvable_configurations_and_exits_1(write_file, capsys):
    path = write_file('own.txt', OWN_BUTTON_MAP)
    assert load_map(path).n_doors == 2  # valid: the loader does not refuse it
    assert cli.main(['check', str(path)]) == 1
    out = capsys.readouterr().out
    assert 'unsolvable: 2 of 4 door configurations: closed 1; closed 1,2' in out
    assert 'closed 1: button a is reachable only through door 1' in out
    assert 'button a at (5,4) off-path (only through door 1)' in out
    assert cli.main(['check', '--json', str(path)]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert [u['closed'] for u in doc['unsolvable']] == ['1', '1,2']
    assert doc['configurations'] == 4 and doc['mean_optimum'] == 5.0
    assert [d['cuts_path'] for d in doc['doors']] == [True, False]


def test_check_describes_the_paper_map(capsys):
    assert cli.main(['check', str(PAPER_MAP)]) == 0
    out = capsys.readouterr().out
    assert 'paper_30x30.txt: 30 x 30, 6 doors, start (1,1), goal (28,28)' in out
    assert 'door 5 at (9,4), button e at (24,12) off-path; off the path; lesson never matters' \
        in out
    assert 'all-open optimum: 54 steps; doors on the path: 4; nesting depth: 0' in out
    assert 'door configurations: 64, all solvable' in out
    assert 'mean 71.00, max 88 steps' in out


@pytest.mark.parametrize('content, where', [
    ('#####\n#S.x#\n#..G#\n#####\n', '2:4'),  # unknown character
    ('#####\n#S..#\n#..G\n#####\n', '3:5'),  # ragged row
    ('#####\n#...#\n#..G#\n#####\n', '1:1'),  # missing start
    ('#####\n#S.G#\n#..G#\n#####\n', '3:4'),  # repeated goal
    ('#####\n#S1.#\n#..G#\n#####\n', '2:3'),  # door without button
    ('#####\n#S.a#\n#..G#\n#####\n', '2:4'),  # button without door
    ('#####\n#S..#\n\n#..G#\n#####\n', '3:1'),  # blank line inside
    ('', '1:1'),  # empty file
    (b'#####\n#S.\xff#\n#..G#\n#####\n', '2:4'),  # not UTF-8
    ('#####\n#S#.#\n#.#G#\n#####\n', '3:4'),  # goal unreachable even with every door open
])
def test_check_refuses_a_broken_map_with_one_line(write_file, capsys, content, where):
    path = write_file('broken.txt', content)
    assert cli.main(['check', str(path)]) == 2
    cap = capsys.readouterr()
    assert cap.out == ''
    lines = cap.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'{path}:{where}: '), cap.err


# --- the command line, end to end ---------------------------------------------------------

def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(list(args), capture_output=True, text=True, timeout=120,
                          cwd=REPO_ROOT)


def test_cli_generate_then_check(tmp_path):
    out = tmp_path / 'worlds'
    r = run(PYTHON, '-m', 'prospective_repair.cli.worlds', 'generate', '--seed', '11',
            '--width', '20', '--height', '12', '--rooms', '6', '--doors', '3', '--depth', '1',
            '--buttons', 'near-path', '--out', str(out), '--name', 'mine')
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == [
        'mine.curriculum.yaml', 'mine.json', 'mine.optimal.json', 'mine.txt']
    assert 'nesting depth: 1' in r.stdout and 'all solvable' in r.stdout
    again = WorldParams(width=20, height=12, rooms=6, doors=3, depth=1, buttons='near-path')
    assert (out / 'mine.txt').read_text() == generate(again, 11)
    exe = str(Path(PYTHON).parent / 'prospective-worlds')
    r = run(exe, 'check', str(out / 'mine.txt'), '--json')
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc['depth'] == 1 and doc['doors_on_path'] == 2 and doc['unsolvable'] == []
    bad = run(exe, 'generate', '--seed', '1', '--doors', '10', '--out', str(tmp_path / 'no'))
    assert bad.returncode == 2 and bad.stderr.startswith('prospective-worlds: error: doors 10')
    assert not (tmp_path / 'no').exists()
    bad = run(exe, 'generate', '--seed', '1', '--name', 'a/b', '--out', str(tmp_path / 'no'))
    assert bad.returncode == 2 and "--name 'a/b': expected a file stem" in bad.stderr
    assert not (tmp_path / 'no').exists()
    r = run(PYTHON, '-c', 'import sys, prospective_repair.cli.worlds, '
                          'prospective_repair.core.worldgen; '
                          "sys.exit(3 if 'rclpy' in sys.modules else 0)")
    assert r.returncode == 0, 'the generator imports rclpy'
