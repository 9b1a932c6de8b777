"""Tabular Q-learning: the reference step, learning the optimal path on tiny maps, determinism,
and the validation of ``learning.yaml``."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from prospective_repair.core import oracle
from prospective_repair.core.config import (ConfigError, LearningConfig, load_learning_config,
                                            QConfig, WorldConfig)
from prospective_repair.core.flat import run_flat_trial
from prospective_repair.core.kernel import KernelWorld, run_episodes
from prospective_repair.core.qlearning import (epsilon_greedy, greedy_action, init_q, q_update,
                                               QLearner)
from prospective_repair.core.world import draw_indicators, GridWorld

from conftest import LEARNING_YAML


# --- the reference learner ------------------------------------------------------------------

def test_init_q_is_small_and_random():
    q = init_q(50, QConfig(q_init_scale=1e-3), np.random.default_rng(0))
    assert q.shape == (50, 4)
    assert (q >= 0).all() and (q < 1e-3).all()
    assert len(np.unique(q)) == q.size
    assert not init_q(50, QConfig(q_init_scale=0.0), np.random.default_rng(0)).any()


def test_greedy_action_without_tie_draws_nothing():
    rng = np.random.default_rng(1)
    twin = copy.deepcopy(rng)
    assert greedy_action(np.array([0.1, 0.5, 0.2, 0.3]), rng) == 1
    assert rng.random() == twin.random()  # the stream did not advance


def test_greedy_action_breaks_ties_at_random_with_one_draw():
    row = np.array([0.0, 2.0, -1.0, 2.0])
    rng = np.random.default_rng(2)
    twin = copy.deepcopy(rng)
    picks = [greedy_action(row, rng) for _ in range(200)]
    assert set(picks) == {1, 3}
    # Exactly one draw per call, mapped onto the list of tied actions.
    expected = [(1, 3)[int(twin.random() * 2)] for _ in range(200)]
    assert picks == expected
    assert 60 < picks.count(1) < 140


def test_choose_leaves_out_the_avoided_moves_greedily_and_bumped_keeps_them_until_a_move():
    """``rules.choose`` with an ``avoid`` mask: the greedy choice among the other actions (ties
    broken by a draw among them), every action when the mask holds all, the plain argmax with
    none; exploration ignores the mask. ``rules.bumped`` adds a move that left the robot in
    place and empties once it moved; NO_AVOID (the flat kernel, pi's first context) stays off."""
    from prospective_repair.core.rules import ALL_ACTIONS, bumped_py, choose_py, NO_AVOID
    q = np.array([[0.9, 0.5, 0.7, 0.7]])

    def chosen(avoid, draws, epsilon=0.0):
        pos = np.zeros(1, dtype=np.int64)
        return choose_py(q, 0, epsilon, avoid, np.array(draws), pos), int(pos[0])

    assert chosen(0, [0.5]) == (0, 1)
    assert chosen(0b0001, [0.5, 0.0]) == (2, 2)  # 2 and 3 tie: the draw picks
    assert chosen(0b0001, [0.5, 0.99]) == (3, 2)
    assert chosen(0b1101, [0.5]) == (1, 1)
    assert chosen(ALL_ACTIONS, [0.5]) == (0, 1)
    assert chosen(0b0001, [0.05, 0.1], epsilon=0.1) == (0, 2)  # exploring: any action
    assert bumped_py(0, 5, 2, 5) == 0b0100
    assert bumped_py(0b0100, 5, 1, 5) == 0b0110
    assert bumped_py(0b0110, 5, 1, 6) == 0  # it moved
    assert bumped_py(0, -1, -1, 5) == 0  # an episode's first step
    assert chosen(NO_AVOID, [0.5]) == (0, 1) and bumped_py(NO_AVOID, 5, 2, 5) == NO_AVOID


def test_looped_leaves_out_the_moves_chosen_at_a_cell_in_the_same_segment_only():
    """``rules.note_choice`` records the moves chosen at a cell in an epoch (a segment of the
    acting policy) under the cell's indicator bits; ``rules.looped`` adds them to ``avoid`` at
    that cell in that epoch, while the cell reads the same bits, only where the policy chooses
    greedily (every move once all were tried: ``choose`` then takes the plain argmax), and
    leaves NO_AVOID off."""
    from prospective_repair.core.rules import CELL_BITS, looped_py, NO_AVOID, note_choice_py
    tried = np.zeros(3, dtype=np.int64)
    bits = 0b101
    assert looped_py(0, tried, 1, 1, bits, True) == 0
    note_choice_py(tried, 1, 1, bits, 2)
    note_choice_py(tried, 1, 1, bits, 0)
    assert looped_py(0, tried, 1, 1, bits, True) == 0b0101
    assert looped_py(0b1000, tried, 1, 1, bits, True) == 0b1101  # with the bumps at the cell
    assert looped_py(0, tried, 0, 1, bits, True) == 0  # another cell
    assert looped_py(0, tried, 1, 2, bits, True) == 0  # a new segment
    # The cell reads otherwise (a door changed since: the robot walked over its button): the
    # moves chosen under the old reading are not left out here.
    assert looped_py(0, tried, 1, 1, 0b100, True) == 0
    note_choice_py(tried, 1, 1, 0b100, 3)
    assert looped_py(0, tried, 1, 1, 0b100, True) == 0b1000
    # Both readings are kept: a loop that toggles a door on its way comes back under each in
    # turn, and is still left; a third reading drops the oldest.
    assert looped_py(0, tried, 1, 1, bits, True) == 0b0101
    note_choice_py(tried, 1, 1, bits, 1)
    assert looped_py(0, tried, 1, 1, bits, True) == 0b0111
    assert looped_py(0, tried, 1, 1, 0b100, True) == 0b1000
    note_choice_py(tried, 1, 1, 0b111, 2)
    assert looped_py(0, tried, 1, 1, 0b111, True) == 0b0100
    assert looped_py(0, tried, 1, 1, 0b100, True) == 0b1000
    assert looped_py(0, tried, 1, 1, bits, True) == 0  # the oldest reading, dropped
    top = (1 << CELL_BITS) - 1  # the most bits a cell shows, all set: still its own slot
    note_choice_py(tried, 2, 1, top, 1)
    note_choice_py(tried, 2, 1, 0, 2)
    assert looped_py(0, tried, 2, 1, top, True) == 0b0010
    assert looped_py(0, tried, 2, 1, 0, True) == 0b0100
    assert looped_py(0, tried, 2, 2, 0, True) == 0  # (not the next epoch's)
    big = 10**9  # epochs of a long node run fit
    note_choice_py(tried, 0, big, top, 3)
    assert looped_py(0, tried, 0, big, top, True) == 0b1000
    assert looped_py(0, tried, 0, big + 1, top, True) == 0
    note_choice_py(tried, 1, 2, bits, 3)
    assert looped_py(0, tried, 1, 2, bits, True) == 0b1000  # the old epoch's moves are gone
    assert looped_py(0, tried, 1, 2, bits, False) == 0  # exploring: coming back proves no loop
    for a in (0, 1, 2):
        note_choice_py(tried, 1, 2, bits, a)
    assert looped_py(0b0010, tried, 1, 2, bits, True) == 0b1111  # all tried: plain argmax
    assert looped_py(NO_AVOID, tried, 1, 2, bits, True) == NO_AVOID
    before = tried.copy()
    note_choice_py(tried, 1, 2, bits, -2)  # no move (``choose`` found a NaN): nothing noted
    assert (tried == before).all()


def test_epsilon_greedy_draw_order():
    row = np.array([0.0, 0.0, 0.0, 1.0])
    rng = np.random.default_rng(3)
    twin = copy.deepcopy(rng)
    for _ in range(100):
        a = epsilon_greedy(row, 0.3, rng)
        u = twin.random()
        assert a == (int(twin.random() * 4) if u < 0.3 else 3)
    assert all(epsilon_greedy(row, 0.0, rng) == 3 for _ in range(20))
    assert {epsilon_greedy(row, 1.0, rng) for _ in range(200)} == {0, 1, 2, 3}


def test_q_update_terminal_and_bootstrap():
    cfg = QConfig(alpha=0.5, gamma=0.9)
    q = np.zeros((3, 4))
    q[2] = [1.0, 4.0, 2.0, 3.0]
    q_update(q, 0, 1, -1.0, 2, False, cfg)
    assert q[0, 1] == pytest.approx(0.5 * (-1.0 + 0.9 * 4.0))
    q_update(q, 1, 0, 1.0, 2, True, cfg)  # terminal: no bootstrap from state 2
    assert q[1, 0] == pytest.approx(0.5)
    assert q[2].tolist() == [1.0, 4.0, 2.0, 3.0]


# --- learning the optimal path --------------------------------------------------------------

def _greedy_steps(kw, q, masks, world_cfg, qc, seed=9):
    _, steps, ok = run_episodes(kw, q, np.random.default_rng(seed), np.asarray(masks), True,
                                world_cfg, qc, epsilon=0.0, learn=False)
    return steps, ok


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_kernel_learns_the_optimal_path_on_a_tiny_map(tiny_map, cfg, seed):
    rng = np.random.default_rng(seed)
    ind = draw_indicators(tiny_map, rng, 3)
    kw = KernelWorld.build(tiny_map, ind, 'xy')
    q = init_q(kw.n_states, cfg.q_learning, rng)
    optimum = int(oracle.optimal_steps(tiny_map)[0])
    steps, ok = _greedy_steps(kw, q.copy(), [0], WorldConfig(step_cap=100), cfg.q_learning)
    assert not (ok[0] and steps[0] == optimum)  # not solved before learning
    _, train_steps, _ = run_episodes(kw, q, rng, np.zeros(1500, dtype=np.int64), False,
                                     cfg.world, cfg.q_learning)
    assert train_steps[-100:].mean() < train_steps[:10].mean()
    steps, ok = _greedy_steps(kw, q, [0], cfg.world, cfg.q_learning)
    assert ok[0] and steps[0] == optimum == 6


def test_reference_learner_learns_the_optimal_path_on_a_tiny_map(tiny_map, cfg):
    rng = np.random.default_rng(4)
    world = GridWorld(tiny_map, draw_indicators(tiny_map, rng, 3), cfg.world)
    agent = QLearner(tiny_map.n_cells, cfg.q_learning, rng)
    for _ in range(1500):
        p = world.reset(0, buttons_live=False)
        s = tiny_map.cell(p.x, p.y)
        while not p.episode_end:
            a = agent.act(s)
            p = world.step(a)
            s2 = tiny_map.cell(p.x, p.y)
            agent.learn(s, a, p.reward, s2, p.reached_goal)
            s = s2
    p = world.reset(0, buttons_live=False)
    while not p.episode_end:
        p = world.step(agent.act(tiny_map.cell(p.x, p.y), epsilon=0.0))
    assert p.reached_goal and p.step == 6


@pytest.mark.parametrize('method', ['flat-full', 'flat-paper'])
def test_flat_learner_reaches_the_oracle_optimum_with_a_door(door_map, cfg, method):
    res = run_flat_trial(method, door_map, cfg, seed=1, trial=0, episodes=3000)
    optimum = oracle.optimal_steps(door_map)
    assert optimum.tolist() == [6, 8]
    assert res['greedy_success'].all()
    np.testing.assert_array_equal(res['greedy_steps'], optimum)
    assert res['success'][-500:].mean() > 0.95


# --- determinism ----------------------------------------------------------------------------

def test_same_seed_same_result_different_seed_differs(paper_map, door_map, cfg):
    small = LearningConfig(world=WorldConfig(step_cap=300), q_learning=cfg.q_learning,
                           evaluation=cfg.evaluation)
    for gmap, c in ((paper_map, small), (door_map, cfg)):
        a = run_flat_trial('flat-paper', gmap, c, seed=11, trial=2, episodes=40)
        b = run_flat_trial('flat-paper', gmap, c, seed=11, trial=2, episodes=40)
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    # On the door map episodes vary in length, so another seed or trial shows up in the curve.
    other_seed = run_flat_trial('flat-paper', door_map, cfg, seed=12, trial=2, episodes=40)
    other_trial = run_flat_trial('flat-paper', door_map, cfg, seed=11, trial=3, episodes=40)
    assert not np.array_equal(a['steps'], other_seed['steps'])
    assert not np.array_equal(a['steps'], other_trial['steps'])


def test_kernel_same_rng_same_q(tiny_map, cfg):
    def run(seed):
        rng = np.random.default_rng(seed)
        kw = KernelWorld.build(tiny_map, draw_indicators(tiny_map, rng, 3), 'xy')
        q = init_q(kw.n_states, cfg.q_learning, rng)
        out = run_episodes(kw, q, rng, np.zeros(50, dtype=np.int64), False, cfg.world,
                           cfg.q_learning)
        return q, out
    (q1, o1), (q2, o2), (q3, _) = run(5), run(5), run(6)
    np.testing.assert_array_equal(q1, q2)
    for x, y in zip(o1, o2):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(q1, q3)


# --- learning.yaml --------------------------------------------------------------------------

def test_shipped_config_is_the_papers():
    c = load_learning_config(LEARNING_YAML)
    defaults = LearningConfig()
    for section in ('world', 'q_learning', 'evaluation'):  # the shared learner's sections
        assert getattr(c, section) == getattr(defaults, section), section
    assert (c.q_learning.gamma, c.q_learning.alpha, c.q_learning.epsilon) == (1.0, 0.1, 0.1)
    assert (c.world.step_reward, c.world.goal_reward) == (-0.01, 1.0)
    assert c.world.indicators_per_cell == 3


def test_partial_config_keeps_defaults(write_file):
    c = load_learning_config(write_file('c.yaml', 'world:\n  step_cap: 77\n'))
    assert c.world.step_cap == 77 and c.q_learning == QConfig()
    assert load_learning_config(write_file('e.yaml', '')) == LearningConfig()


@pytest.mark.parametrize('text, where, phrase', [
    ('colour: red\n', '', "unknown key 'colour'"),
    ('world:\n  stepcap: 10\n', '.world', "unknown key 'stepcap'"),
    ('q_learning:\n  alpha: fast\n', '.q_learning.alpha', 'expected a number'),
    ('q_learning:\n  alpha: true\n', '.q_learning.alpha', 'expected a number'),
    ('world:\n  step_cap: 10.5\n', '.world.step_cap', 'expected an integer'),
    ('q_learning:\n  epsilon: 1.5\n', '.q_learning.epsilon', 'outside [0.0, 1.0]'),
    ('world:\n  step_cap: 0\n', '.world.step_cap', 'outside'),
    ('world:\n  indicators_per_cell: 10\n', '.world.indicators_per_cell', 'outside'),
    ('world:\n  step_reward: .nan\n', '.world.step_reward', 'finite'),
    ('evaluation: 3\n', '.evaluation', 'expected a mapping'),
    ('- 1\n- 2\n', '', 'expected a mapping'),
])
def test_bad_config_names_file_and_key(write_file, text, where, phrase):
    """The message starts with file.section.key and says what is wrong."""
    path = write_file('learning.yaml', text)
    with pytest.raises(ConfigError) as err:
        load_learning_config(path)
    msg = str(err.value)
    assert msg.startswith(f'{path}{where}: '), msg
    assert phrase in msg, msg
    assert '\n' not in msg


def test_invalid_yaml_names_file_and_position(write_file):
    path = write_file('learning.yaml', 'world:\n  step_cap: [1, 2\n')
    with pytest.raises(ConfigError) as err:
        load_learning_config(path)
    msg = str(err.value)
    assert msg.startswith(f'{path}:') and 'invalid YAML' in msg
    assert '\n' not in msg


def test_missing_config_file(tmp_path):
    path = tmp_path / 'absent.yaml'
    with pytest.raises(ConfigError, match='cannot read'):
        load_learning_config(path)


def test_infinite_integer_is_a_config_error(write_file):
    with pytest.raises(ConfigError, match='world.step_cap: expected a finite number'):
        load_learning_config(write_file('learning.yaml', 'world:\n  step_cap: .inf\n'))
    with pytest.raises(ConfigError, match='world.step_cap'):
        load_learning_config(write_file('learning.yaml', 'world:\n  step_cap: .nan\n'))


def test_huge_integer_is_a_config_error(write_file):
    text = 'world:\n  step_cap: 1' + '0' * 400 + '\n'
    with pytest.raises(ConfigError, match='world.step_cap'):
        load_learning_config(write_file('learning.yaml', text))
