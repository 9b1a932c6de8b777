"""Shared fixtures: the repository's paths, the paper map, small maps written to ``tmp_path``."""

from __future__ import annotations

from collections.abc import Callable
import os
from pathlib import Path
import signal
import sys

import pytest
import yaml

from prospective_repair.core.config import LearningConfig, load_learning_config
from prospective_repair.core.gridmap import GridMap, load_map, parse_map


TESTS_DIR = Path(__file__).resolve().parent
REPO_ROOT = TESTS_DIR.parent
PAPER_MAP = REPO_ROOT / 'config' / 'maps' / 'paper_30x30.txt'
LEARNING_YAML = REPO_ROOT / 'config' / 'learning.yaml'
# The design folder sits beside the repository (../shared/design from the repo root).
SHARED_DESIGN = REPO_ROOT.parent / 'shared' / 'design'
# A copy is kept in tests/data so a clone without the design folder still checks the oracle.
OPTIMAL_JSON = next((p for p in (SHARED_DESIGN / 'paper_30x30.optimal.json',
                                 REPO_ROOT / 'tests' / 'data' / 'paper_30x30.optimal.json')
                     if p.is_file()), SHARED_DESIGN / 'paper_30x30.optimal.json')
# The interpreter running the tests is the venv's; subprocesses use the same one.
PYTHON = sys.executable


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile the nodes' lanes once, before any test starts a node: on a fresh clone numba's
    cache is cold, and the compile (about 20 s of one core) would otherwise count against the
    first node test's timeouts. The xdist workers take turns under a file lock, so the first
    compiles and the others load the cache."""
    import fcntl
    import hashlib
    import tempfile
    from prospective_repair.nodes import learner_lane, sim_lane
    key = hashlib.sha256(str(REPO_ROOT).encode()).hexdigest()[:12]
    with open(Path(tempfile.gettempdir()) / f'prospective_repair_lanes_{key}.lock', 'w') as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        learner_lane.warm_up()
        sim_lane.warm_up()

# 6 x 5, one inner wall: the shortest path S -> G is 6 steps (down, down, right x3, up).
TINY_MAP = '\n'.join([
    '######',
    '#S.#.#',
    '#..#G#',
    '#....#',
    '######',
]) + '\n'

# Two doors on the way, each button reachable without passing its own door.
TWO_DOOR_MAP = '\n'.join([
    '###########',
    '#S..#..#..#',
    '#...1..2..#',
    '#a..#b.#.G#',
    '###########',
]) + '\n'

SHORT_CURRICULUM = {
    'name': 'short', 'episodes': 200,
    'advance': {'window': 10, 'success_rate': 0.9, 'max_improvement': 0.05, 'max_spread': 0.6},
    'defaults': {'min_episodes': 20, 'max_episodes': 60},
    'stages': [{'name': 'all_open', 'closed': [], 'buttons_live': False, 'max_episodes': 150,
                'require_event': 'general_policy_acquired'},
               {'name': 'close_door_1', 'closed': [1]},
               {'name': 'close_door_2', 'closed': [2]},
               {'name': 'random', 'p_closed': 0.5}],
}

# 8 x 5, door 1 in the wall column x = 4, its button a in the bottom-left corner.
# All open: 6 steps (never touching the button); door 1 closed: 8 steps via the button.
DOOR_MAP = '\n'.join([
    '########',
    '#S..#..#',
    '#...1.G#',
    '#a..#..#',
    '########',
]) + '\n'

# The curriculum derived from any map, and the generated suite maps.
DERIVED = REPO_ROOT / 'config' / 'curriculum' / 'derived.yaml'
SUITE = REPO_ROOT / 'config' / 'maps' / 'suite'

# Two doors in series, each button before its door (a small prospective run's map).
SERIES_MAP = '\n'.join([
    '#############',
    '#S...#...#..#',
    '#....1...2.G#',
    '#....#...#..#',
    '#a..b#...#..#',
    '#############',
]) + '\n'

# A short curriculum for SERIES_MAP.
CURRICULUM_YAML = """\
name: small
episodes: 500
advance: {window: 20}
defaults: {min_episodes: 40, max_episodes: 300}
stages:
  - {name: all_open, buttons_live: false}
  - {name: close_door_1, closed: [1]}
  - {name: close_door_2, closed: [2]}
  - {name: random, p_closed: 0.5}
