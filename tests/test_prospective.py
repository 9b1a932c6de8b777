"""Batch runs of prospective repair (``core/prospective.py`` and ``prospective-experiment
--method prospective``): a small map end to end through the command line, reproducibility, the
fast path's parity with the reference step, the dips finder, and a core free of rclpy."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
import subprocess

import numpy as np
import pytest

from prospective_repair.core import measures, prospective, repair
from prospective_repair.core.curriculum import door_lessons, load_curriculum
from prospective_repair.core.gridmap import load_map, parse_map
from prospective_repair.core.oracle import exploring_optimal_steps, optimal_steps
from prospective_repair.core.prospective import run_prospective_trial
from prospective_repair.core.repair import ProspectiveLearner
from prospective_repair.core.world import Percept

from conftest import CURRICULUM_YAML, DERIVED, PYTHON, REPO_ROOT, SERIES_MAP, SUITE


# Two doors in series on the start-goal path, both buttons off it in the start room.
STAGES = ['all_open', 'close_door_1', 'close_door_2', 'random']
PNGS = ['learning_curve.png', 'figure4_prospective.png', 'figure5_general_policy.png',
        'figure6_compensatory_paths.png']


def run_cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([PYTHON, '-m', 'prospective_repair.cli.experiment', *map(str, args)],
                          capture_output=True, text=True, timeout=180, cwd=REPO_ROOT)


# --- end to end through the command line ---------------------------------------------------------

@pytest.fixture(scope='module')
def cli_run(tmp_path_factory):
    base = tmp_path_factory.mktemp('prospective_cli')
    map_path = base / 'series.txt'
    map_path.write_text(SERIES_MAP, encoding='utf-8')
    cur_path = base / 'small.yaml'
    cur_path.write_text(CURRICULUM_YAML, encoding='utf-8')
    out = base / 'out'
    proc = run_cli('--method', 'prospective', '--map', map_path, '--curriculum', cur_path,
                   '--trials', '2', '--out', out, '--quiet')
    assert proc.returncode == 0, proc.stderr
    return {'out': out, 'map': map_path, 'curriculum': cur_path, 'stdout': proc.stdout}


def test_cli_writes_every_output(cli_run):
    out = cli_run['out']
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ['curves.npz', 'summary.json', 'repairs.json', 'schema_trial0.npz', *PNGS])
    for name in PNGS:
        assert (out / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert 'results in' in cli_run['stdout']
    headline = json.loads(cli_run['stdout'][:cli_run['stdout'].rindex('}') + 1])
    assert headline['method'] == 'prospective' and headline['greedy_success_rate'] == 1.0


def test_cli_curves_have_stages(cli_run):
    with np.load(cli_run['out'] / 'curves.npz') as c:
        assert sorted(c.files) == ['buttons_live', 'mask', 'reward', 'stage', 'steps', 'success']
        mask, live = c['mask'], c['buttons_live']
        stage, reward, steps = c['stage'], c['reward'], c['steps']
    assert stage.shape == reward.shape == steps.shape == (2, 500)
    # Each trial walks the stages in order and ends in the last one.
    assert (np.diff(stage, axis=1) >= 0).all() and (np.diff(stage, axis=1) <= 1).all()
    assert (stage[:, 0] == 0).all() and (stage[:, -1] == len(STAGES) - 1).all()
    # The first context starts with every door open and buttons inert; close_door_k with door k.
    assert (mask[stage == 0] == 0).all() and not live[stage == 0].any()
    assert (mask[stage == 1] == 1).all() and (mask[stage == 2] == 2).all()
    assert live[stage > 0].all()


def test_cli_summary_converges(cli_run):
    s = json.loads((cli_run['out'] / 'summary.json').read_text(encoding='utf-8'))
    assert s['method'] == 'prospective' and s['episodes'] == 500 and s['trials'] == 2
    assert Path(s['map']) == cli_run['map'] and Path(s['curriculum']) == cli_run['curriculum']
    assert s['stages'] == STAGES
    per_stage = s['episodes_per_stage_mean']
    assert list(per_stage) == STAGES and sum(per_stage.values()) == 500
    assert all(v >= 40 for v in per_stage.values())  # min_episodes
    assert s['trials_finishing_curriculum'] == 2
    assert s['contingencies_per_trial'] == [2, 2]
    assert s['dips'], 'closing a door should make the reward dip'
    for dip in s['dips']:
        assert dip['stage'] in ('close_door_1', 'close_door_2')
        assert dip['mean_depth'] > 1.0 and dip['trials_with_dip'] >= 0.5
    assert s['episodes_to_convergence'] < s['episodes']
    # Convergence comes after the last stage change: the dips are part of the run.
    assert s['episodes_to_convergence'] > s['curriculum_episodes_mean']
    # The common measure, per trial: a converged trial converges after its first context.
    cv = s['convergence']
    assert cv['trials'] == 2 and cv['converged_trials'] >= 1 and cv['level'] == 0.8
    first = [t[1] for t in s['stage_starts_per_trial']]
    for e, f, steps in zip(cv['episodes_per_trial'], first, cv['agent_steps_per_trial']):
        assert e is None or (e > f and 0 < steps)
    ev = s['final_evaluation']
    assert ev['door_configurations'] == 4
    assert ev['greedy']['success_rate'] == 1.0
    assert ev['greedy']['mean_steps_over_optimum'] >= 1.0
    assert ev['epsilon']['success_rate'] > 0.9
    contingencies = s['trial_0']['contingencies']
    assert len(contingencies) == 2 and all(c['reject_value'] == 1 for c in contingencies)


def test_cli_repairs_and_schema(cli_run):
    out = cli_run['out']
    doc = json.loads((out / 'repairs.json').read_text(encoding='utf-8'))
    assert doc['stages'] == STAGES and len(doc['trials']) == 2
    for t in doc['trials']:
        kinds = [e['event'] for e in t['events']]
        assert kinds.count('contingency_added') == 2
        assert kinds.index('general_policy_acquired') < kinds.index('tree_learned')
        for rec in t['repairs']:
            if rec['refines'] is not None:  # a search for an earlier trigger: no tree
                assert rec['tree'] is None and rec['refines'] in range(2)
                continue
            assert rec['tree']['accuracy'] == 1.0
            assert rec['chosen'] in rec['schedule']
            assert rec['episodes_learn'] > 0 and rec['episodes_detect'] >= 2
    paths = doc['trial_0_candidate_paths']
    assert len(paths) == len(doc['trials'][0]['repairs'])
    with np.load(out / 'schema_trial0.npz') as z:
        assert sorted(z.files) == ['indicators', 'pi', 'pi_g_0', 'pi_g_1', 'pi_stage1']
        gmap = parse_map(SERIES_MAP)
        assert z['pi'].shape == z['pi_g_0'].shape == (gmap.n_cells, 4)
        assert z['indicators'].shape == (gmap.n_cells, 2)


def test_cli_unknown_door_in_curriculum(tmp_path):
    map_path = tmp_path / 'series.txt'
    map_path.write_text(SERIES_MAP, encoding='utf-8')
    cur_path = tmp_path / 'bad.yaml'
    cur_path.write_text(CURRICULUM_YAML.replace('closed: [2]', 'closed: [3]'), encoding='utf-8')
    out = tmp_path / 'out'
    proc = run_cli('--method', 'prospective', '--map', map_path, '--curriculum', cur_path,
                   '--trials', '1', '--out', out, '--quiet')
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert str(cur_path) in lines[0] and "door '3'" in lines[0]
    assert not out.exists()


# --- in process: reproducibility and the fast path ----------------------------------------------

@pytest.fixture(scope='module')
def small(small_door_world):
    return small_door_world


def trial(small, seed, **kw):
    gmap, c, cur = small
    return prospective.run_prospective_trial('prospective', gmap, c, seed, 0, cur.episodes,
                                             curriculum=cur, **kw)


def test_same_seed_same_result(small):
    a, b, other = trial(small, 3), trial(small, 3), trial(small, 4)
    for key in ('reward', 'steps', 'success', 'stage', 'greedy_steps', 'epsilon_steps'):
        np.testing.assert_array_equal(a[key], b[key])
    assert a['details']['events'] == b['details']['events']
    np.testing.assert_array_equal(a['details']['pi'], b['details']['pi'])
    assert not np.array_equal(a['reward'], other['reward'])


def test_fast_path_parity(small):
    fast, ref = trial(small, 5, fast=True), trial(small, 5, fast=False)
    for key in ('reward', 'steps', 'success', 'stage', 'greedy_steps', 'greedy_success',
                'epsilon_steps'):
        np.testing.assert_array_equal(fast[key], ref[key], err_msg=key)
    assert fast['details']['events'] == ref['details']['events']
    assert fast['details']['stage_starts'] == ref['details']['stage_starts']
    np.testing.assert_array_equal(fast['details']['pi'], ref['details']['pi'])
    assert len(fast['details']['pi_g']) == len(ref['details']['pi_g']) == 1
    for qf, qr in zip(fast['details']['pi_g'], ref['details']['pi_g']):
        np.testing.assert_array_equal(qf, qr)


def test_learner_is_handed_percepts_only(small):
    """Every call into the learner carries a Percept and nothing else."""
    seen = []

    class Checking(ProspectiveLearner):
        def start_episode(self, *args, **kwargs):
            seen.append((args, kwargs))
            return super().start_episode(*args, **kwargs)

        def step(self, *args, **kwargs):
            seen.append((args, kwargs))
            return super().step(*args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(prospective, 'ProspectiveLearner', Checking)
        result = trial(small, 0, fast=False, evaluate=False)
    assert len(seen) == int(result['steps'].sum()) + len(result['steps'])
    assert all(not kw and len(args) == 1 and type(args[0]) is Percept for args, kw in seen)


def test_find_dips():
    reward = np.full((4, 300), 0.9)
    reward[:3, 100:103] = -5.0  # stage b starts with a deep dip in 3 of 4 trials
    reward[:, 200:205] = 0.5  # stage c barely moves the curve
    dips = prospective.find_dips(reward, [[0, 100, 200]] * 4, ['a', 'b', 'c'])
    assert [d['stage'] for d in dips] == ['b']
    assert dips[0]['trials_with_dip'] == 0.75
    assert dips[0]['median_episode'] == 100
    assert dips[0]['mean_depth'] == pytest.approx(5.9)
    reward[1:, 100:103] = 0.9  # now only 1 of 4 trials dips: not a dip of the average
    assert prospective.find_dips(reward, [[0, 100, 200]] * 4, ['a', 'b', 'c']) == []


def test_core_does_not_import_rclpy():
    code = ('import sys\n'
            'import prospective_repair.core.prospective\n'
            'import prospective_repair.core.repair\n'
            'import prospective_repair.core.curriculum\n'
            'assert "rclpy" not in sys.modules, "rclpy imported"\n'
            'print("clean")\n')
    proc = subprocess.run([PYTHON, '-c', code], capture_output=True, text=True, timeout=60,
                          cwd=REPO_ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == 'clean'


@pytest.mark.parametrize('name, seed, trial', [
    ('d2_nested', 7, 1), ('d4_depth2_anywhere', 7, 1), ('d6_rooms', 7, 1),
    # where two contingencies once took over and handed back in one compiled run while
    # learning, and the second's first visits were taken for the first's (D differed)
    ('d6_nested_anywhere', 0, 1)])
def test_executor_equals_the_python_step_on_suite_maps(cfg, monkeypatch, name, seed, trial):
    """The compiled executor makes the plain steps of every policy of the tree (pi, nested
    pi_g, held-back checks, repairs, takeovers and hand-backs) and pi's last steps of episodes
    (at the goal and at the step cap): a whole trial with it equals the trial made by the
    learner's Python step alone, episode by episode, event by event, and in the evaluation."""
    from prospective_repair.core import paths
    from prospective_repair.core.curriculum import load_curriculum
    from prospective_repair.core.gridmap import load_map
    gmap = load_map(paths.config_dir() / 'maps' / 'suite' / f'{name}.txt')
    cur = load_curriculum(paths.default_curriculum(), gmap)
    ended = {True: [], False: []}  # episodes whose last step the executor made, by fast
    episode_ended = prospective.ProspectiveLearner.episode_ended
    run_done = repair.PlainRuns.plain_run_done
    hand_backs = []  # per compiled run of a learner that learns, its hand-backs
    charged = []  # per compiled run, its steps into another contingency's button (R' charged)
    cheapest = cfg.world.step_reward - cfg.repair.button_cost / 2

    def spy(self, p):
        ended[fast].append(p.reached_goal)
        episode_ended(self, p)

    def spy_done(self, run):
        charged.append(int(np.sum(run.rewards[:run.ist[repair.plain.I_N]] < cheapest)))
        if self.learning:
            kinds = run.events[:run.ist[repair.plain.I_NE], 0].tolist()
            hand_backs.append(kinds.count(repair.plain.EV_RETURN))
        return run_done(self, run)
    monkeypatch.setattr(prospective.ProspectiveLearner, 'episode_ended', spy)
    monkeypatch.setattr(repair.PlainRuns, 'plain_run_done', spy_done)
    runs = []
    for fast in (True, False):
        runs.append(prospective.run_prospective_trial('prospective', gmap, cfg, seed, trial,
                                                      1500, curriculum=cur, fast=fast))
    assert set(ended[True]) == {True, False} and not ended[False]
    assert sum(hand_backs) > 0, 'no hand-back while learning: the test shows little'
    assert max(hand_backs) == 1  # learning, no takeover follows a hand-back in its run
    if name in ('d4_depth2_anywhere', 'd6_nested_anywhere'):  # (buttons anywhere)
        assert sum(charged) > 0, 'no compiled step into another button: the test shows little'
    fast, ref = runs
    for key in ('reward', 'steps', 'success', 'stage', 'greedy_steps', 'greedy_success',
                'epsilon_steps', 'epsilon_success'):
        np.testing.assert_array_equal(fast[key], ref[key], err_msg=key)
    assert fast['details']['events'] == ref['details']['events']
    assert fast['details']['learner']['contingencies'], 'no contingency: the test shows little'
    for qf, qr in zip([fast['details']['pi'], *fast['details']['pi_g']],
                      [ref['details']['pi'], *ref['details']['pi_g']]):
        np.testing.assert_array_equal(qf, qr)


