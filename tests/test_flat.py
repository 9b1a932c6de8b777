"""The fast kernel and the plain reference step agree exactly; the flat learners' evaluation; the
measures of SPEC section 5."""

from __future__ import annotations

import numpy as np
import pytest

from prospective_repair.core import flat, measures
from prospective_repair.core.config import LearningConfig, WorldConfig
from prospective_repair.core.kernel import KernelWorld, obs_table, run_episodes
from prospective_repair.core.qlearning import init_q, QLearner
from prospective_repair.core.seeding import random_door_mask, random_door_masks, TrialStreams
from prospective_repair.core.world import draw_indicators, GridWorld


def with_cap(cfg: LearningConfig, cap: int) -> LearningConfig:
    return LearningConfig(world=WorldConfig(step_cap=cap), q_learning=cfg.q_learning,
                          evaluation=cfg.evaluation)


def kernel_trial(encoding, gmap, cfg, seed, trial, episodes, buttons_live):
    """``flat.run_flat_trial``'s set-up, calling ``kernel.run_episodes`` directly to keep Q."""
    streams = TrialStreams.make(seed, trial)
    ind = draw_indicators(gmap, streams.layout, cfg.world.indicators_per_cell)
    kw = KernelWorld.build(gmap, ind, encoding)
    q = init_q(kw.n_states, cfg.q_learning, streams.agent)
    masks = random_door_masks(streams.doors, episodes, gmap.n_doors)
    reward, steps, success = run_episodes(kw, q, streams.agent, masks, buttons_live, cfg.world,
                                          cfg.q_learning)
    return {'reward': reward, 'steps': steps, 'success': success, 'q': q,
            'kw': kw, 'rng': streams.agent}


def reference_xy(gmap, cfg, seed, trial, episodes, buttons_live):
    """The plain reference of the 'xy' encoding (the general policy pi of stage 1)."""
    streams = TrialStreams.make(seed, trial)
    world = GridWorld(gmap, draw_indicators(gmap, streams.layout, cfg.world.indicators_per_cell),
                      cfg.world)
    agent = QLearner(gmap.n_cells, cfg.q_learning, streams.agent)
    masks = random_door_masks(streams.doors, episodes, gmap.n_doors)
    out = {k: [] for k in ('reward', 'steps', 'success')}
    for e in range(episodes):
        p = world.reset(int(masks[e]), buttons_live=buttons_live)
        s, ret = gmap.cell(p.x, p.y), 0.0
        while not p.episode_end:
            a = agent.act(s)
            p = world.step(a)
            s2 = gmap.cell(p.x, p.y)
            agent.learn(s, a, p.reward, s2, p.reached_goal)
            ret += p.reward
            s = s2
        out['reward'].append(ret)
        out['steps'].append(p.step)
        out['success'].append(p.reached_goal)
    out = {k: np.array(v) for k, v in out.items()}
    out.update(q=agent.q, world=world, agent=agent)
    return out


def assert_same(fast, ref):
    np.testing.assert_array_equal(fast['steps'], ref['steps'])
    np.testing.assert_array_equal(fast['success'], ref['success'])
    np.testing.assert_array_equal(fast['reward'], ref['reward'])  # exact, not approximate
    if 'q' in fast:
        assert fast['q'].shape == ref['q'].shape
        np.testing.assert_array_equal(fast['q'], ref['q'])


# (method, map fixture, step cap, episodes). The small map with a short cap has goal-reaching
# and capped episodes and crosses a CHUNK_EPISODES boundary. On the paper map, seed 7 trial 3 of
# flat-paper first reaches the goal in episode 117, so that run covers the terminal update too.
CASES = [
    ('flat-paper', 'door_map', 25, flat.CHUNK_EPISODES + 100),
    ('flat-full', 'door_map', 25, flat.CHUNK_EPISODES + 100),
    ('flat-paper', 'paper_map', 2000, 120),
    ('flat-full', 'paper_map', 2000, 25),
]