"""

# Nine doors in a row, their buttons below: door masks beyond a byte.
NINE_DOOR_MAP = '\n'.join([
    '###############',
    '#S123456789..G#',
    '#abcdefghi....#',
    '###############',
]) + '\n'


@pytest.fixture(scope='session')
def paper_map_path() -> Path:
    return PAPER_MAP


@pytest.fixture(scope='session')
def paper_map() -> GridMap:
    return load_map(PAPER_MAP)


@pytest.fixture(scope='session')
def tiny_map() -> GridMap:
    return parse_map(TINY_MAP, name='tiny.txt')


@pytest.fixture(scope='session')
def door_map() -> GridMap:
    return parse_map(DOOR_MAP, name='door.txt')


@pytest.fixture(scope='session')
def cfg() -> LearningConfig:
    """The shipped learning parameters (the paper's)."""
    return load_learning_config(LEARNING_YAML)


@pytest.fixture(scope='session')
def small_door_world(cfg: LearningConfig) -> tuple:
    """DOOR_MAP with a 300-step cap and a two-stage curriculum of 250 episodes (all open, then
    door 1 closed): a short prospective trial with one repair."""
    import dataclasses
    from prospective_repair.core.curriculum import parse_curriculum
    gmap = parse_map(DOOR_MAP, 'door.txt')
    c = dataclasses.replace(cfg, world=dataclasses.replace(cfg.world, step_cap=300))
    cur = parse_curriculum({'episodes': 250, 'advance': {'window': 20},
                            'defaults': {'min_episodes': 40, 'max_episodes': 150},
                            'stages': [{'name': 'all_open', 'buttons_live': False},
                                       {'name': 'close_door_1', 'closed': [1]}]},
                           gmap, 'small')
    return gmap, c, cur


@pytest.fixture
def write_file(tmp_path: Path) -> Callable[[str, str | bytes], Path]:
    """Write text (or bytes) to ``tmp_path / name`` and return the path."""

    def write(name: str, content: str | bytes) -> Path:
        path = tmp_path / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, encoding='utf-8')
        return path

    return write


@pytest.fixture
def captured(monkeypatch) -> list:
    """The figures the plotting code would save, kept open for inspection."""
    from prospective_repair.core import plots, prospective_figures
    figs = []

    def keep(fig, png):
        fig.canvas.draw()
        figs.append(fig)

    monkeypatch.setattr(plots, '_save', keep)
    monkeypatch.setattr(prospective_figures, '_save', keep)
    return figs


# -- the ROS tests' fixtures (their plain helpers are in ros_support.py) ------------------------
@pytest.fixture
def small_inputs(tmp_path: Path) -> dict[str, Path]:
    """The two-door map, a short curriculum, and the shipped learning.yaml with a 300-step cap."""
    (tmp_path / 'two_doors.txt').write_text(TWO_DOOR_MAP, encoding='utf-8')
    (tmp_path / 'short.yaml').write_text(yaml.safe_dump(SHORT_CURRICULUM), encoding='utf-8')
    learning = yaml.safe_load(LEARNING_YAML.read_text(encoding='utf-8'))
    learning['world']['step_cap'] = 300
    (tmp_path / 'learning.yaml').write_text(yaml.safe_dump(learning), encoding='utf-8')
    return {'map': tmp_path / 'two_doors.txt', 'curriculum': tmp_path / 'short.yaml',
            'learning': tmp_path / 'learning.yaml', 'out': tmp_path / 'out'}


@pytest.fixture
def procs():
    """Processes a test starts, each stopped by its pid at the end (also when the test fails)."""
    from ros_support import Processes
    ps = Processes()
    try:
        yield ps
    finally:
        ps.stop_all()


@pytest.fixture
def domain():
    """A reserved ROS_DOMAIN_ID, held for the test."""
    from prospective_repair.cli.domains import reserve_domain_id
    i, fd = reserve_domain_id()
    try:
        yield i
    finally:
        os.close(fd)


@pytest.fixture
def ros(monkeypatch):
    """A private Context on a reserved domain with localhost discovery (``ros_support.Ros``)."""
    from ros_support import Ros
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    r = Ros()
    try:
        yield r
    finally:
        r.close()


@pytest.fixture
def map_file(tmp_path: Path) -> Path:
    """The two-door map in ``tmp_path``."""
    path = tmp_path / 'two_doors.txt'
    path.write_text(TWO_DOOR_MAP, encoding='utf-8')
    return path


def as_from_a_terminal() -> None:
    """In the child before it starts: SIGINT as a terminal leaves it, not ignored. (A suite
    started in the background by a shell without job control, `bash -c '... &'` or a CI step,
    hands its children SIGINT ignored; a program, and a bash trap, cannot take back a signal
    ignored when it started.)"""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
