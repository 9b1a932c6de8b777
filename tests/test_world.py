"""The world: dynamics, rewards, the step cap, indicators, the percept/hidden split, the oracle."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from prospective_repair.core import oracle
from prospective_repair.core.config import WorldConfig
from prospective_repair.core.gridmap import Action, parse_map
from prospective_repair.core.seeding import TrialStreams
from prospective_repair.core.world import (draw_indicators, GridWorld, indicator_bits, Percept,
                                           Watch)

from conftest import NINE_DOOR_MAP, OPTIMAL_JSON


U, D, L, R = Action.UP, Action.DOWN, Action.LEFT, Action.RIGHT
PERCEPT_FIELDS = {'x', 'y', 'indicators', 'reward', 'episode_start', 'episode_end',
                  'reached_goal', 'bumped', 'watched', 'episode', 'step'}


def make_world(gmap, cfg=None, seed=0, trial=0):
    cfg = cfg or WorldConfig()
    ind = draw_indicators(gmap, TrialStreams.make(seed, trial).layout, cfg.indicators_per_cell)
    return GridWorld(gmap, ind, cfg)


def walk(world, actions):
    return [world.step(a) for a in actions]


# --- dynamics (door map: S (1,1), door 1 at (4,2), button a at (1,3), G (6,2)) ---------------

def test_reset_percept(door_map):
    w = make_world(door_map)
    p = w.reset(1, buttons_live=True)
    assert (p.x, p.y) == (1, 1)
    assert p.episode_start and not p.episode_end and not p.reached_goal and not p.bumped
    assert p.reward == 0.0 and p.step == 0 and p.episode == 0 and p.watched == -1
    assert p.indicators == (1,)  # one door on this map: every cell shows it, closed
    assert w.reset(0, buttons_live=True).episode == 1


def test_reset_rejects_bad_mask(door_map):
    w = make_world(door_map)
    with pytest.raises(ValueError, match='out of range'):
        w.reset(2, buttons_live=True)
    with pytest.raises(ValueError):
        w.reset(-1, buttons_live=True)


def test_walls_block(door_map):
    w = make_world(door_map)
    w.reset(0, buttons_live=True)
    for a in (U, L):
        p = w.step(a)
        assert (p.x, p.y) == (1, 1) and p.bumped
        assert p.reward == pytest.approx(-0.01)
        assert not p.episode_start
    p = w.step(R)
    assert (p.x, p.y) == (2, 1) and not p.bumped and p.step == 3


def test_closed_door_blocks_and_open_door_passes(door_map):
    w = make_world(door_map)
    w.reset(1, buttons_live=True)
    walk(w, [R, R, D])
    p = w.step(R)
    assert (p.x, p.y) == (3, 2) and p.bumped
    assert w.hidden_state().closed_mask == 1
    w.reset(0, buttons_live=True)
    walk(w, [R, R, D])
    p = w.step(R)
    assert (p.x, p.y) == (4, 2) and not p.bumped


def test_button_toggles_and_bumping_on_it_does_not(door_map):
    w = make_world(door_map)
    w.reset(1, buttons_live=True)
    walk(w, [R, R, D, R])  # bump the closed door at (4, 2)
    p = walk(w, [L, L, D])[-1]
    assert (p.x, p.y) == (1, 3) and not p.bumped
    assert w.hidden_state().closed_mask == 0 and p.indicators == (0,)
    for a in (L, D):  # staying on the button (a bump) does not toggle
        p = w.step(a)
        assert p.bumped and (p.x, p.y) == (1, 3)
        assert w.hidden_state().closed_mask == 0
    w.step(R)
    assert w.hidden_state().closed_mask == 0  # stepping off changes nothing
    p = w.step(L)  # stepping on again toggles back: closed
    assert w.hidden_state().closed_mask == 1 and p.indicators == (1,)
    walk(w, [R, L])
    assert w.hidden_state().closed_mask == 0
    # Through the open door to the goal.
    walk(w, [R, R, U, R])
    p = w.step(R)
    assert (p.x, p.y) == (5, 2) and not p.episode_end
    p = w.step(R)
    assert (p.x, p.y) == (6, 2)
    assert p.episode_end and p.reached_goal
    assert p.reward == WorldConfig().step_reward + WorldConfig().goal_reward
    assert p.step == 19


def test_buttons_inert_when_not_live(door_map):
    w = make_world(door_map)
    w.reset(1, buttons_live=False)
    p = walk(w, [D, D])[-1]
    assert (p.x, p.y) == (1, 3) and not p.bumped
    assert w.hidden_state().closed_mask == 1 and p.indicators == (1,)
    w.reset(0, buttons_live=False)
    walk(w, [D, D])
    assert w.hidden_state().closed_mask == 0


def test_goal_reward_uses_config(door_map):
    cfg = WorldConfig(step_reward=-0.5, goal_reward=3.0)
    w = make_world(door_map, cfg)
    w.reset(0, buttons_live=True)
    ps = walk(w, [D, R, R, R, R, R])
    assert [p.reward for p in ps[:-1]] == [-0.5] * 5
    assert ps[-1].reached_goal and ps[-1].reward == 2.5


def test_step_cap_ends_episode_as_failure(door_map):
    w = make_world(door_map, WorldConfig(step_cap=3))
    w.reset(0, buttons_live=True)
    ps = walk(w, [U, U, U])
    assert [p.episode_end for p in ps] == [False, False, True]
    assert not ps[-1].reached_goal and ps[-1].step == 3
    assert ps[-1].reward == pytest.approx(-0.01)


def test_goal_on_the_last_allowed_step_counts(door_map):
    w = make_world(door_map, WorldConfig(step_cap=6))
    w.reset(0, buttons_live=True)
    p = walk(w, [D, R, R, R, R, R])[-1]
    assert p.episode_end and p.reached_goal


def test_step_after_done_raises(door_map):
    w = make_world(door_map, WorldConfig(step_cap=1))
    with pytest.raises(RuntimeError):
        w.step(U)  # before any reset
    w.reset(0, buttons_live=True)
    w.step(U)
    with pytest.raises(RuntimeError, match='reset'):
        w.step(U)


@pytest.mark.parametrize('action', [-1, 4, 17])
def test_out_of_range_action_raises(door_map, action):
    w = make_world(door_map)
    w.reset(0, buttons_live=True)
    with pytest.raises(ValueError, match='out of range'):
        w.step(action)
    assert w.hidden_state().step == 0  # nothing moved


def test_reference_step_matches_oracle_transitions(door_map, paper_map):
    """Every (door mask, cell, action) of the small map, and a sample of the paper map: the
    world's step and the oracle's transition table agree (buttons live)."""
    rng = np.random.default_rng(5)
    for gmap, sample in ((door_map, None), (paper_map, 3000)):
        w = make_world(gmap)
        trans = oracle.transitions(gmap, buttons_live=True)
        n_masks = 1 << gmap.n_doors
        cells = np.flatnonzero(gmap.passable)
        states = [(m, int(c)) for m in range(n_masks) for c in cells]
        if sample is not None:
            states = [states[i] for i in rng.choice(len(states), sample, replace=False)]
        for mask, cell in states:
            for a in range(4):
                w.reset(mask, buttons_live=True)
                h = w.hidden_state()
                h.cell = cell
                p = w.step(a)
                got = h.closed_mask * gmap.n_cells + gmap.cell(p.x, p.y)
                assert got == trans[mask * gmap.n_cells + cell, a], (mask, cell, a)


# --- indicators ---------------------------------------------------------------------------

def test_indicator_layout_is_deterministic_and_distinct(paper_map):
    a = draw_indicators(paper_map, TrialStreams.make(3, 4).layout, 3)
    b = draw_indicators(paper_map, TrialStreams.make(3, 4).layout, 3)
    assert a.shape == (900, 3)
    np.testing.assert_array_equal(a, b)
    assert a.min() >= 0 and a.max() <= 5
    assert all(len(set(row)) == 3 for row in a.tolist())
    other_trial = draw_indicators(paper_map, TrialStreams.make(3, 5).layout, 3)
    other_seed = draw_indicators(paper_map, TrialStreams.make(4, 4).layout, 3)
    assert not np.array_equal(a, other_trial)
    assert not np.array_equal(a, other_seed)
    # Random order, not sorted subsets: some cells list a higher door first.
    assert (a[:, 0] > a[:, 1]).any() and (a[:, 0] < a[:, 1]).any()
    # Every door appears in some cell's indicators, in every bit position.
    for bit in range(3):
        assert set(a[:, bit].tolist()) == set(range(6))


def test_indicators_fewer_doors_than_bits(door_map):
    ind = draw_indicators(door_map, np.random.default_rng(0), 3)
    assert ind.shape == (door_map.n_cells, 1)
    assert (ind == 0).all()


def test_indicator_bits_follow_the_mask(paper_map):
    ind = draw_indicators(paper_map, TrialStreams.make(0, 0).layout, 3)
    c = paper_map.start
    doors = ind[c].tolist()
    mask = 1 << doors[1]
    assert indicator_bits(ind, c, mask) == (0, 1, 0)
    assert indicator_bits(ind, c, 0b111111) == (1, 1, 1)
    w = GridWorld(paper_map, ind, WorldConfig())
    assert w.reset(mask, buttons_live=True).indicators == (0, 1, 0)


def test_indicators_drawn_once_per_trial(paper_map):
    w = make_world(paper_map)
    before = w.indicator_doors.copy()
    for m in (0, 5, 63):
        w.reset(m, buttons_live=True)
        w.step(R)
    np.testing.assert_array_equal(before, w.indicator_doors)


# --- the learner sees percepts only ---------------------------------------------------------

def test_percept_field_set_is_exactly_the_documented_percepts():
    assert {f.name for f in dataclasses.fields(Percept)} == PERCEPT_FIELDS
    for name in PERCEPT_FIELDS:
        assert not any(word in name for word in ('mask', 'door', 'closed', 'hidden', 'cell'))


def test_percept_is_frozen_and_slotted(door_map):
    p = make_world(door_map).reset(0, buttons_live=True)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.x = 3
    with pytest.raises((AttributeError, TypeError)):
        p.closed_mask = 1  # no room for a smuggled attribute
    assert not hasattr(p, '__dict__')


def test_percept_values_are_plain_percepts(paper_map):
    w = make_world(paper_map)
    p = w.reset(0b101101, buttons_live=True)
    p = w.step(R)
    for f in dataclasses.fields(Percept):
        v = getattr(p, f.name)
        assert isinstance(v, (int, float, bool, tuple)), (f.name, type(v))
    assert len(p.indicators) == 3 and set(p.indicators) <= {0, 1}
    assert all(type(b) is int for b in p.indicators)


def test_percept_does_not_depend_on_unseen_doors(paper_map):
    """Two worlds whose hidden door states differ only in a door the robot's cells do not show
    hand the learner identical percepts."""
    path = [R, D]
    for trial in range(50):
        w1, w2 = make_world(paper_map, trial=trial), make_world(paper_map, trial=trial)
        cells = [paper_map.start, paper_map.cell(2, 1), paper_map.cell(2, 2)]
        shown = set(w1.indicator_doors[cells].ravel().tolist())
        unseen = sorted(set(range(6)) - shown)
        if unseen:
            break
    else:  # pragma: no cover - the layout is fixed by the seeds
        pytest.fail('no trial with an unseen door on the short path')
    k = unseen[0]
    p1 = [w1.reset(0, buttons_live=True)] + walk(w1, path)
    p2 = [w2.reset(1 << k, buttons_live=True)] + walk(w2, path)
    assert p1 == p2
    assert w1.hidden_state().closed_mask != w2.hidden_state().closed_mask


def test_watch_reports_one_indicator(paper_map):
    w = make_world(paper_map)
    wx, wy = 10, 11
    doors = w.indicator_doors[paper_map.cell(wx, wy)].tolist()
    mask = 1 << doors[2]
    w.reset(mask, buttons_live=True)
    assert w.step(R, watch=Watch(wx, wy, 2)).watched == 1
    assert w.step(R, watch=Watch(wx, wy, 0)).watched == 0
    assert w.step(R).watched == -1
    with pytest.raises(ValueError):
        w.step(R, watch=Watch(wx, wy, 3))
    with pytest.raises(ValueError):
        w.read_indicator(Watch(30, 0, 0))


# --- oracle ---------------------------------------------------------------------------------

def test_oracle_small_maps(door_map, tiny_map):
    assert oracle.optimal_steps(tiny_map).tolist() == [6]
    assert oracle.optimal_steps(door_map).tolist() == [6, 8]
    assert oracle.optimal_steps(door_map, buttons_live=False).tolist() == [6, oracle.UNREACHABLE]


def test_oracle_all_open_optimum_is_54(paper_map):
    assert oracle.optimal_steps(paper_map)[0] == 54
    assert oracle.optimal_steps(paper_map, buttons_live=False)[0] == 54
    dist = oracle.distances_to_goal(paper_map)
    assert dist[0, paper_map.goal] == 0
    assert (dist[:, paper_map.goal] == 0).all()


def test_oracle_agrees_with_the_design_table(paper_map):
    if not OPTIMAL_JSON.is_file():
        pytest.skip(f'{OPTIMAL_JSON} not found (the shared design folder beside the repo)')
    table = json.loads(OPTIMAL_JSON.read_text())['doors_closed_at_start -> optimal_steps']
    assert len(table) == 64
    opt = oracle.optimal_steps(paper_map)
    got = {oracle.mask_label(paper_map, m): int(opt[m]) for m in range(64)}
    assert got == table
    assert opt.mean() == 71.0
    assert opt.max() == 88 and (opt > 0).all()


def test_mask_label(paper_map):
    assert oracle.mask_label(paper_map, 0) == 'none'
    assert oracle.mask_label(paper_map, 0b000101) == '1,3'
    assert oracle.mask_label(paper_map, 63) == '1,2,3,4,5,6'


# Doors 1-9 on row 1, their buttons a-i on row 2 below them; row 2 bypasses the doors.
def test_nine_doors_and_door_masks_beyond_a_byte():
    """Door masks up to 2^9 - 1 (doors 8 and 9 are bits 7 and 8): a closed door 1 blocks, and
    button i toggles door 9. (The numpy int8 door table once overflowed here.)"""
    gmap = parse_map(NINE_DOOR_MAP, name='nine.txt')
    assert gmap.n_doors == 9
    w = make_world(gmap)
    p = w.reset(0b111111111, buttons_live=True)
    p = w.step(Action.RIGHT)  # into door 1, closed
    assert p.bumped and (p.x, p.y) == (1, 1)
    p = w.step(Action.DOWN)  # onto button a: door 1 opens
    assert w.hidden_state().closed_mask == 0b111111110
    for _ in range(8):  # along the buttons b..i: each toggles its door open
        p = w.step(Action.RIGHT)
    assert (p.x, p.y) == (9, 2) and w.hidden_state().closed_mask == 0
    p = w.step(Action.UP)  # door 9's cell, now open
    assert not p.bumped and (p.x, p.y) == (9, 1)
    w.reset(0b100000000, buttons_live=False)  # door 9 alone closed
    path = [Action.RIGHT] * 8  # through doors 1..8, to door 8's cell
    for a in path:
        p = w.step(a)
    assert (p.x, p.y) == (9, 1)
    assert w.step(Action.RIGHT).bumped  # door 9


@pytest.mark.parametrize('name', ['paper_30x30.txt', 'suite/d9_nested.txt', 'suite/d5_series.txt'])
def test_compiled_move_rule_equals_the_reference_step(name):
    """GridWorld.step moves with rules.world_move (the one move rule of the kernel, the executor
    and the simulator's lane); on random walks with buttons live it equals reference_step."""
    from pathlib import Path
    from prospective_repair.core.gridmap import load_map
    from prospective_repair.core.world import reference_step
    gmap = load_map(Path(__file__).resolve().parents[1] / 'config' / 'maps' / name)
    world = make_world(gmap, WorldConfig(step_cap=400))
    rng = np.random.default_rng(1)
    toggles = 0
    for mask in rng.integers(0, 1 << gmap.n_doors, size=20):
        p = world.reset(int(mask), buttons_live=True)
        cell, m = gmap.start, int(mask)
        while not p.episode_end:
            a = int(rng.integers(4))
            cell, m2, bumped = reference_step(gmap, cell, m, True, a)
            toggles += m2 != m
            m = m2
            p = world.step(a)
            h = world.hidden_state()
            assert (h.cell, h.closed_mask, p.bumped) == (cell, m, bumped)
    assert toggles > 0  # buttons were pressed: the toggle rule was exercised