@pytest.mark.parametrize('method, map_name, cap, episodes', CASES)
def test_kernel_matches_reference_flat(request, cfg, method, map_name, cap, episodes):
    gmap = request.getfixturevalue(map_name)
    c = with_cap(cfg, cap)
    ref = flat.run_flat_reference(method, gmap, c, seed=7, trial=3, episodes=episodes)
    fast = kernel_trial(flat.FLAT_ENCODING[method], gmap, c, 7, 3, episodes, True)
    assert_same(fast, ref)
    trial = flat.run_flat_trial(method, gmap, c, seed=7, trial=3, episodes=episodes)
    assert_same({k: trial[k] for k in ('reward', 'steps', 'success')}, ref)
    assert ref['steps'].sum() > 5000
    if map_name == 'door_map':
        assert ref['success'].any() and not ref['success'].all()
    if method == 'flat-paper' and map_name == 'paper_map':
        assert ref['success'].any()


@pytest.mark.parametrize('map_name, cap, episodes', [('door_map', 25, 400),
                                                     ('paper_map', 2000, 25)])
def test_kernel_matches_reference_xy_buttons_inert(request, cfg, map_name, cap, episodes):
    gmap = request.getfixturevalue(map_name)
    c = with_cap(cfg, cap)
    ref = reference_xy(gmap, c, 5, 1, episodes, buttons_live=False)
    fast = kernel_trial('xy', gmap, c, 5, 1, episodes, False)
    assert fast['q'].shape == (gmap.n_cells, 4)
    assert_same(fast, ref)
    # Frozen policy, no learning: the epsilon-greedy rollouts agree too, and Q stays put.
    q_before = fast['q'].copy()
    masks = np.zeros(20, dtype=np.int64)
    r_k, s_k, ok_k = run_episodes(fast['kw'], fast['q'], np.random.default_rng(99), masks, False,
                                  c.world, c.q_learning, epsilon=0.1, learn=False)
    np.testing.assert_array_equal(q_before, fast['q'])
    rng, world, agent = np.random.default_rng(99), ref['world'], ref['agent']
    agent.rng = rng
    for e in range(len(masks)):
        p = world.reset(0, buttons_live=False)
        ret = 0.0
        while not p.episode_end:
            p = world.step(agent.act(gmap.cell(p.x, p.y), epsilon=0.1))
            ret += p.reward
        assert (ret, p.step, p.reached_goal) == (r_k[e], s_k[e], ok_k[e])


def test_buttons_live_changes_the_run(door_map, cfg):
    c = with_cap(cfg, 25)
    live = kernel_trial('xy', door_map, c, 5, 1, 200, True)
    inert = kernel_trial('xy', door_map, c, 5, 1, 200, False)
    assert not np.array_equal(live['steps'], inert['steps'])


def test_obs_tables(paper_map):
    ind = draw_indicators(paper_map, TrialStreams.make(0, 0).layout, 3)
    t_xy, s_xy = obs_table(paper_map, ind, 'xy')
    t_doors, s_doors = obs_table(paper_map, ind, 'doors')
    t_ind, s_ind = obs_table(paper_map, ind, 'indicators')
    assert (s_xy, s_doors, s_ind) == (1, 64, 8)
    assert not t_xy.any()
    assert (t_doors == np.arange(64)[None, :]).all()
    for cell in (paper_map.start, 100, 431):
        for mask in (0, 1, 22, 63):
            bits = [(mask >> int(d)) & 1 for d in ind[cell]]
            assert t_ind[cell, mask] == bits[0] + 2 * bits[1] + 4 * bits[2]
    with pytest.raises(ValueError, match='unknown state encoding'):
        obs_table(paper_map, ind, 'pixels')


