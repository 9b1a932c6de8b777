"""The method registry (``core/methods.py``): every registered method runs a short trial and
writes its files, an unknown name is refused naming the known ones, and core's imports run one
way (no circle between the batch runner and a learner, no import that may silently fail), and a
method reads no section of the learning file that its record does not name."""

from __future__ import annotations

import ast
import dataclasses
import json

import numpy as np
import pytest

from prospective_repair.core import methods
from prospective_repair.core.config import LEARNING_SECTIONS, LearningConfig
from prospective_repair.core.experiment import (Experiment, run_experiment, run_one_trial,
                                                write_results)
from prospective_repair.core.gridmap import parse_map
from prospective_repair.core.flat import FLAT_ENCODING

from conftest import DOOR_MAP, REPO_ROOT

CORE = REPO_ROOT / 'src' / 'prospective_repair' / 'prospective_repair' / 'core'
# What each method writes beside curves.npz and summary.json (and its figures, if it draws any).
EXTRA_FILES = {'prospective': {'repairs.json', 'schema_trial0.npz', 'figure4_prospective.png',
                               'figure5_general_policy.png', 'figure6_compensatory_paths.png'}}


def test_registry_lists_every_method():
    assert list(methods.METHODS) == [*FLAT_ENCODING, 'prospective']
    for name, m in methods.METHODS.items():
        assert m.name == name and callable(m.run_trial)
    with pytest.raises(TypeError):
        methods.METHODS['other'] = methods.METHODS['prospective']  # read-only
    with pytest.raises(dataclasses.FrozenInstanceError):
        methods.METHODS['prospective'].curriculum = False


@pytest.fixture(scope='module')
def door_world(small_door_world):
    return small_door_world


@pytest.mark.parametrize('name', list(methods.METHODS))
def test_each_method_runs_a_trial_and_writes_its_files(door_world, tmp_path, name):
    gmap, c, cur = door_world
    method = methods.get_method(name)
    extra = {'curriculum': cur} if method.curriculum else {}
    episodes = cur.episodes if method.curriculum else 60
    exp = Experiment(method=name, gmap=gmap, cfg=c, trials=1, episodes=episodes, seed=1,
                     map_path=str(tmp_path / 'door.txt'), extra=extra)
    (tmp_path / 'door.txt').write_text(DOOR_MAP, encoding='utf-8')  # the figures read the map
    result = run_experiment(exp, workers=1, show_progress=False)
    out = tmp_path / 'out'
    summary = write_results(result, out)
    if method.draw_figures is not None:
        method.draw_figures(out)
    assert {p.name for p in out.iterdir()} == {'curves.npz', 'summary.json',
                                               *EXTRA_FILES.get(name, ())}
    saved = json.loads((out / 'summary.json').read_text(encoding='utf-8'))
    assert saved.keys() == summary.keys()  # (tuples come back as lists)
    assert saved['method'] == name and saved['trials'] == 1
    with np.load(out / 'curves.npz') as data:
        assert data['reward'].shape == (1, episodes)
    if method.curriculum:
        assert saved['stages'] == ['all_open', 'close_door_1']  # its summarize_extra ran


def test_unknown_method_is_refused_naming_the_known_ones(door_world):
    with pytest.raises(ValueError) as err:
        methods.get_method('flat-nope')
    assert "unknown method 'flat-nope'" in str(err.value)
    assert all(name in str(err.value) for name in methods.METHODS)
    gmap, c, _ = door_world
    exp = Experiment(method='flat-nope', gmap=gmap, cfg=c, trials=1, episodes=5, seed=0,
                     map_path='door.txt')
    with pytest.raises(ValueError, match=r"unknown method 'flat-nope' \(known: flat-paper, "):
        run_experiment(exp, workers=1, show_progress=False)


def _core_imports() -> dict[str, set[str]]:
    """Each core module -> the core modules it imports, at the top or inside a function."""
    graph = {}
    for path in sorted(CORE.glob('*.py')):
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                deps.update([node.module.split('.')[0]] if node.module else
                            [a.name for a in node.names])
            elif isinstance(node, ast.ImportFrom) and (node.module or '').startswith(
                    'prospective_repair.core.'):
                deps.add(node.module.split('.')[2])
        graph[path.stem] = deps
    return graph


def test_core_imports_have_no_circle():
    graph = _core_imports()
    assert {'experiment', 'methods', 'prospective', 'results'} <= graph.keys()
    assert 'experiment' not in graph['prospective'] and 'experiment' not in graph['flat']
    assert 'methods' in graph['experiment'] and 'prospective' not in graph['experiment']
    done: set[str] = set()

    def visit(module: str, path: tuple[str, ...]) -> None:
        assert module not in path, f'import circle: {" -> ".join([*path, module])}'
        if module in done:
            return
        for dep in graph.get(module, ()):
            visit(dep, (*path, module))
        done.add(module)

    for module in graph:
        visit(module, ())


def test_core_has_no_import_that_may_silently_fail():
    """An ``except ImportError`` around a method's module once dropped the method quietly."""
    for path in CORE.glob('*.py'):
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
            if isinstance(node, ast.ExceptHandler) and node.type is not None:
                names = {n.id for n in ast.walk(node.type) if isinstance(n, ast.Name)}
                assert not names & {'ImportError', 'ModuleNotFoundError'}, path.name


def test_cli_offers_the_registered_methods():
    from prospective_repair.cli import experiment as cli
    action = next(a for a in cli.build_parser()._actions if a.dest == 'method')
    assert sorted(action.choices) == sorted(methods.METHODS)


class Unreadable:
    """A section of the learning file that a method does not declare it reads."""

    def __init__(self, name):
        self.name = name

    def __getattr__(self, attr):
        raise AssertionError(f'the trial read {self.name}.{attr}, which its method does not '
                             'declare in Method.reads')


@pytest.mark.parametrize('method', [name for name, m in methods.METHODS.items()
                                    if m.reads != LEARNING_SECTIONS])
def test_a_method_reads_only_the_sections_of_the_learning_file_it_declares(method):
    cfg = LearningConfig()
    for section in set(LEARNING_SECTIONS) - set(methods.METHODS[method].reads):
        object.__setattr__(cfg, section, Unreadable(section))  # (frozen: set as its __init__ does)
    exp = Experiment(method=method, gmap=parse_map(DOOR_MAP), cfg=cfg, trials=1, episodes=60,
                     seed=3, map_path='door.txt')
    trial = run_one_trial(exp, 0)
    assert len(trial['steps']) == 60