@pytest.mark.parametrize('setting, value', [('SHORT_RUN', 0), ('SHORT_RUN', 10 ** 9),
                                            ('FIRST_SKIPS', 0), ('FIRST_SKIPS', 10 ** 9)])
def test_the_executors_back_off_changes_nothing(cfg, monkeypatch, setting, value):
    """Whether a plain step is the executor's or the Python step's does not change it: a trial
    with the executor never backing off (0), or backing off after every hand-over (10**9:
    most plain steps are the Python step's), or after every first hand-over of a policy that
    made no step, equals the trial with the usual back-off."""
    from prospective_repair.core import paths
    from prospective_repair.core.curriculum import load_curriculum
    from prospective_repair.core.gridmap import load_map
    gmap = load_map(paths.config_dir() / 'maps' / 'suite' / 'd2_nested.txt')
    cur = load_curriculum(paths.default_curriculum(), gmap)

    def run() -> dict:
        return prospective.run_prospective_trial('prospective', gmap, cfg, 0, 1, 800,
                                                 curriculum=cur)
    usual = run()
    monkeypatch.setattr(prospective, setting, value)
    other = run()
    for key in ('reward', 'steps', 'success', 'stage', 'greedy_steps', 'greedy_success',
                'epsilon_steps', 'epsilon_success'):
        np.testing.assert_array_equal(other[key], usual[key], err_msg=key)
    assert other['details']['events'] == usual['details']['events']
    assert usual['details']['learner']['contingencies'], 'no contingency: the test shows little'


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