def test_flat_trial_evaluation_shapes(door_map, cfg):
    res = flat.run_flat_trial('flat-full', door_map, cfg, seed=0, trial=0, episodes=30)
    reps = cfg.evaluation.episodes_per_config
    assert res['reward'].shape == res['steps'].shape == res['success'].shape == (30,)
    assert res['greedy_steps'].shape == (2,)
    assert res['epsilon_steps'].shape == res['epsilon_success'].shape == (2, reps)
    assert res['steps'].dtype == np.int32 and res['success'].dtype == np.bool_
    # Reward is the sum of the per-step rewards: -0.01 a step, +1 when the goal was reached.
    expected = cfg.world.step_reward * res['steps'] + res['success'] * cfg.world.goal_reward
    np.testing.assert_allclose(res['reward'], expected, atol=1e-9)


def test_random_door_masks_match_single_draws():
    a = random_door_masks(np.random.default_rng(3), 50, 6)
    rng = np.random.default_rng(3)
    b = [random_door_mask(rng, 6) for _ in range(50)]
    assert a.tolist() == b
    assert a.min() >= 0 and a.max() < 64
    big = random_door_masks(np.random.default_rng(4), 6400, 6)
    assert 0.45 < ((big[:, None] >> np.arange(6)) & 1).mean() < 0.55


# --- measures -------------------------------------------------------------------------------

def test_moving_average():
    x = np.arange(10, dtype=float)
    ma = measures.moving_average(x, 3)
    assert ma.tolist() == [0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    rng = np.random.default_rng(0)
    y = rng.normal(size=500)
    ma = measures.moving_average(y, 100)
    np.testing.assert_allclose(ma[99:], np.convolve(y, np.ones(100) / 100, mode='valid'))
    np.testing.assert_allclose(ma[:99], np.cumsum(y[:99]) / np.arange(1, 100))
    np.testing.assert_allclose(measures.moving_average(y, 1), y)


def test_convergence_of_a_step_curve():
    # 500 episodes at 0, then 1500 at 2: the 100-episode average climbs 0.02 per episode from
    # index 500 on and first reaches 1.96 (within 0.05 of 2) at index 597.
    curve = np.r_[np.zeros(500), np.full(1500, 2.0)]
    assert measures.episodes_to_convergence(curve) == 597
    assert measures.final_value(curve) == 2.0
    # A shorter window settles sooner; a wider tolerance too.
    assert measures.episodes_to_convergence(curve, window=10) == 509
    assert measures.episodes_to_convergence(curve, tolerance=1.01) == 549


def test_convergence_counts_the_last_dip():
    curve = np.r_[np.zeros(200), np.ones(1800)]
    curve[1200:1210] = -5.0  # a dip late in the run (a door stage in prospective)
    # The last window holding a dip episode ends at index 1308 (it spans 1209..1308).
    assert measures.episodes_to_convergence(curve) == 1309


def test_convergence_of_a_curve_that_never_settles():
    # The last 100 episodes jump: the moving average ends outside the final band.
    curve = np.r_[np.zeros(1900), np.ones(100)]
    assert measures.episodes_to_convergence(curve) == 2000
    drifting = np.sin(np.arange(3000) / 40.0)
    assert measures.episodes_to_convergence(drifting) == 3000


def test_convergence_of_a_flat_curve_and_empty():
    assert measures.episodes_to_convergence(np.full(300, -0.5)) == 0
    assert measures.episodes_to_convergence(np.array([])) == 0


def test_performance_and_band():
    steps = np.array([10, 12, 2000, 8])
    ok = np.array([True, True, False, True])
    opt = np.array([8, 8, 8, 8])
    p = measures.performance(steps, ok, opt)
    assert p.episodes == 4 and p.success_rate == 0.75
    assert p.mean_steps == 10.0 and p.mean_optimal_steps == 8.0
    assert p.mean_steps_over_optimum == 1.25 and p.mean_excess_steps == 2.0
    none = measures.performance(steps, np.zeros(4, bool), opt)
    assert none.success_rate == 0.0 and none.mean_steps_over_optimum is None
    x = np.array([[1.0, 2.0], [3.0, 2.0], [5.0, 2.0]])
    mean, half = measures.band95(x)
    assert mean.tolist() == [3.0, 2.0]
    assert half[0] == pytest.approx(1.96 * 2.0 / np.sqrt(3)) and half[1] == 0.0
