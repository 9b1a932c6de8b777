"""core.sweep and core.sweep_store without Ray: the sweep file, its cells, a cell's result
against prospective-experiment's trial, and the folder (record, table, resume)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import yaml

from conftest import DOOR_MAP
from prospective_repair.core.config import ConfigError
from prospective_repair.core.experiment import Experiment, run_experiment, summarize
from prospective_repair.core.gridmap import MapError, parse_map
from prospective_repair.cli.sweep import other_code_warning
from prospective_repair.core.sweep import (cell_modules, code_digest, failed, load_sweep,
                                           run_cell, trial_digest)
from prospective_repair.core.sweep_store import read_table, row, ROW_COLUMNS, SweepStore
from sweep_support import without_wall, write_sweep


def edit(path, **changes):
    doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    for k, v in changes.items():
        if v is None:
            doc.pop(k, None)
        else:
            doc[k] = v
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding='utf-8')
    return path


def flat_store(tmp_path, finish: bool = False) -> tuple[Path, SweepStore, list]:
    """A one-trial flat-full sweep of the test maps, its store opened: (sweep file, store,
    cells); with ``finish``, every cell run and recorded."""
    path = write_sweep(tmp_path / 'in', trials=1, methods=('flat-full',))
    store = SweepStore(tmp_path / 'out', load_sweep(path))
    cells = store.open()
    if finish:
        for cell in cells:
            store.record(cell, run_cell(cell))
    return path, store, cells


def test_a_sweep_lists_every_cell_in_map_method_trial_order(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path, trials=2))
    assert [m.name for m in sweep.maps] == ['door', 'series', 'gen']
    assert [(m.doors, m.depth) for m in sweep.maps] == [(1, 0), (2, 0), (1, 0)]
    cells = sweep.cells()
    assert [c.key for c in cells[:4]] == [('door', 'prospective', 0), ('door', 'prospective', 1),
                                          ('door', 'flat-full', 0), ('door', 'flat-full', 1)]
    assert len(cells) == 3 * 2 * 2
    assert {c.episodes for c in cells if c.method == 'prospective'} == {400}
    assert 'prospective-worlds generate --seed 5' in sweep.maps[2].source


def test_trials_may_be_given_per_method(tmp_path):
    sweep = load_sweep(edit(write_sweep(tmp_path), trials={'flat-full': 1, 'prospective': 3}))
    assert sweep.trials == {'prospective': 3, 'flat-full': 1}
    assert [c.key for c in sweep.cells()[:4]] == [
        ('door', 'prospective', 0), ('door', 'prospective', 1), ('door', 'prospective', 2),
        ('door', 'flat-full', 0)]
    assert len(sweep.cells()) == 3 * 4
    assert sweep.to_json()['trials'] == {'prospective': 3, 'flat-full': 1}


def test_globs_seed_lists_and_default_budgets(tmp_path):
    path = write_sweep(tmp_path)
    edit(path, episodes=None, maps=['*.txt', {'name': 'g', 'seeds': [1, 2], 'generate': {
        'width': 12, 'height': 8, 'rooms': 3, 'doors': 1}}])
    sweep = load_sweep(path)
    assert [m.name for m in sweep.maps] == ['door', 'series', 'g_s1', 'g_s2']
    assert sweep.maps[2].text != sweep.maps[3].text
    budgets = {(c.map.name, c.method): c.episodes for c in sweep.cells()}
    assert budgets['door', 'flat-full'] == 30000  # prospective-experiment's defaults
    assert budgets['door', 'prospective'] == 2000  # the derived curriculum's budget


def test_overrides_change_the_learning_parameters_and_the_fingerprint(tmp_path):
    path = write_sweep(tmp_path)
    before = load_sweep(path).cells()
    edit(path, overrides={'evaluation': {'episodes_per_config': 2}})
    after = load_sweep(path).cells()
    assert after[0].cfg.evaluation.episodes_per_config == 2
    assert after[0].cfg.q_learning == before[0].cfg.q_learning
    assert all(a.fingerprint != b.fingerprint for a, b in zip(after, before))
    assert [c.fingerprint for c in load_sweep(path).cells()] == [c.fingerprint for c in after]


def test_a_cell_is_fingerprinted_on_the_sections_of_the_learning_file_its_method_reads(tmp_path):
    path = write_sweep(tmp_path)
    before = {c.key: c.fingerprint for c in load_sweep(path).cells()}
    edit(path, overrides={'repair': {'button_cost': 0.05}})
    after = {c.key: c.fingerprint for c in load_sweep(path).cells()}
    changed = {key[1] for key in before if before[key] != after[key]}
    assert changed == {'prospective'}  # flat-full reads no repair parameter
    edit(path, overrides={'q_learning': {'alpha': 0.2}})
    again = {c.key: c.fingerprint for c in load_sweep(path).cells()}
    assert all(again[key] != after[key] for key in after)


@pytest.mark.parametrize('change, words', [
    ({'trials': 0}, ['sweep.yaml.trials', 'outside']),
    ({'trials': {'prospective': 2, 'flat-paper': 1}}, ['trials', "'flat-paper' is not one of"]),
    ({'trials': {'prospective': 2}}, ['trials', "no count for 'flat-full'"]),
    ({'trials': {'prospective': 2, 'flat-full': 'x'}}, ['sweep.yaml.trials.flat-full']),
    ({'methods': ['prospective', 'flat-fast']}, ['methods[1]', "'flat-fast'", 'flat-full']),
    ({'colour': 'red'}, ["unknown key 'colour'"]),
    ({'maps': None}, ["missing key 'maps'"]),
    ({'maps': ['nothing_*.txt']}, ['maps[0]', "no file matches 'nothing_*.txt'"]),
    ({'maps': ['door.txt', {'file': 'door.txt'}]}, ['maps[1]', "'door'", 'maps[0]']),
    ({'maps': [{'seed': 1, 'generate': {'doors': 1}}]}, ['maps[0].name', 'needs a name']),
    ({'maps': [{'name': 'g', 'seed': 1, 'generate': {'doors': 12}}]}, ['maps[0].generate',
                                                                       'doors']),
    ({'maps': [{'name': 'g', 'generate': {'doors': 1}}]}, ['maps[0]', 'seed or seeds']),
    ({'episodes': {'flat-paper': 10}}, ["'flat-paper' is not one of"]),
    ({'episodes': {'prospective': 0}}, ['episodes.prospective']),
    ({'overrides': {'q_learning': {'alpha': 2}}}, ['overrides', 'q_learning.alpha']),
    ({'overrides': {'q_learning': {'alfa': 0.1}}}, ['overrides', "'alfa'"]),
    ({'learning': 'missing.yaml'}, ['sweep.yaml.learning', 'no such file']),
    ({'overrides': {'world': 3}}, ['overrides', 'world']),
    ({'methods': [['prospective']]}, ['methods[0]', 'unknown method']),
    ({'maps': [{'file': 'door.txt', 'seed': 3}]}, ['maps[0]', 'generate entries']),
    ({'maps': ['missing.txt']}, ['maps[0]', 'no such file']),
])
def test_a_bad_sweep_file_is_refused_naming_the_entry(tmp_path, change, words):
    path = edit(write_sweep(tmp_path), **change)
    with pytest.raises(ConfigError) as err:
        load_sweep(path)
    for w in words:
        assert w in str(err.value)


def test_a_learning_file_section_that_is_not_a_mapping_is_refused(tmp_path):
    path = write_sweep(tmp_path)
    (tmp_path / 'l.yaml').write_text('repair: 5\n', encoding='utf-8')
    edit(path, learning='l.yaml', overrides={'repair': {'rounds': 7}})
    with pytest.raises(ConfigError) as err:
        load_sweep(path)
    assert 'l.yaml.repair' in str(err.value)


def test_a_folder_with_glob_characters_still_globs(tmp_path):
    folder = tmp_path / 'runs [2026]'
    path = write_sweep(folder, maps=['*.txt'])
    assert [m.name for m in load_sweep(path).maps] == ['door', 'series']


def test_a_broken_map_is_refused_with_its_line_and_column(tmp_path):
    path = write_sweep(tmp_path)
    (tmp_path / 'door.txt').write_text(DOOR_MAP.replace('S', 'X'), encoding='utf-8')
    with pytest.raises(MapError) as err:
        load_sweep(path)
    assert 'door.txt:2:' in str(err.value)


def test_a_curriculum_that_does_not_fit_a_map_is_refused(tmp_path):
    path = write_sweep(tmp_path)
    (tmp_path / 'c.yaml').write_text('episodes: 100\nstages: [{name: s, closed: [7]}]\n',
                                     encoding='utf-8')
    edit(path, curriculum='c.yaml')
    with pytest.raises(ConfigError) as err:
        load_sweep(path)
    assert 'maps[0] (door)' in str(err.value) and "door '7'" in str(err.value)


def test_a_cell_is_prospective_experiments_trial_of_the_same_index(tmp_path):
    """The determinism the sweep promises: cell (map, method, trial i) gives the arrays of
    trial i of prospective-experiment with the same seed, whatever else runs."""
    sweep = load_sweep(write_sweep(tmp_path, trials=2))
    for cell in [c for c in sweep.cells() if c.map.name == 'series' and c.trial == 1]:
        doc = run_cell(cell)
        assert doc['status'] == 'ok', doc.get('traceback')
        gmap = parse_map(cell.map.text, 'series')
        extra = {}
        if cell.method == 'prospective':
            from prospective_repair.core.curriculum import load_curriculum
            extra['curriculum'] = load_curriculum(cell.map.curriculum_path, gmap)
        exp = Experiment(cell.method, gmap, cell.cfg, trials=2, episodes=cell.episodes,
                         seed=cell.seed, map_path='series', extra=extra)
        result = run_experiment(exp, workers=1, show_progress=False)
        assert doc['digest'] == trial_digest(result.trials[1]) != trial_digest(result.trials[0])
        one = dataclasses.replace(result, trials=[result.trials[1]],
                                  experiment=dataclasses.replace(exp, trials=1))
        expected = summarize(one)
        assert doc['summary']['convergence'] == expected['convergence']
        assert doc['summary']['final_evaluation'] == expected['final_evaluation']
        r = row(cell, doc)
        assert set(r) == set(ROW_COLUMNS)
        assert r['episodes_to_convergence'] == expected['convergence']['episodes_per_trial'][0]


def test_a_learner_error_is_a_failed_cell_not_an_exception(tmp_path):
    cell = load_sweep(write_sweep(tmp_path)).cells()[0]
    broken = dataclasses.replace(cell, map=dataclasses.replace(
        cell.map, curriculum_text='episodes: 100\nstages: 3\n'))
    doc = run_cell(broken)
    assert doc['status'] == 'failed'
    assert 'ConfigError' in doc['error'] and 'stages' in doc['error']
    assert 'Traceback' in doc['traceback']
    r = row(broken, doc)
    assert r['status'] == 'failed' and r['converged'] is None and 'stages' in r['error']


def test_the_store_records_cells_skips_them_on_resume_and_runs_only_what_changed(tmp_path):
    path = write_sweep(tmp_path / 'in', trials=1, methods=('flat-full',))
    store = SweepStore(tmp_path / 'out', load_sweep(path))
    todo = store.open()
    assert len(todo) == 3
    for cell in todo[:2]:  # a run that stopped after two cells
        store.record(cell, run_cell(cell))
    store.write_table()
    first = read_table(tmp_path / 'out')
    assert [(r['map'], r['trial']) for r in first] == [('door', 0), ('series', 0)]

    again = SweepStore(tmp_path / 'out', load_sweep(path))
    todo = again.open()
    assert [c.key for c in todo] == [('gen', 'flat-full', 0)]
    again.record(todo[0], run_cell(todo[0]))
    again.write_table()
    rows = read_table(tmp_path / 'out')
    assert without_wall(rows[:2]) == without_wall(first) and len(rows) == 3

    edit(path, trials=2)  # a changed sweep: only the new trials run
    more = SweepStore(tmp_path / 'out', load_sweep(path))
    assert sorted(c.key for c in more.open()) == [(m, 'flat-full', 1)
                                                  for m in ('door', 'gen', 'series')]
    more.write_table()
    assert len(read_table(tmp_path / 'out')) == 3  # no duplicates; trial 1 not run yet

    edit(path, episodes={'flat-full': 1000}, trials=1)  # new inputs: every cell again
    assert len(SweepStore(tmp_path / 'out', load_sweep(path)).open()) == 3


def test_an_unreadable_or_failed_cell_file_runs_the_cell_again(tmp_path):
    path, store, cells = flat_store(tmp_path, finish=True)
    store.path(cells[0]).write_text('{"cell": ', encoding='utf-8')  # torn by hand
    doc = json.loads(store.path(cells[1]).read_text(encoding='utf-8'))
    doc['row']['status'] = 'failed'
    store.path(cells[1]).write_text(json.dumps(doc), encoding='utf-8')
    again = SweepStore(tmp_path / 'out', load_sweep(path))
    assert [c.key for c in again.open()] == [cells[0].key, cells[1].key]


def test_a_cell_file_of_another_cell_is_not_taken_for_it(tmp_path):
    path, store, cells = flat_store(tmp_path)
    store.record(cells[0], run_cell(cells[0]))
    doc = json.loads(store.path(cells[0]).read_text(encoding='utf-8'))
    doc['map'] = 'Door'  # what a case-insensitive file system could hand back
    store.path(cells[0]).write_text(json.dumps(doc), encoding='utf-8')
    assert cells[0] in SweepStore(tmp_path / 'out', load_sweep(path)).open()


def test_a_result_that_cannot_be_recorded_is_a_failed_cell(tmp_path):
    path = write_sweep(tmp_path / 'in', trials=1, methods=('flat-full',))
    store = SweepStore(tmp_path / 'out', load_sweep(path))
    cell = store.open()[0]
    doc = run_cell(cell)
    doc['summary']['final_mean_reward'] = float('nan')  # not JSON
    r = store.record(cell, doc)
    assert r['status'] == 'failed' and 'could not be recorded' in r['error']
    assert json.loads(store.path(cell).read_text(encoding='utf-8'))['row'] == r


def test_the_record_of_the_sweep_names_every_budget(tmp_path):
    path = write_sweep(tmp_path / 'in', trials=1)
    edit(path, episodes={'flat-full': 1000})
    store = SweepStore(tmp_path / 'out', load_sweep(path))
    store.open()
    doc = json.loads((tmp_path / 'out' / 'sweep.json').read_text(encoding='utf-8'))
    assert doc['maps'][0]['episodes'] == {'prospective': 2000, 'flat-full': 1000}


def test_out_must_be_a_folder(tmp_path):
    path = write_sweep(tmp_path / 'in')
    (tmp_path / 'file').write_text('x', encoding='utf-8')
    with pytest.raises(ValueError, match='not a folder'):
        SweepStore(tmp_path / 'file', load_sweep(path))


def test_a_finished_cell_of_other_code_runs_again_unless_any_code_is_reused(tmp_path):
    path, store, cells = flat_store(tmp_path, finish=True)
    store.write_table()
    assert {r['code'] for r in read_table(tmp_path / 'out')} == {code_digest('flat-full')}
    doc = json.loads(store.path(cells[1]).read_text(encoding='utf-8'))
    doc['code'] = doc['row']['code'] = '0123456789abcdef'  # what an edit of the learner ran
    store.path(cells[1]).write_text(json.dumps(doc), encoding='utf-8')
    old = json.loads(store.path(cells[2]).read_text(encoding='utf-8'))
    del old['code'], old['row']['code']  # a file written before the code digest
    store.path(cells[2]).write_text(json.dumps(old), encoding='utf-8')

    again = SweepStore(tmp_path / 'out', load_sweep(path))
    assert [c.key for c in again.open()] == [cells[1].key, cells[2].key]
    assert again.other_code == 2
    again.write_table()
    assert [r['map'] for r in read_table(tmp_path / 'out')] == [cells[0].map.name]

    kept = SweepStore(tmp_path / 'out', load_sweep(path), reuse_any_code=True)
    assert kept.open() == [] and kept.other_code == 0
    kept.write_table()
    assert [r['code'] for r in read_table(tmp_path / 'out')] == [code_digest('flat-full'),
                                                                 '0123456789abcdef', None]


def test_the_code_digest_changes_with_the_source_its_method_can_run(tmp_path, monkeypatch):
    import prospective_repair.core.sweep as sweep_module
    first = {m: code_digest(m) for m in ('prospective', 'flat-full')}
    assert first['prospective'] != first['flat-full']
    copy = tmp_path / 'core'
    for src in Path(sweep_module.__file__).parent.rglob('*.py'):
        dest = copy / src.relative_to(Path(sweep_module.__file__).parent)
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_bytes(src.read_bytes())
    monkeypatch.setattr(sweep_module, '__file__', str(copy / 'sweep.py'))

    def digests_after(edit_of):
        code_digest.cache_clear()
        if edit_of is not None:
            path = copy / edit_of
            path.write_text(path.read_text(encoding='utf-8') + '\n# an edit\n', encoding='utf-8')
        return {m: code_digest(m) for m in first}

    try:
        assert digests_after(None) == first  # the same source elsewhere: the same code
        learner = digests_after('repair/learner.py')  # the repair: prospective's cells only
        assert learner['flat-full'] == first['flat-full']
        assert learner['prospective'] != first['prospective']
        assert digests_after('textbook.py') == learner  # no cell runs the speed baseline
        rules = digests_after('rules.py')  # a rule every learner follows
        assert all(rules[m] != learner[m] for m in first)
    finally:
        code_digest.cache_clear()


def test_a_cell_can_run_each_module_that_its_method_imports():
    import prospective_repair.core.sweep as sweep_module
    root = Path(sweep_module.__file__).resolve().parent
    flat = {p.relative_to(root).as_posix() for p in cell_modules('flat-full', root)}
    prospective = {p.relative_to(root).as_posix() for p in cell_modules('prospective', root)}
    assert {'flat.py', 'kernel.py', 'rules.py', 'experiment.py', 'methods.py'} <= flat
    assert not any(p.startswith('repair/') or p in ('prospective.py', 'executor.py')
                   for p in flat)
    assert flat < prospective
    assert {'prospective.py', 'executor.py', 'repair/__init__.py', 'repair/classifier.py',
            'repair/learner.py', 'draws.py'} <= prospective
    assert 'textbook.py' not in prospective and 'sweep_store.py' not in prospective
    assert 'prospective_figures.py' not in prospective  # (figures: not drawn in a cell)


def test_the_walk_follows_every_form_of_import_of_the_package(tmp_path):
    from prospective_repair.core import sweep as sweep_module
    core = tmp_path / 'core'
    (core / 'pkg').mkdir(parents=True)
    for name in ('a.py', 'b.py', 'c.py', 'e.py', 'f.py', 'unused.py', 'pkg/__init__.py',
                 'pkg/m.py'):
        (core / name).write_text('', encoding='utf-8')
    (core / 'x.py').write_text(
        'import os\nimport prospective_repair.core.a\nfrom prospective_repair.core import b\n'
        'from . import c\nfrom .f import name\ndef later():\n    from .pkg import m\n'
        '    from prospective_repair.core.e import thing\n', encoding='utf-8')
    found = sweep_module._imported(core / 'x.py', core.resolve())
    assert sorted(p.relative_to(core.resolve()).as_posix() for p in set(found)) == [
        'a.py', 'b.py', 'c.py', 'e.py', 'f.py', 'pkg/__init__.py', 'pkg/m.py']


def test_a_method_whose_trial_the_digest_cannot_follow_is_refused(monkeypatch):
    import prospective_repair.core.sweep as sweep_module
    from prospective_repair.core.methods import Method
    root = Path(sweep_module.__file__).resolve().parent
    monkeypatch.setattr(sweep_module, 'get_method', lambda name: Method(name, len))
    with pytest.raises(ValueError, match="method 'mine': len is defined in builtins"):
        cell_modules('mine', root)


def test_a_worker_with_other_code_is_named_once_per_host_and_code(tmp_path):
    path = write_sweep(tmp_path / 'in', trials=1, methods=('flat-full',))
    cells = load_sweep(path).cells()
    named: set = set()
    code = code_digest('flat-full')
    mine = {'status': 'ok', 'host': 'a', 'code': code}
    theirs = {'status': 'ok', 'host': 'b', 'code': 'ffff'}
    assert other_code_warning(cells[0], mine, code, named) is None
    warning = other_code_warning(cells[0], theirs, code, named)
    assert 'door/flat-full/trial 0 ran on b with other code (ffff' in warning
    assert other_code_warning(cells[1], theirs, code, named) is None
    assert other_code_warning(cells[1], failed('lost'), code, named) is None
