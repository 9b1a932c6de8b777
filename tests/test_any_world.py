"""Prospective repair on maps it was never tuned to: the curriculum derived from the map
(``core/curriculum.py``), the learner on generated suite maps with no curriculum given, and the
common convergence measure (``core/measures.py``, ``oracle.exploring_optimal_steps``)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from prospective_repair.core import measures
from prospective_repair.core.curriculum import door_lessons, load_curriculum
from prospective_repair.core.gridmap import load_map, parse_map
from prospective_repair.core.oracle import exploring_optimal_steps, optimal_steps
from prospective_repair.core.prospective import run_prospective_trial

from conftest import REPO_ROOT

DERIVED = REPO_ROOT / 'config' / 'curriculum' / 'derived.yaml'
SUITE = REPO_ROOT / 'config' / 'maps' / 'suite'

# Door 2 cuts the path; door 1 guards the room of button b (a nested lesson); door 3 closes a
# dead end (it never matters).
NESTED_MAP = '\n'.join([
    '#############',
    '#S....2..G..#',
    '#.....#.....#',
    '#a....#.....#',
    '###1####3####',
    '#..b####.c..#',
    '#############',
]) + '\n'


# --- the derived curriculum ------------------------------------------------------------------

def test_derived_curriculum_of_the_paper_map_is_the_papers(paper_map):
    derived = load_curriculum(DERIVED, paper_map)
    paper = load_curriculum(REPO_ROOT / 'config' / 'curriculum' / 'paper.yaml', paper_map)
    assert derived.stages == paper.stages
    assert (derived.rule, derived.episodes) == (paper.rule, paper.episodes)


def test_derived_lessons_order_path_doors_then_nested_then_never():
    gmap = parse_map(NESTED_MAP, 'nested.txt')
    lessons = door_lessons(gmap)
    assert [(x.door, x.context, x.depth) for x in lessons] == [
        ('2', (), 0), ('1', ('2',), 1), ('3', (), None)]
    cur = load_curriculum(DERIVED, gmap)
    assert [(s.name, s.closed) for s in cur.stages] == [
        ('all_open', ()), ('close_door_2', (1,)), ('close_doors_2_1', (0, 1)),
        ('close_door_3', (2,)), ('random', ())]
    assert not cur.stages[0].buttons_live and cur.stages[0].require_event
    assert cur.stages[-1].p_closed == 0.5 and cur.episodes == 2000


def test_auto_budget_grows_beyond_six_doors():
    nine = load_map(SUITE / 'd9_nested.txt')
    assert load_curriculum(DERIVED, nine).episodes == 2000 + 3 * 300


# --- the common convergence measure ------------------------------------------------------------

CORRIDOR = '#######\n#S...G#\n#######\n'


def test_exploring_optimum_without_exploration_is_the_optimum(paper_map):
    np.testing.assert_allclose(exploring_optimal_steps(paper_map, 0.0), optimal_steps(paper_map))


def corridor_walk(epsilon: float) -> float:
    """The expected steps from x = 1 to the goal at x = 5 of the corridor, written out: at the
    start, right moves (optimal) and the other three actions bump; inside, up and down bump."""
    right = 1 - epsilon + epsilon / 4
    a = np.zeros((4, 4))
    b = np.ones(4)
    for i in range(4):  # unknowns E1..E4 (E5 = 0 at the goal)
        a[i, i] = 1.0
        if i == 0:
            a[0, 0] -= 1 - right
        else:
            a[i, i] -= epsilon / 2
            a[i, i - 1] -= epsilon / 4
        if i < 3:
            a[i, i + 1] -= right
    return float(np.linalg.solve(a, b)[0])


@pytest.mark.parametrize('epsilon', [1.0, 0.5, 0.1])
def test_exploring_optimum_of_a_corridor(epsilon):
    """Four cells to the goal, walls bouncing the robot back: the policy evaluation equals the
    same expectation written out by hand."""
    gmap = parse_map(CORRIDOR, 'corridor.txt')
    assert exploring_optimal_steps(gmap, epsilon)[0] == pytest.approx(corridor_walk(epsilon))
    assert 4 < corridor_walk(0.1) < 5


def test_efficiency_and_per_trial_convergence():
    ref = np.full(300, 10.0)
    steps = np.concatenate([np.full(100, 40), np.full(200, 11)])
    success = np.ones(300, bool)
    eff = measures.efficiency(steps, success, ref)
    assert eff[0] == pytest.approx(0.25) and eff[-1] == pytest.approx(10 / 11)
    # The 100-episode moving average passes 0.8 part of the way into the second part.
    e = measures.trial_convergence(eff)
    assert 150 < e < 200
    assert (measures.moving_average(eff, 100)[e:] >= 0.8).all()
    # A failure scores 0 but moves the average by at most 1/100; one that ends a run below the
    # level means never.
    eff2 = eff.copy()
    eff2[250] = 0.0
    assert measures.trial_convergence(eff2) == e
    assert measures.trial_convergence(np.full(50, 0.5)) is None
    # Unsolvable configurations are left out of the average.
    assert np.isnan(measures.efficiency([5], [False], [np.inf]))[0]
    # A greedy episode shorter than the exploring optimum scores 1, not more: it cannot make up
    # for the episodes that missed the level.
    assert measures.efficiency([8], [True], [10.0])[0] == 1.0


def test_convergence_summary_median_and_never():
    eff = np.stack([np.concatenate([np.zeros(10), np.ones(200)]),
                    np.concatenate([np.zeros(30), np.ones(180)]),
                    np.zeros(210)])
    steps = np.full((3, 210), 7)
    cv = measures.convergence_summary(eff, steps)
    assert cv['episodes_per_trial'][2] is None and cv['converged_trials'] == 2
    assert cv['episodes']['median'] == cv['episodes_per_trial'][1]
    assert cv['agent_steps_per_trial'][0] == 7 * cv['episodes_per_trial'][0]


# --- the learner on generated worlds, no curriculum given ----------------------------------------

@pytest.mark.parametrize('name', ['d1_side_room', 'd2_series', 'd2_nested', 'd3_nested_near',
                                  'd3_depth2'])
def test_learner_on_suite_maps_with_the_derived_curriculum(cfg, name):
    """Generated worlds (a side room; two doors in series; a button behind another door; depth
    2): every door configuration solved greedily at close to the optimum, a nested contingency
    where the map has a nested door, and the common measure converged."""
    gmap = load_map(SUITE / f'{name}.txt')
    cur = load_curriculum(DERIVED, gmap)
    c = dataclasses.replace(cfg, world=dataclasses.replace(cfg.world, step_cap=500))
    result = run_prospective_trial('prospective', gmap, c, 0, 0, cur.episodes, curriculum=cur)
    d = result['details']
    assert d['curriculum_finished']
    opt = optimal_steps(gmap)
    ok = result['greedy_success']
    assert ok.all(), f'{name}: fails in configurations {np.nonzero(~ok)[0].tolist()}'
    assert result['greedy_steps'].mean() / opt.mean() <= 1.15
    depth = max((x.depth for x in door_lessons(gmap) if x.depth is not None), default=0)
    live = [x for x in d['learner']['contingencies'] if not x['retired']]
    if depth > 0:
        assert any(x['parent'] != -1 for x in live), 'no contingency of a compensatory policy'
    ref = exploring_optimal_steps(gmap, c.q_learning.epsilon, trapped=float(c.world.step_cap))
    inert = exploring_optimal_steps(gmap, c.q_learning.epsilon, False,
                                    trapped=float(c.world.step_cap))
    eff = measures.efficiency(result['steps'], result['success'],
                              np.where(result['buttons_live'], ref[result['mask']],
                                       inert[result['mask']]))
    converged = measures.trial_convergence(eff)
    assert converged is not None and converged < cur.episodes


# --- prospective-worlds report: the table of an any_world.sh run ---------------------------------

def test_report_tabulates_prospective_against_flat_full(tmp_path, capsys):
    """Two real runs on a suite map (few trials, short), then the report: one row with both
    methods' convergence and their ratio, a Markdown file and its JSON beside it; a folder
    without results is refused with exit 2."""
    from prospective_repair.cli import experiment, worlds
    m = SUITE / 'd1_side_room.txt'
    out = tmp_path / 'results'
    for method, episodes in (('prospective', None), ('flat-full', 3000)):
        argv = ['--method', method, '--trials', '2', '--map', str(m), '--workers', '1',
                '--out', str(out / 'd1_side_room' / method), '--quiet']
        if episodes:
            argv += ['--episodes', str(episodes)]
        assert experiment.main(argv) == 0
    capsys.readouterr()
    assert worlds.main(['report', str(out), '--out', str(tmp_path / 'table.md')]) == 0
    table = capsys.readouterr().out
    lines = table.splitlines()
    assert lines[0].startswith('| map | size | doors |') and len(lines) == 3
    row = [c.strip() for c in lines[2].strip('|').split('|')]
    assert row[0] == 'd1_side_room' and row[4] == '2'
    assert (tmp_path / 'table.md').read_text() == table
    (saved,) = json.loads((tmp_path / 'table.json').read_text())
    assert saved['map'] == 'd1_side_room' and saved['flat_full']['budget'] == 3000
    if saved['episodes']['median'] and saved['flat_full']['episodes']['median']:
        ratio = saved['flat_full']['episodes']['median'] / saved['episodes']['median']
        assert row[-2] == f'{ratio:.1f}'
    empty = tmp_path / 'empty'
    empty.mkdir()
    assert worlds.main(['report', str(empty)]) == 2
    assert 'no MAP/prospective/summary.json' in capsys.readouterr().err
