"""Prospective repair (Algorithm 1, ``core/repair/``) step by step on small maps: the classifier
g on a synthetic data set D, a contingency's arming, zone and firing on hand-fed percepts, a
compensatory policy reaching its button, contingencies composing and nesting, and the learner
seeing percepts only."""

from __future__ import annotations

import ast
from collections import deque
import dataclasses
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from prospective_repair.core import prospective, repair
from prospective_repair.core.config import RepairConfig
from prospective_repair.core.curriculum import load_curriculum, parse_curriculum
from prospective_repair.core.gridmap import Action, GridMap, parse_map
from prospective_repair.core.oracle import optimal_steps
from prospective_repair.core.repair import (Contingency, Decision, EpisodeTrace, EXECUTE,
                                            fit_classifier, PI, Policy, ProspectiveLearner)
from prospective_repair.core.repair.hybrid import _Frame
from prospective_repair.core.rules import BUTTON_CELL
from prospective_repair.core.world import GridWorld, HiddenState, Percept, Watch

from conftest import DOOR_MAP, REPO_ROOT, SERIES_MAP

U, D, L, R = (int(a) for a in Action)

# SERIES_MAP (conftest): 13 x 6, doors 1 and 2 in series on the start-goal path; both buttons
# in the start room, off the path (the all-open path is 11 steps along row 2).

# The same rooms, but button b lies behind door 1 (the paper map's layout: each button sits
# beyond the door before it): with both doors closed, b can only be reached once door 1 is open.
NESTED_MAP = '\n'.join([
    '#############',
    '#S...#...#..#',
    '#....1...2.G#',
    '#....#...#..#',
    '#a...#..b#..#',
    '#############',
]) + '\n'

# Door 2 cuts the start-goal path; door 1 does not, but it guards the room of button b: door 1
# matters only inside the compensatory policy of door 2.
OFF_PATH_NESTED_MAP = '\n'.join([
    '###########',
    '#S....2..G#',
    '#.....#...#',
    '#a....#...#',
    '###1#######',
    '#..b#######',
    '###########',
]) + '\n'

# Door 1 cuts the start-goal path (row 2); a way round it (rows 3-4) rejoins that path at (9, 2),
# 4 steps longer; button a sits on the path past the door, so pressing it means going round
# first: with door 1 shut going round takes 15 steps, pressing a and coming back 21.
ROUND_MAP = '\n'.join([
    '##############',
    '#######a######',
    '#S...1......G#',
    '#.#######.####',
    '#.........####',
    '##############',
]) + '\n'

# ROUND_MAP with door 2 before the goal and its button b above the start: with both doors shut,
# door 2's contingency is armed when door 1's compensatory policy comes round.
ROUND_TWO_MAP = '\n'.join([
    '##############',
    '#b#####a######',
    '#S...1.....2G#',
    '#.#######.####',
    '#.........####',
    '##############',
]) + '\n'


# --- helpers -----------------------------------------------------------------------------------

def small_cfg(cfg, step_cap: int = 300, indicators_per_cell: int | None = None):
    """The shipped parameters with a small step cap (failures end sooner on small maps)."""
    world = dataclasses.replace(cfg.world, step_cap=step_cap)
    if indicators_per_cell is not None:
        world = dataclasses.replace(world, indicators_per_cell=indicators_per_cell)
    return dataclasses.replace(cfg, world=world)


def make_curriculum(gmap: GridMap, stages: list[dict], episodes: int):
    return parse_curriculum({'name': 'test', 'episodes': episodes, 'advance': {'window': 20},
                             'defaults': {'min_episodes': 40, 'max_episodes': 300},
                             'stages': stages}, gmap, 'test-curriculum')


ALL_OPEN = {'name': 'all_open', 'buttons_live': False}


def run_keeping_learner(gmap, cfg, seed, curriculum, evaluate=True):
    """``run_prospective_trial`` as the batch runner calls it, keeping its learner object."""
    made: list[ProspectiveLearner] = []

    class Recording(ProspectiveLearner):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(prospective, 'ProspectiveLearner', Recording)
        result = prospective.run_prospective_trial('prospective', gmap, cfg, seed, 0,
                                                   curriculum.episodes, curriculum=curriculum,
                                                   evaluate=evaluate)
    assert len(made) == 1
    return result, made[0]


@dataclasses.dataclass
class Rollout:
    cells: list[int]
    decisions: list[Decision]
    reached_goal: bool
    steps: int
    policy: ProspectiveLearner


def rollout(gmap, cfg, indicators, learner, mask, epsilon=0.0, seed=0) -> Rollout:
    """One episode of the frozen hybrid policy pi' from the start, buttons live."""
    policy = learner.frozen(np.random.default_rng(seed), epsilon)
    world = GridWorld(gmap, indicators, cfg.world)
    p = world.reset(mask, True)
    d = policy.start_episode(p)
    cells, decisions = [gmap.cell(p.x, p.y)], []
    while d is not None:
        decisions.append(d)
        p = world.step(d.action, d.watch)
        cells.append(gmap.cell(p.x, p.y))
        d = policy.step(p)
    return Rollout(cells, decisions, p.reached_goal, p.step, policy)


def event_kinds(events: list[dict]) -> list[str]:
    return [e['event'] for e in events]


def first_index(kinds: list[str], kind: str) -> int:
    assert kind in kinds, f'no {kind!r} event in {kinds}'
    return kinds.index(kind)


# --- step 4: the classifier g on a synthetic data set D ----------------------------------------

W = 6  # width of the synthetic grid: cell = y * W + x
N_IND = 3


def synthetic_d(rng, signal: dict[int, tuple[int, int]], noise: list[int], n_success=40,
                n_failure=12, reject_value=1):
    """D with ``signal`` cells (cell -> (bit, mean first-visit step)) whose bit reads
    ``1 - reject_value`` in every success and ``reject_value`` in every failure; their other bits
    and every bit of the ``noise`` cells are random."""
    def trace(success: bool) -> EpisodeTrace:
        first_step, first_bits = {}, {}
        for cell, (bit, at) in signal.items():
            bits = int(rng.integers(0, 1 << N_IND)) & ~(1 << bit)
            if (reject_value == 1) != success:
                bits |= 1 << bit
            first_bits[cell] = bits
            first_step[cell] = at + int(rng.integers(-1, 2))
        for k, cell in enumerate(noise):
            first_bits[cell] = int(rng.integers(0, 1 << N_IND))
            first_step[cell] = 20 + k
        return EpisodeTrace(steps=30 if success else 300, success=success, failed=not success,
                            first_step=first_step, first_bits=first_bits)

    return [trace(True) for _ in range(n_success)], [trace(False) for _ in range(n_failure)]


A = 1 * W + 2  # cell (2, 1)
NOISE = [2 * W + 1, 3 * W + 4, 4 * W + 2, 1 * W + 5]


@pytest.mark.parametrize('reject_value', [1, 0])
def test_tree_picks_the_cell_and_bit_that_carry_the_signal(reject_value):
    rng = np.random.default_rng(3)
    successes, failures = synthetic_d(rng, {A: (1, 6)}, NOISE, reject_value=reject_value)
    found = fit_classifier(successes, failures, W, N_IND, RepairConfig(),
                           np.random.default_rng(0))
    assert found is not None
    tree, candidates, order = found
    assert (tree.x, tree.y, tree.bit) == (2, 1, 1)
    assert tree.reject_value == reject_value
    assert tree.accuracy == 1.0
    assert tree.depth == 1 and tree.leaves == 2  # one split separates D
    assert (tree.n_success, tree.n_failure) == (40, 12)
    assert tree.n_features == (1 + len(NOISE)) * N_IND
    # The only candidate is g itself: no noise cell or noise bit splits D like g.
    assert [(c.x, c.y, c.bit) for c in candidates] == [(2, 1, 1)]
    assert set(order) == {A, *NOISE}


def test_d_is_a_data_set_and_step_4_finds_g_on_it():
    """D as an object: a row per activation (successes first), a column per (cell, bit) of the
    cells seen in the failures and some success, NaN where a cell was not passed; step 4 on it
    (``find_percept``, then ``candidate_triggers``) is what ``fit_classifier`` returns."""
    rng = np.random.default_rng(3)
    successes, failures = synthetic_d(rng, {A: (1, 6)}, NOISE)
    unseen = 4 * W + 1
    successes[0].first_bits[unseen], successes[0].first_step[unseen] = 5, 4  # in one success
    rc = RepairConfig()
    d = repair.DataSet.of(successes, failures, N_IND, rc)
    assert d.cells == sorted({A, *NOISE})  # ``unseen`` was in no failure: not a feature
    assert d.X.shape == (52, len(d.cells) * N_IND) and d.y.tolist() == [1] * 40 + [0] * 12
    j = d.column(A, 1)
    assert d.X[:40, j].tolist() == [0.0] * 40 and d.X[40:, j].tolist() == [1.0] * 12
    g = repair.find_percept(d, W, rc, np.random.default_rng(0))
    tree, candidates, order = fit_classifier(successes, failures, W, N_IND, rc,
                                             np.random.default_rng(0))
    assert g == tree
    assert repair.candidate_triggers(d, g, W, rc) == candidates
    assert d.places() == order
    assert repair.find_percept(repair.DataSet.of(successes, [], N_IND, rc), W, rc, rng) is None


def test_candidates_are_every_feature_with_the_same_signal_in_path_order():
    rng = np.random.default_rng(7)
    # Three cells carry the signal on different bits; first visits at steps ~9, ~2 and ~5.
    signal = {A: (1, 9), 3 * W + 1: (2, 2), 2 * W + 4: (0, 5)}
    successes, failures = synthetic_d(rng, signal, NOISE)
    tree, candidates, order = fit_classifier(successes, failures, W, N_IND, RepairConfig(),
                                             np.random.default_rng(0))
    picked = (tree.y * W + tree.x, tree.bit)
    assert picked in {(cell, bit) for cell, (bit, _) in signal.items()}
    assert tree.reject_value == 1 and tree.accuracy == 1.0
    assert [(c.y * W + c.x, c.bit) for c in candidates] == [(3 * W + 1, 2), (2 * W + 4, 0),
                                                            (A, 1)]
    # Each candidate's place along pi is its mean first-visit step in the successes.
    for c in candidates:
        cell = c.y * W + c.x
        assert c.order == pytest.approx(np.mean([s.first_step[cell] for s in successes]))
        assert order[cell] == c.order
    assert [c.order for c in candidates] == sorted(c.order for c in candidates)


def test_a_percept_that_reads_shut_in_a_few_failures_only_is_another_doors():
    """Many successes, where every door reads open, and a few failures: a percept that reads
    shut in two of the eight failures (another door, closed by a button the robot pressed
    while wandering after failing) agrees with g on 152 of 158 rows, but on only 2 of the 8
    where g rejects. It is not a candidate; a percept of g's door (agreeing there too) is."""
    rng = np.random.default_rng(3)
    same, other = 2 * W + 4, 3 * W + 1
    successes, failures = synthetic_d(rng, {A: (1, 6), same: (0, 4)}, NOISE, n_success=150,
                                      n_failure=8)
    for t in successes:
        t.first_bits[other], t.first_step[other] = 0, 2
    for i, t in enumerate(failures):
        t.first_bits[other], t.first_step[other] = int(i < 2), 2
    tree, candidates, _ = fit_classifier(successes, failures, W, N_IND, RepairConfig(),
                                         np.random.default_rng(0))
    assert (tree.y * W + tree.x, tree.bit) in {(A, 1), (same, 0)}
    assert [(c.y * W + c.x, c.bit) for c in candidates] == [(same, 0), (A, 1)]
    # With a looser agreement it is one: the rule leaves it out, not the data.
    loose = RepairConfig(candidate_agreement=0.25)
    assert (other, 0) in {(c.y * W + c.x, c.bit) for c in fit_classifier(
        successes, failures, W, N_IND, loose, np.random.default_rng(0))[1]}


def test_a_percept_that_reads_shut_where_g_reads_open_is_another_doors():
    """A percept shut in every failure, as g is, but shut too in successes where g reads open
    (another door, shut with g's in the failures: a stage closes one, a button pressed by
    chance the other) agrees with g on 152 of 158 rows and on all 8 where g rejects, but on
    only 8 of the 14 where it rejects itself. Two percepts of one door reject together: it is
    not a candidate (on ``d5_nested_loop`` such a percept of door 4 became the trigger of door
    5's contingency, which then fired wherever door 4 was shut and pressed door 5's button)."""
    rng = np.random.default_rng(3)
    same, other = 2 * W + 4, 3 * W + 1
    successes, failures = synthetic_d(rng, {A: (1, 6), same: (0, 4)}, NOISE, n_success=150,
                                      n_failure=8)
    for i, t in enumerate(successes):
        t.first_bits[other], t.first_step[other] = int(i < 6), 2
    for t in failures:
        t.first_bits[other], t.first_step[other] = 1, 2
    tree, candidates, _ = fit_classifier(successes, failures, W, N_IND, RepairConfig(),
                                         np.random.default_rng(0))
    assert (tree.y * W + tree.x, tree.bit) in {(A, 1), (same, 0)}
    assert [(c.y * W + c.x, c.bit) for c in candidates] == [(same, 0), (A, 1)]
    loose = RepairConfig(candidate_agreement=0.5)  # (8 of 14 pass it: the rule, not the data)
    assert (other, 0) in {(c.y * W + c.x, c.bit) for c in fit_classifier(
        successes, failures, W, N_IND, loose, np.random.default_rng(0))[1]}


def test_earlier_triggers_predict_a_takeover_and_start_no_earlier_than_the_button():
    """A merged contingency's parent, cut where the contingency took over (the failures' rows)
    against its activations without a takeover: the percepts outside the zone that predict the
    takeover are the candidates, in path order, from the last one before the place nearest
    the button on; known percepts are left out."""
    rng = np.random.default_rng(5)
    far, before, at = 4 * W + 4, 3 * W + 1, 2 * W + 4  # first visits at ~1, ~2 and ~5
    signal = {far: (0, 1), before: (2, 2), at: (1, 5), A: (1, 9)}
    unfired, fired = synthetic_d(rng, signal, NOISE)
    rc = RepairConfig()
    d = repair.DataSet.of(unfired, fired, N_IND, rc)
    zone = frozenset({A})  # the trigger's cell: its zone starts there
    path = frozenset(d.cells)  # where the parent acts itself

    def found(zone=zone, known=frozenset(), path=path, reject=1):
        return [(c.y * W + c.x, c.bit) for c in repair.earlier_triggers(
            d, reject, zone, W, rc, set(known), restore=(4, 2), path=path)]

    # The button is at ``at``: ``before`` is the last candidate before it, ``far`` is cut.
    assert found() == [(before, 2), (at, 1)]
    assert found(known={(before, 2)}) == [(far, 0), (at, 1)]
    # Only cells where the parent acts (a child's cells are in D too).
    assert found(path=path - {before}) == [(far, 0), (at, 1)]
    # The opposite reading does not predict a takeover; nothing is found in the zone.
    assert found(reject=0) == []
    assert found(zone=frozenset(signal)) == []


def test_an_earlier_trigger_reads_like_the_contingencys_own_trigger():
    """A percept of another door that predicts the takeovers as well (it reads shut in 8 of
    the 12 takeovers, open in every activation without one) agrees with the contingency's
    trigger on 48 of 52 rows, but on only 8 of the 12 where the trigger rejects: it is not a
    candidate once the trigger is given; the trigger's own door's percepts are."""
    rng = np.random.default_rng(5)
    before, at, other = 3 * W + 1, 2 * W + 4, 3 * W + 3
    unfired, fired = synthetic_d(rng, {before: (2, 2), at: (1, 5), A: (1, 9)}, NOISE)
    for t in unfired:
        t.first_bits[other], t.first_step[other] = 0, 3
    for i, t in enumerate(fired):
        t.first_bits[other], t.first_step[other] = int(i < 8), 3
    rc = RepairConfig()
    d = repair.DataSet.of(unfired, fired, N_IND, rc, exclude={(A, 1)})

    def found(trigger):
        return [(c.y * W + c.x, c.bit) for c in repair.earlier_triggers(
            d, 1, frozenset({A}), W, rc, {(A, 1)}, restore=(4, 2), path=frozenset(d.cells),
            trigger=trigger)]

    assert (other, 0) in found(None)
    assert found((A % W, A // W, 1)) == [(before, 2), (at, 1)]


@pytest.mark.parametrize('pressed', [True, False])
def test_an_earlier_trigger_may_disagree_where_the_robot_stepped_on_the_button(pressed):
    """A percept of the trigger's door seen before the button (``before``) reads shut in 6
    activations without a takeover, where the trigger read open: in those the robot stepped on
    the button (5, 2) on its way and opened the door between the two readings. They agree on
    46 of 52 rows, under ``candidate_agreement``; left out of the comparison, on every row, and
    ``before`` is a candidate. The same disagreements without a step on the button are another
    door's: not a candidate."""
    rng = np.random.default_rng(5)
    before, at, button = 3 * W + 1, 2 * W + 4, 2 * W + 5
    unfired, fired = synthetic_d(rng, {before: (2, 2), at: (1, 5), A: (1, 9)}, NOISE)
    for t in unfired[:6]:
        t.first_bits[before] |= 1 << 2
        if pressed:
            t.first_step[button] = 4
    rc = RepairConfig()
    d = repair.DataSet.of(unfired, fired, N_IND, rc, exclude={(A, 1)})
    found = [(c.y * W + c.x, c.bit) for c in repair.earlier_triggers(
        d, 1, frozenset({A}), W, rc, {(A, 1)}, restore=(5, 2), path=frozenset(d.cells),
        trigger=(A % W, A // W, 1))]
    assert ((before, 2) in found) == pressed
    assert (at, 1) in found


def test_cells_rarely_visited_in_failures_are_not_features():
    rng = np.random.default_rng(11)
    successes, failures = synthetic_d(rng, {A: (1, 6)}, NOISE)
    rare = 4 * W + 4  # carries the signal perfectly, but seen in only 2 of the 12 failures
    for t in successes:
        t.first_bits[rare], t.first_step[rare] = 0, 3
    for t in failures[:2]:
        t.first_bits[rare], t.first_step[rare] = 7, 3
    tree, candidates, order = fit_classifier(successes, failures, W, N_IND, RepairConfig(),
                                             np.random.default_rng(0))
    assert rare not in order
    assert (tree.x, tree.y, tree.bit) == (2, 1, 1)
    assert all(c.y * W + c.x != rare for c in candidates)


def test_no_failures_no_successes_or_no_indicators_give_none():
    rng = np.random.default_rng(0)
    successes, failures = synthetic_d(rng, {A: (1, 6)}, NOISE)
    rc = RepairConfig()
    assert fit_classifier(successes, [], W, N_IND, rc, rng) is None
    assert fit_classifier([], failures, W, N_IND, rc, rng) is None
    assert fit_classifier(successes, failures, W, 0, rc, rng) is None


def test_identical_readings_give_none():
    """Successes and failures that read the same bits everywhere: nothing separates them."""
    def trace(success):
        return EpisodeTrace(10 if success else 300, success, not success,
                            {A: 2, 2 * W + 3: 5}, {A: 0b010, 2 * W + 3: 0b101})
    assert fit_classifier([trace(True)] * 30, [trace(False)] * 5, W, N_IND, RepairConfig(),
                          np.random.default_rng(0)) is None


def test_a_constant_reading_seen_more_often_in_failures_is_not_g():
    """Cell A always reads 0 (its door is open); failures wander and always pass it, successes
    pass it a third of the time. Its bits carry no signal, only its visits do."""
    successes = []
    for i in range(50):
        first_step, first_bits = {0: 0, 1: 1, 2: 2}, {0: 0, 1: 0, 2: 0}
        if i % 3 == 0:
            first_step[A], first_bits[A] = 3, 0
        successes.append(EpisodeTrace(3, True, False, first_step, first_bits))
    failures = [EpisodeTrace(300, False, True, {0: 0, 1: 1, 2: 2, A: 3},
                             {0: 0, 1: 0, 2: 0, A: 0}) for _ in range(3)]
    assert fit_classifier(successes, failures, W, N_IND, RepairConfig(),
                          np.random.default_rng(0)) is None


# --- a contingency on hand-fed percepts: arming, zone, firing (steps 5 and 9) -----------------

def percept(x, y, bits, step, watched=-1, end=False, goal=False) -> Percept:
    return Percept(x=x, y=y, indicators=tuple(bits), reward=0.0 if step == 0 else -0.01,
                   episode_start=step == 0, episode_end=end, reached_goal=goal, bumped=False,
                   watched=watched, episode=0, step=step)


def test_r_prime_is_paid_when_the_watched_indicator_reads_what_g_accepts(cfg):
    """Step 5: the subgoal MDP's reward is the world's, plus ``subgoal_reward`` on the step
    where the watched indicator reads other than the rejecting value (not while it is out of
    view)."""
    c = Contingency(index=0, parent=PI, reject_value=1, features={}, zone=frozenset(),
                    trigger=(0, 0, 0), policy=Policy(np.zeros((40, 4)), cfg.repair))
    rc = dataclasses.replace(cfg.repair, subgoal_reward=2.5)
    for watched, restored in ((1, False), (-1, False), (0, True)):
        p = percept(1, 1, [0], 3, watched=watched)
        assert repair.percept_restored(p, c) is restored
        assert repair.subgoal_reward(p, restored, rc) == p.reward + (2.5 if restored else 0.0)


def test_r_prime_charges_a_step_into_another_contingencys_button(cfg):
    """A pi_g that steps onto another contingency's button (its restore cell) toggles that
    door, which the other may have opened: R' charges ``button_cost`` for the step, restored
    or not; nothing elsewhere, and nothing at all at cost 0."""
    c = Contingency(index=0, parent=PI, reject_value=1, features={}, zone=frozenset(),
                    trigger=(0, 0, 0), policy=Policy(np.zeros((40, 4)), cfg.repair))
    rc = dataclasses.replace(cfg.repair, subgoal_reward=2.5, button_cost=0.25)
    p = percept(1, 1, [0], 3, watched=1)
    assert repair.subgoal_reward(p, False, rc, button=True) == pytest.approx(p.reward - 0.25)
    assert repair.subgoal_reward(p, True, rc, button=True) == pytest.approx(p.reward + 2.25)
    assert repair.subgoal_reward(p, False, rc) == p.reward
    free = dataclasses.replace(rc, button_cost=0.0)
    assert repair.subgoal_reward(p, False, free, button=True) == p.reward
    assert repair.percept_restored(p, c) is False


def test_the_buttons_a_pi_g_is_charged_for_are_the_other_live_contingencies(cfg):
    """``_buttons``: the restore cells of every other live contingency (a retired one's not,
    nor one at the pi_g's own button, nor one not yet known); none for pi; the same object
    for the same cells, so the plain run's path rows are kept."""
    learner = ProspectiveLearner(8, 5, 1, cfg, np.random.default_rng(0))
    cells = [(2, 1), (3, 1), (4, 1), (2, 1), None]
    for i, at in enumerate(cells):
        learner.contingencies.append(Contingency(
            index=i, parent=PI if i < 2 else 0, reject_value=1, features={},
            zone=frozenset(), trigger=(0, 0, 0), restore_cell=at,
            policy=Policy(np.zeros((40, 4)), cfg.repair)))
    learner.contingencies[2].retired = True
    first, second, _, same_button, unknown = learner.contingencies
    assert learner._buttons(None) == frozenset()
    assert learner._buttons(first) == {cell8(3, 1)}  # (2, 1) is its own, (4, 1) retired
    assert learner._buttons(second) == {cell8(2, 1)}
    assert learner._buttons(same_button) == {cell8(3, 1)}
    assert learner._buttons(unknown) == {cell8(2, 1), cell8(3, 1)}
    assert learner._buttons(second) is learner._buttons(same_button.__class__(
        **{**vars(second), 'index': 9}))  # equal cells, one object
    row = learner._plain.path(frozenset({cell8(1, 1)}), frozenset({cell8(5, 1)}),
                              learner._buttons(first))
    assert row[cell8(1, 1)] == 1 and row[cell8(5, 1)] == 2
    assert row[cell8(3, 1)] == BUTTON_CELL and row.sum() == 3 + BUTTON_CELL
    learner.rc = dataclasses.replace(cfg.repair, button_cost=0.0)
    assert learner._buttons(first) == frozenset()


def test_a_pi_g_stepping_onto_another_button_backs_up_the_charge(cfg):
    """The Python step backs up R' with the charge: a pi_g whose move right enters the other
    contingency's button learns that move down by the charge more than the world's step."""
    learner = executing_rightwards(cfg)
    q = np.zeros((40, 4))
    q[:, R] = 0.5
    c = Contingency(index=0, parent=PI, reject_value=1, features={cell8(2, 1): 0},
                    zone=frozenset([cell8(2, 1)]), trigger=(2, 1, 0), restore_cell=(6, 3),
                    policy=Policy(q, cfg.repair))
    other = Contingency(index=1, parent=PI, reject_value=1, features={}, zone=frozenset(),
                        trigger=(0, 0, 0), restore_cell=(4, 1),
                        policy=Policy(np.zeros((40, 4)), cfg.repair))
    learner.contingencies += [c, other]
    learner.start_episode(percept(1, 1, [0], 0))
    assert learner.step(percept(2, 1, [1], 1)) == Decision(R, Watch(2, 1, 0))  # c fires
    learner.step(percept(3, 1, [1], 2, watched=1))
    learner.step(percept(4, 1, [1], 3, watched=1))  # onto the other's button
    qc, cost = cfg.q_learning, cfg.repair.button_cost
    assert cost > 0
    # the step from (2, 1): the world's reward; from (3, 1), onto the button: less the charge
    assert q[cell8(2, 1), R] == pytest.approx(0.5 + qc.alpha * (-0.01 + qc.gamma * 0.5 - 0.5))
    assert q[cell8(3, 1), R] == pytest.approx(
        0.5 + qc.alpha * (-0.01 - cost + qc.gamma * 0.5 - 0.5))


def hand_built(cfg, contingencies: list[dict], n_indicators=1, width=8, height=5):
    """A frozen learner whose pi always goes right and whose contingencies are given: each dict
    has features {cell: bit}, zone cells and the action its pi_g always takes."""
    learner = ProspectiveLearner(width, height, n_indicators, cfg, np.random.default_rng(0))
    learner.pi[:] = 0.0
    learner.pi[:, R] = 1.0
    for i, spec in enumerate(contingencies):
        q = np.zeros((width * height, 4))
        q[:, spec['action']] = 1.0
        learner.contingencies.append(Contingency(
            index=i, parent=PI, reject_value=1, features=spec['features'],
            zone=frozenset(spec['zone']), trigger=(0, 0, 0), policy=Policy(q, cfg.repair)))
    learner.mode = EXECUTE
    return learner.frozen(np.random.default_rng(1), 0.0)


def cell8(x, y):
    return y * 8 + x


def executing_rightwards(cfg) -> ProspectiveLearner:
    """A learner past its first context (8 x 5, one indicator bit) whose pi always goes right,
    greedily."""
    learner = ProspectiveLearner(8, 5, 1, cfg, np.random.default_rng(0))
    learner.pi[:] = 0.0
    learner.pi[:, R] = 1.0
    learner.epsilon = 0.0
    learner.mode = EXECUTE
    return learner


def test_contingency_arms_on_a_rejecting_reading_and_fires_in_its_zone(cfg):
    policy = hand_built(cfg, [{'features': {cell8(2, 1): 0}, 'zone': [cell8(3, 1), cell8(3, 2)],
                               'action': D}])
    c = policy.contingencies[0]
    # The start cell is not a feature: nothing armed, pi acts.
    assert policy.start_episode(percept(1, 1, [1], 0)) == Decision(R, None)
    # The feature reads the rejecting value: armed, but this cell is outside the zone.
    assert policy.step(percept(2, 1, [1], 1)) == Decision(R, None)
    assert c.activations == 0
    # Armed and in the zone: pi_g takes over, watching the indicator that armed it (P1).
    assert policy.step(percept(3, 1, [0], 2)) == Decision(D, Watch(2, 1, 0))
    assert c.activations == 1
    # Still rejecting: pi_g keeps control.
    assert policy.step(percept(3, 2, [0], 3, watched=1)) == Decision(D, Watch(2, 1, 0))
    # Restored: pi acts again, and the restored indicator stays in view.
    assert policy.step(percept(3, 3, [0], 4, watched=0)) == Decision(R, Watch(2, 1, 0))
    # Lost again (a step back onto the button, P9): the contingency fires again.
    assert policy.step(percept(4, 3, [0], 5, watched=1)) == Decision(D, Watch(2, 1, 0))
    assert c.activations == 2
    # Restored by that re-fire: pi acts, and the percept is not kept in view a second time
    # (pi's way crosses the button; fired again, it would toggle that door for ever).
    assert policy.step(percept(4, 4, [0], 6, watched=0)) == Decision(R, None)
    assert policy.step(percept(5, 4, [0], 7)) == Decision(R, None)
    assert c.activations == 2


def test_pi_prime_does_not_repeat_greedily_a_move_that_left_it_in_place(cfg):
    """At (3, 1) pi's values favour up, then right, then down (say, up was learned while a
    better way looked better and not tried since). Up leaves the robot there (the next percept
    is at the same cell, a wall): pi' takes its next best move, and leaves out every move that
    bumped (``rules.bumped``); once the robot moves, every move of the new cell counts. Back at
    (3, 1) in the same segment, the moves it chose there before are left out (``rules.looped``):
    the one it has not tried is left."""
    policy = hand_built(cfg, [])
    policy.pi[cell8(3, 1)] = [1.0, 0.2, 0.1, 0.5]  # U, D, L, R
    assert policy.start_episode(percept(3, 1, [0], 0)) == Decision(U, None)
    assert policy.step(percept(3, 1, [0], 1)) == Decision(R, None)  # up bumped: right
    assert policy.step(percept(3, 1, [0], 2)) == Decision(D, None)  # right bumped too: down
    assert policy.step(percept(3, 2, [0], 3)) == Decision(R, None)  # moved: pi's own choice
    policy.pi[cell8(3, 2)] = [1.0, 0.0, 0.0, 0.0]
    assert policy.step(percept(3, 2, [0], 4)) == Decision(U, None)  # a bump of right: up
    assert policy.step(percept(3, 1, [0], 5)) == Decision(L, None)  # back at (3, 1): left


def test_a_greedy_pi_prime_that_cannot_lower_its_values_leaves_a_loop(cfg):
    """A frozen pi' whose values send it right at (3, 1) and left at (4, 1) (values learned
    under door states it cannot see) would step between the two for ever. Back at (3, 1) in
    the same segment it leaves out the move it chose there before and takes its next best
    (``rules.looped``); at (4, 1) likewise. A new episode is a new segment: right again. While
    pi learns off its path, Q-learning can lower the looping values, and the loop stays."""
    def looping(policy):
        policy.pi[:] = 0.0
        policy.pi[:, R] = 1.0
        policy.pi[cell8(3, 1)] = [0.2, 0.5, 0.1, 1.0]  # U, D, L, R
        policy.pi[cell8(4, 1)] = [0.3, 0.1, 1.0, 0.2]
        policy.pi[cell8(4, 2)] = [1.0, 0.0, 0.0, 0.0]
        return policy
    frozen = looping(hand_built(cfg, []))
    assert frozen.start_episode(percept(3, 1, [0], 0)) == Decision(R, None)
    assert frozen.step(percept(4, 1, [0], 1)) == Decision(L, None)
    assert frozen.step(percept(3, 1, [0], 2)) == Decision(D, None)  # right was tried: down
    assert frozen.step(percept(3, 2, [0], 3)) == Decision(R, None)
    assert frozen.step(percept(4, 2, [0], 4)) == Decision(U, None)
    assert frozen.step(percept(4, 1, [0], 5)) == Decision(U, None)  # left was tried: up
    assert frozen.start_episode(percept(3, 1, [0], 0)) == Decision(R, None)  # a new segment
    learner = ProspectiveLearner(8, 5, 1, cfg, np.random.default_rng(0))
    learner.mode, learner.epsilon = EXECUTE, 0.0
    learner.root.path = frozenset([cell8(0, 0)])
    learning = looping(learner)
    assert learning.start_episode(percept(3, 1, [0], 0)) == Decision(R, None)
    assert learning.step(percept(4, 1, [0], 1)) == Decision(L, None)
    assert learning.step(percept(3, 1, [0], 2)) == Decision(R, None)  # off its path: the loop


def test_a_greedy_pi_prime_back_at_a_cell_that_reads_otherwise_may_take_its_old_move(cfg):
    """A button on the only cell in front of its door (the held-out worlds ``u14_d3_k1`` and
    ``u01_d2_k1``): at (3, 1) pi's way is right, through the door, but walking onto the cell
    shut it (the cell reads shut), so right bumps and pi' steps left. Back at (3, 1) the robot
    walked over the button again and the cell reads open: the moves chosen there under the
    other reading are not left out (``rules.looped``), and pi goes right again (before, it had
    left out right and looped until the episode's cap). The moves of both readings are kept: a
    loop that toggles the door on its way and comes back under each reading in turn is still
    left."""
    policy = hand_built(cfg, [])
    policy.pi[cell8(3, 1)] = [0.1, 0.2, 0.5, 1.0]  # U, D, L, R
    policy.pi[cell8(2, 1)] = [0.0, 0.0, 0.0, 1.0]
    assert policy.start_episode(percept(3, 1, [1], 0)) == Decision(R, None)
    assert policy.step(percept(3, 1, [1], 1)) == Decision(L, None)  # right bumped: left
    assert policy.step(percept(2, 1, [1], 2)) == Decision(R, None)  # (2, 1) shows it shut
    assert policy.step(percept(3, 1, [0], 3)) == Decision(R, None)  # reads open: right again
    # Say right bumps under this reading too, and the way back toggles the door once more:
    # back under the first reading, its moves are still left out.
    assert policy.step(percept(3, 1, [0], 4)) == Decision(L, None)
    assert policy.step(percept(2, 1, [0], 5)) == Decision(R, None)
    assert policy.step(percept(3, 1, [1], 6)) == Decision(D, None)


def test_a_segment_ends_where_a_child_hands_back_and_an_exploring_pi_prime_keeps_its_moves(cfg):
    """The loop rule remembers one segment only: pi_g's moves at (3, 2) before it restored its
    percept do not stop pi, which took over again, from choosing the same move there. A pi'
    that explores (however little) keeps every move: coming back proves no loop there. Once
    every move of a cell was tried, the plain argmax is back, a bump's move included."""
    policy = hand_built(cfg, [{'features': {cell8(2, 1): 0}, 'zone': [cell8(3, 1), cell8(3, 2)],
                               'action': D}])
    policy.pi[cell8(3, 2)] = [0.0, 1.0, 0.0, 0.5]  # pi's best at (3, 2) is down, as pi_g's
    assert policy.start_episode(percept(1, 1, [1], 0)) == Decision(R, None)
    assert policy.step(percept(2, 1, [1], 1)) == Decision(R, None)
    assert policy.step(percept(3, 1, [0], 2)) == Decision(D, Watch(2, 1, 0))  # pi_g
    assert policy.step(percept(3, 2, [0], 3, watched=1)) == Decision(D, Watch(2, 1, 0))
    assert policy.step(percept(3, 3, [0], 4, watched=0)) == Decision(R, Watch(2, 1, 0))  # pi
    assert policy.step(percept(3, 2, [0], 5, watched=0)) == Decision(D, Watch(2, 1, 0))
    looping = hand_built(cfg, [])
    looping.pi[cell8(3, 1)] = [0.2, 0.5, 0.1, 1.0]  # U, D, L, R
    looping.pi[cell8(4, 1)] = [0.3, 0.1, 1.0, 0.2]
    exploring = looping.frozen(np.random.default_rng(0), 1e-12)  # greedy but for 1e-12
    assert exploring.start_episode(percept(3, 1, [0], 0)) == Decision(R, None)
    assert exploring.step(percept(4, 1, [0], 1)) == Decision(L, None)
    assert exploring.step(percept(3, 1, [0], 2)) == Decision(R, None)  # right again
    walled = hand_built(cfg, [])
    walled.pi[cell8(3, 1)] = [1.0, 0.4, 0.3, 0.5]  # U, D, L, R
    walled.pi[cell8(3, 2)] = [1.0, 0.0, 0.0, 0.0]
    walled.pi[cell8(2, 1)] = [0.0, 0.0, 0.0, 1.0]
    walled.pi[cell8(4, 1)] = [0.0, 0.0, 1.0, 0.0]
    walled.pi[cell8(3, 0)] = [0.0, 1.0, 0.0, 0.0]
    assert walled.start_episode(percept(3, 1, [0], 0)) == Decision(U, None)
    assert walled.step(percept(3, 0, [0], 1)) == Decision(D, None)
    assert walled.step(percept(3, 1, [0], 2)) == Decision(R, None)  # up was tried
    assert walled.step(percept(4, 1, [0], 3)) == Decision(L, None)
    assert walled.step(percept(3, 1, [0], 4)) == Decision(D, None)
    assert walled.step(percept(3, 2, [0], 5)) == Decision(U, None)
    assert walled.step(percept(3, 1, [0], 6)) == Decision(L, None)  # the one left
    assert walled.step(percept(2, 1, [0], 7)) == Decision(R, None)
    assert walled.step(percept(3, 1, [0], 8)) == Decision(U, None)  # all tried: the argmax
    assert walled.step(percept(3, 1, [0], 9)) == Decision(U, None)  # up bumped: up again


def test_pi_prime_leaves_out_a_bump_only_where_its_value_cannot_fall(cfg):
    """While pi' learns, off pi's path a move that left the robot in place stays a candidate:
    Q-learning lowers its value with each bump until another move leads. On pi's path, where pi
    keeps only what raises its values (P10), and in a frozen pi', the value cannot fall, so the
    bumped move is left out (``rules.bumped``, ``rules.stale``)."""
    def learning(path):
        learner = ProspectiveLearner(8, 5, 1, cfg, np.random.default_rng(0))
        learner.mode, learner.epsilon = EXECUTE, 0.0
        learner.root.path = frozenset(path)
        return learner
    off_path, on_path = learning([cell8(0, 0)]), learning([cell8(3, 1)])
    frozen = hand_built(cfg, [])
    for policy in (off_path, on_path, frozen):
        policy.pi[:] = 0.0
        policy.pi[cell8(3, 1)] = [1.0, 0.2, 0.1, 0.5]  # U, D, L, R
        assert policy.start_episode(percept(3, 1, [0], 0)) == Decision(U, None)
    before = off_path.pi[cell8(3, 1), U]
    assert off_path.step(percept(3, 1, [0], 1)) == Decision(U, None)  # up bumped: up again
    assert off_path.pi[cell8(3, 1), U] < before  # ... at a lower value
    assert on_path.step(percept(3, 1, [0], 1)) == Decision(R, None)  # its next best
    assert on_path.pi[cell8(3, 1), U] == before  # (raise-only: the bump did not lower it)
    assert frozen.step(percept(3, 1, [0], 1)) == Decision(R, None)


@pytest.mark.parametrize('restore_at', [(3, 3), (4, 2)])
def test_a_restore_away_from_the_button_drops_the_feature_and_pays_no_r_prime(cfg, restore_at):
    """A merged contingency knows its button's cell (where its repair saw the percept come
    back). Its percept restored at that cell pays R' and is replayed; restored anywhere else,
    the feature that armed it showed another door: no R', no replay, and that feature no
    longer arms it (the trigger's stays)."""
    learner = ProspectiveLearner(8, 5, 1, cfg, np.random.default_rng(0))
    learner.pi[:] = 0.0
    learner.pi[:, R] = 1.0
    learner.epsilon = 0.0
    q = np.zeros((40, 4))
    q[:, D] = 0.5
    c = Contingency(index=0, parent=PI, reject_value=1,
                    features={cell8(2, 1): 0, cell8(2, 2): 0}, zone=frozenset([cell8(3, 1)]),
                    trigger=(2, 2, 0), restore_cell=(3, 3), policy=Policy(q, cfg.repair))
    learner.contingencies.append(c)
    learner.mode = EXECUTE
    learner.start_episode(percept(1, 1, [0], 0))
    learner.step(percept(2, 1, [1], 1))  # armed by (2, 1)
    assert learner.step(percept(3, 1, [0], 2)) == Decision(D, Watch(2, 1, 0))
    learner.step(percept(3, 2, [0], 3, watched=1))
    before = q[cell8(3, 2)].copy()
    learner.step(percept(*restore_at, [0], 4, watched=0))  # restored
    raised = q[cell8(3, 2), D] - before[D]
    dropped = [e for e in learner.events if e['event'] == 'feature_dropped']
    if restore_at == (3, 3):
        assert raised > 0.04 and cell8(2, 1) in c.features and not dropped
    else:
        assert raised < 0 and cell8(2, 1) not in c.features and cell8(2, 2) in c.features
        assert [(e['x'], e['y'], e['restored_at']) for e in dropped] == [(2, 1, [4, 2])]


@pytest.mark.parametrize('case', ['merged', 'repair', 'own step', 'repair at its button',
                                  'later step'])
def test_a_percept_restored_while_a_child_acted_measures_nothing(cfg, case):
    """While a child acts, the robot keeps the child's percept in view, not its parent's. A
    parent pi_g whose percept reads restored on its first step after the child handed back
    cannot tell where it came back (here, at the child's button, or on its way): unless the
    robot stands at its known button, it earns no R', drops no feature, and measures nothing
    for a repair (on ``d9_corridor`` the first such restore fixed door 2's button at the cell
    of the hand-back, every true restore then counted as another door's, and the repair was
    given up). Here g fires at (2, 1), the child at (2, 2); the child restores at its button
    (3, 2) and hands back, and g's next step, to (3, 3), reads its percept restored. In
    'later step' it reads restored a step later, at (3, 4), away from its button: a restore
    in view, so another door's (as in the test of a restore away from the button above)."""
    learner = executing_rightwards(cfg)
    q_child = np.zeros((40, 4))
    q_child[:, R] = 1.0
    child = Contingency(index=0, parent=PI, reject_value=1, features={cell8(2, 2): 0},
                        zone=frozenset([cell8(2, 2)]), trigger=(2, 2, 0), restore_cell=(3, 2),
                        policy=Policy(q_child, cfg.repair))
    q = np.zeros((40, 4))
    q[:, D] = 0.5
    button = {'merged': (5, 3), 'repair': None, 'own step': (3, 3),
              'repair at its button': (3, 3), 'later step': (5, 3)}[case]
    in_repair = case.startswith('repair')
    features = {cell8(1, 1): 0, cell8(2, 1): 0}  # its trigger's and another (it arms it here)
    g = Contingency(index=1, parent=PI, reject_value=1, features=dict(features),
                    zone=frozenset([cell8(2, 1)]), trigger=(1, 1, 0),
                    restore_cell=None if in_repair else button, policy=Policy(q, cfg.repair))
    learner.contingencies.append(child)
    if in_repair:  # g is the pi_g being learned, from its one candidate (2, 1)
        record = repair.RepairRecord(index=0, policy=PI, failure_episodes=[], tree_episode=0,
                                     candidates=[repair.Candidate(2, 1, 0, 1.0, is_g=True)])
        learner._repair = repair._RepairState(record, g, {cell8(2, 1): 1.0}, 8, cfg.repair)
        learner.mode = repair.REPAIR
        if button is not None:  # an earlier run showed the button: this run measures
            assert learner._repair.restored_at(*button, record.candidates[0])
    else:
        learner.contingencies.append(g)
    known = cfg.repair.known_visits
    g.policy.visited[cell8(3, 2)] = known  # g knows its way from there
    learner.root.visited[cell8(3, 3)] = learner.root.visited[cell8(3, 4)] = known  # pi here
    learner.start_episode(percept(1, 1, [0], 0))
    assert learner.step(percept(2, 1, [1], 1)) == Decision(D, Watch(2, 1, 0))  # g fires
    assert learner.step(percept(2, 2, [1], 2, watched=1)) == Decision(R, Watch(2, 2, 0))
    assert learner.step(percept(3, 2, [0], 3, watched=0)) == Decision(D, Watch(2, 1, 0))
    if case == 'later step':
        assert learner.step(percept(3, 3, [0], 4, watched=1)) == Decision(D, Watch(2, 1, 0))
        learner.step(percept(3, 4, [0], 5, watched=0))  # restored, in view
    else:
        learner.step(percept(3, 3, [0], 4, watched=0))  # g's percept reads restored
    assert [f.key for f in learner._ep.stack] == [PI]  # g handed back in every case
    by_child = [(e['x'], e['y'], e['child']) for e in learner.events
                if e['event'] == 'restored_by_child']
    dropped = [(e['x'], e['y']) for e in learner.events if e['event'] == 'feature_dropped']
    if case == 'later step':  # another door's: no R', and (2, 1) no longer arms it
        assert not by_child and dropped == [(2, 1)] and q[cell8(3, 3), D] < 0.5
        return
    assert not dropped and g.features == features
    if case in ('own step', 'repair at its button'):  # it stands at its button: its own, R'
        assert not by_child and q[cell8(3, 2), D] > 0.5
    else:
        assert by_child == [(3, 3, 0)] and q[cell8(3, 2), D] == 0.5
    if case == 'repair':  # no button, no cost, no length measured
        assert record.restore_cell is None and not record.candidates[0].lengths
    if case == 'repair at its button':
        assert record.candidates[0].restore_steps == [4] and record.candidates[0].lengths == [2]


@pytest.mark.parametrize('case', ['merged', 'searched', 'served', 'another armed',
                                  'another removed'])
def test_a_pi_g_back_on_its_parents_path_past_the_door_hands_back(cfg, case):
    """A merged pi_g that steps into one of its ``rejoin`` cells (its parent's path where the
    failures it was learned from never came) has gone round its door: R' is paid and its way
    replayed as for a restore, and it hands back there with its percept still rejecting, kept
    in view by nothing; it stays armed but no longer fires on top of that activation of its
    parent. While a trigger search for it is under way ('searched'), the cell ends nothing (the
    search measures restores), nor when it fired on top of a policy that serves its parent
    ('served': another contingency of pi, learned after it, whose way is not pi's path), nor
    while another contingency is armed ('another armed': a door still to be opened, whose
    compensatory policy may need this door open on its way), unless that one has been removed
    since ('another removed')."""
    learner = executing_rightwards(cfg)
    q = np.zeros((40, 4))
    q[:, D] = 0.5
    c = Contingency(index=0, parent=PI, reject_value=1, features={cell8(2, 1): 0},
                    zone=frozenset([cell8(2, 1), cell8(3, 3)]), trigger=(2, 1, 0),
                    restore_cell=(2, 4), rejoin=frozenset([cell8(2, 3)]),
                    policy=Policy(q, cfg.repair))
    learner.contingencies.append(c)
    if case == 'searched':
        record = repair.RepairRecord(index=0, policy=PI, failure_episodes=[], tree_episode=0,
                                     candidates=[repair.Candidate(2, 1, 0, 1.0, is_g=True)],
                                     refines=0)
        learner._repair = repair._RepairState(record, c, {cell8(2, 1): 1.0}, 8, cfg.repair)
        learner.mode = repair.REPAIR
    under = [PI]
    if case == 'served':  # another door's contingency fires at the start; c on top of it
        q1 = np.zeros((40, 4))
        q1[:, R] = 1.0
        learner.contingencies.append(Contingency(
            index=1, parent=PI, reject_value=1, features={cell8(1, 1): 0},
            zone=frozenset([cell8(1, 1)]), trigger=(1, 1, 0), restore_cell=(6, 1),
            policy=Policy(q1, cfg.repair)))
        under = [PI, 1]
        assert learner.start_episode(percept(1, 1, [1], 0)) == Decision(R, Watch(1, 1, 0))
    elif case in ('another armed', 'another removed'):  # armed at the start, its zone far off
        learner.contingencies.append(Contingency(
            index=1, parent=PI, reject_value=1, features={cell8(1, 1): 0},
            zone=frozenset([cell8(7, 4)]), trigger=(1, 1, 0), restore_cell=(6, 1),
            policy=Policy(np.zeros((40, 4)), cfg.repair)))
        assert learner.start_episode(percept(1, 1, [1], 0)) == Decision(R, None)
        assert 1 in learner._ep.armed
        learner.contingencies[1].retired = case == 'another removed'
    else:
        learner.start_episode(percept(1, 1, [0], 0))
    assert learner.step(percept(2, 1, [1], 1, watched=1)) == Decision(D, Watch(2, 1, 0))  # fires
    assert learner.step(percept(2, 2, [0], 2, watched=1)) == Decision(D, Watch(2, 1, 0))
    d = learner.step(percept(2, 3, [0], 3, watched=1))  # a rejoin cell, the door still shut
    rejoined = [(e['x'], e['y']) for e in learner.events if e['event'] == 'contingency_rejoined']
    if case not in ('merged', 'another removed'):
        assert d == Decision(D, Watch(2, 1, 0))
        assert [f.key for f in learner._ep.stack] == [*under, 0]
        assert not rejoined and c.rejoins == 0 and q[cell8(2, 2), D] < 0.5
        return
    assert d == Decision(R, None)  # pi acts, and nothing keeps the shut door's percept in view
    assert [f.key for f in learner._ep.stack] == [PI] and c.rejoins == 1
    assert rejoined == [(2, 3)]
    assert q[cell8(2, 2), D] > 0.5  # R' reached the step before, and its replay the first
    assert q[cell8(2, 1), D] > 0.5
    if case != 'merged':
        return
    # pi's segment from here is held to pi's own budget, not to returns from c's button (it
    # has none: an infinite budget would never fail).
    learner.root.baseline.extend([6, 6])
    assert learner._budget(learner._ep.stack[-1]) == learner.root.budget() < math.inf
    # Still armed, but in its zone again it does not fire on top of this activation of pi.
    assert learner.step(percept(3, 3, [0], 4)) == Decision(R, None)
    assert c.activations == 1 and 0 in learner._ep.armed
    # Going round restored nothing: no vote for the feature that armed it, no restore for the
    # undo rule, and pi's way on to the goal is not a return from its button.
    assert learner.judging and c.votes == {}
    other = contingency8(cfg, 1, features={cell8(7, 4): 0})
    other.restore_cell = c.restore_cell
    learner.contingencies.append(other)
    frame = learner._ep.stack[-1]
    frame.handoffs[(0, 1)] = frame.handoffs[(1, 0)] = cfg.repair.undo_handoffs
    assert learner._undoes(frame, other) is None and not other.retired
    learner.contingencies.pop()
    learner.step(percept(4, 3, [0], 5))
    assert learner.step(percept(5, 3, [0], 6, end=True, goal=True)) is None
    assert list(c.returns) == []


def test_a_way_round_the_door_beats_its_button(cfg):
    """On a map where going round a shut door is shorter than pressing its button (ROUND_MAP),
    the contingency is learned as before (its repair measures restores at the button), and
    its merged pi_g, on its way round to the button, comes back to pi's path past the door and
    hands back there: greedy with the door shut, the hybrid policy goes round, 15 steps (the
    optimum) instead of 21. Its rejoin cells are pi's path from the door on, none before it. The
    compiled executor declines the step into a rejoin cell: the run equals the Python step's,
    episode by episode."""
    gmap = parse_map(ROUND_MAP, 'round.txt')
    c = small_cfg(cfg)
    stages = [ALL_OPEN, {'name': 'close_door_1', 'closed': [1]},
              {'name': 'random', 'p_closed': 0.5}]
    cur = make_curriculum(gmap, stages, 600)
    result, learner = run_keeping_learner(gmap, c, 0, cur)
    assert optimal_steps(gmap).tolist() == [11, 15]
    assert [k.restore_cell for k in learner.contingencies] == [(7, 1)]
    rejoin = learner.contingencies[0].rejoin
    past = {gmap.cell(x, 2) for x in range(5, 13)}  # the door cell and the goal too
    assert gmap.cell(9, 2) in rejoin and rejoin <= past
    rejoined = [(e['x'], e['y']) for e in result['details']['events']
                if e['event'] == 'contingency_rejoined']
    assert rejoined == [(9, 2)]
    assert result['greedy_success'].all() and result['greedy_steps'].tolist() == [11, 15]
    run = rollout(gmap, c, result['details']['indicators'], learner, mask=1)
    assert run.reached_goal and gmap.button_cells[0] not in run.cells
    ref = prospective.run_prospective_trial('prospective', gmap, c, 0, 0, cur.episodes,
                                            curriculum=cur, fast=False)
    for key in ('reward', 'steps', 'greedy_steps', 'epsilon_steps'):
        np.testing.assert_array_equal(result[key], ref[key], err_msg=key)
    assert result['details']['events'] == ref['details']['events']


def test_a_rejoin_refused_while_another_contingency_is_armed_runs_as_the_python_step(cfg):
    """The compiled executor declines every step of a pi_g into one of its rejoin cells; the
    Python step then decides (ROUND_TWO_MAP: with door 2's contingency armed, door 1's pi_g
    walks on instead of handing back). Both outcomes occur in the run, and the run with the
    executor equals the Python step's, episode by episode."""
    gmap = parse_map(ROUND_TWO_MAP, 'round_two.txt')
    c = small_cfg(cfg)
    stages = [ALL_OPEN, {'name': 'close_door_1', 'closed': [1]},
              {'name': 'close_door_2', 'closed': [2]}, {'name': 'random', 'p_closed': 0.5}]
    cur = make_curriculum(gmap, stages, 900)
    ends = []
    rejoins = repair.hybrid.HybridPolicy._rejoins

    def noting(self, k, cell):
        ended = rejoins(self, k, cell)
        if cell in self._rejoin(k):
            ends.append(ended)
        return ended

    runs = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(repair.hybrid.HybridPolicy, '_rejoins', noting)
        for fast in (True, False):
            runs.append(prospective.run_prospective_trial('prospective', gmap, c, 0, 0,
                                                          cur.episodes, curriculum=cur,
                                                          fast=fast))
    assert True in ends and False in ends
    fast, ref = runs
    for key in ('reward', 'steps', 'greedy_steps', 'epsilon_steps'):
        np.testing.assert_array_equal(fast[key], ref[key], err_msg=key)
    assert fast['details']['events'] == ref['details']['events']
    assert fast['greedy_success'].all()


def test_contingency_does_not_fire_when_its_percept_accepts(cfg):
    policy = hand_built(cfg, [{'features': {cell8(2, 1): 0}, 'zone': [cell8(2, 1), cell8(3, 1)],
                               'action': D}])
    assert policy.start_episode(percept(1, 1, [0], 0)) == Decision(R, None)
    assert policy.step(percept(2, 1, [0], 1)) == Decision(R, None)
    assert policy.step(percept(3, 1, [0], 2)) == Decision(R, None)
    assert policy.contingencies[0].activations == 0


def test_accepting_reading_disarms_before_the_zone(cfg):
    policy = hand_built(cfg, [{'features': {cell8(2, 1): 0, cell8(2, 2): 0},
                               'zone': [cell8(3, 2)], 'action': D}])
    policy.start_episode(percept(1, 1, [0], 0))
    assert policy.step(percept(2, 1, [1], 1)) == Decision(R, None)  # armed
    assert policy.step(percept(2, 2, [0], 2)) == Decision(R, None)  # disarmed
    assert policy.step(percept(3, 2, [0], 3)) == Decision(R, None)  # in the zone: no fire
    assert policy.contingencies[0].activations == 0


def test_older_contingency_fires_on_top_of_a_running_one(cfg):
    """A button behind a door: pi_g of contingency 1 walks into contingency 0's zone with its
    percept rejecting; contingency 0 runs on top of it, hands control back to contingency 1
    when it restored its percept, and contingency 1 hands it back to pi."""
    policy = hand_built(cfg, [
        {'features': {cell8(3, 1): 0}, 'zone': [cell8(3, 1)], 'action': U},
        {'features': {cell8(1, 1): 1}, 'zone': [cell8(1, 1)], 'action': D},
    ], n_indicators=2)
    c0, c1 = policy.contingencies
    assert policy.start_episode(percept(1, 1, [0, 1], 0)) == Decision(D, Watch(1, 1, 1))
    assert policy.step(percept(3, 1, [1, 1], 1, watched=1)) == Decision(U, Watch(3, 1, 0))
    assert (c0.activations, c1.activations) == (1, 1)
    # Contingency 0 restores its percept: contingency 1 goes on where it was interrupted.
    assert policy.step(percept(3, 0, [0, 0], 2, watched=0)) == Decision(D, Watch(1, 1, 1))
    # Contingency 1 restores its own: pi acts, keeping that indicator in view.
    assert policy.step(percept(3, 1, [0, 0], 3, watched=0)) == Decision(R, Watch(1, 1, 1))
    assert (c0.activations, c1.activations) == (1, 1)


def test_newer_contingency_does_not_interrupt_an_older_one(cfg):
    policy = hand_built(cfg, [
        {'features': {cell8(1, 1): 0}, 'zone': [cell8(1, 1), cell8(2, 1)], 'action': D},
        {'features': {cell8(2, 1): 1}, 'zone': [cell8(2, 1)], 'action': U},
    ], n_indicators=2)
    assert policy.start_episode(percept(1, 1, [1, 0], 0)) == Decision(D, Watch(1, 1, 0))
    # Contingency 1's percept rejects in its zone while contingency 0 has not restored its own:
    # contingency 0 keeps control.
    assert policy.step(percept(2, 1, [1, 1], 1, watched=1)) == Decision(D, Watch(1, 1, 0))



def test_the_way_back_includes_a_nested_childs_steps(cfg):
    """pi_g of contingency 1 is interrupted by contingency 0 on its way to its button; once it
    restores its percept it retraces its way to where pi knows its way, the child's steps
    included, so each move of the way back goes to an adjacent cell."""
    policy = hand_built(cfg, [
        {'features': {cell8(1, 2): 0}, 'zone': [cell8(1, 2), cell8(2, 2)], 'action': R},
        {'features': {cell8(1, 1): 1}, 'zone': [cell8(1, 1)], 'action': D},
    ], n_indicators=2)
    policy.root.visited = {cell8(1, 1): 10**6}  # pi knows its way at the start only
    assert policy.start_episode(percept(1, 1, [0, 1], 0)) == Decision(D, Watch(1, 1, 1))
    assert policy.step(percept(1, 2, [1, 1], 1, watched=1)) == Decision(R, Watch(1, 2, 0))
    # Contingency 0 restores: contingency 1 goes on down.
    assert policy.step(percept(2, 2, [0, 0], 2, watched=0)) == Decision(D, Watch(1, 1, 1))
    # Contingency 1 restores at (2, 3): the way back is (2, 2), (1, 2), (1, 1).
    assert policy.step(percept(2, 3, [0, 0], 3, watched=0)) == Decision(U, Watch(1, 1, 1))
    assert policy._ep.stack[-1].route == [cell8(2, 2), cell8(1, 2), cell8(1, 1)]
    assert policy.step(percept(2, 2, [0, 0], 4, watched=0)) == Decision(L, Watch(1, 1, 1))
    assert policy.step(percept(1, 2, [0, 0], 5, watched=0)) == Decision(U, Watch(1, 1, 1))
    # Back where pi knows its way: pi acts, the restored indicator in view.
    assert policy.step(percept(1, 1, [0, 0], 6, watched=0)) == Decision(R, Watch(1, 1, 1))
    assert len(policy._ep.stack) == 1


def test_a_policy_knows_only_the_cells_where_it_chose_a_move(cfg):
    """A child's steps belong to its parent's activation (their percepts are in D), but they
    are not where the parent knows its way (``Policy.passed``) nor its path (P10): on
    ``d3_nested_near`` a child's return at its button, a cell only the child had walked, left
    its parent there to loop greedily against a wall. (A learner that learns: one that does
    not judges nothing and notes none of this.)"""
    policy = hand_built(cfg, [
        {'features': {cell8(1, 2): 0}, 'zone': [cell8(1, 2), cell8(2, 2)], 'action': R},
        {'features': {cell8(1, 1): 1}, 'zone': [cell8(1, 1)], 'action': D},
    ], n_indicators=2)
    policy.learning = True
    c0, c1 = policy.contingencies
    policy.start_episode(percept(1, 1, [0, 1], 0))  # contingency 1 acts at (1, 1)
    policy.step(percept(1, 2, [1, 1], 1, watched=1))  # contingency 0 on top of it at (1, 2)
    policy.step(percept(2, 2, [0, 0], 2, watched=0))  # restored: contingency 1 acts at (2, 2)
    frame = policy._ep.stack[-1]
    assert frame.contingency is c1
    assert set(frame.first_step) == {cell8(1, 1), cell8(1, 2), cell8(2, 2)}
    assert frame.own_cells == {cell8(1, 1), cell8(2, 2)}
    trace = policy._trace(frame, True)
    learned = Policy(np.zeros((40, 4)), cfg.repair)
    learned.passed(trace)
    assert set(learned.visited) == {cell8(1, 1), cell8(2, 2)}
    assert repair.common_path([trace]) == frozenset({cell8(1, 1), cell8(2, 2)})
    # An activation with no child knows every cell it passed.
    alone = EpisodeTrace(2, True, False, {1: 0, 2: 1}, {1: 0, 2: 0})
    assert repair.common_path([alone]) == frozenset({1, 2})


def test_a_way_back_moved_off_by_a_child_hands_over(cfg):
    """A child that takes pi_g off its way back leaves it where no move along that way is one
    step: pi_g hands control back there instead of walking into a wall."""
    policy = hand_built(cfg, [
        {'features': {cell8(6, 3): 0}, 'zone': [cell8(6, 3)], 'action': R},
        {'features': {cell8(1, 1): 1}, 'zone': [cell8(1, 1)], 'action': D},
    ], n_indicators=2)
    policy.root.visited = {cell8(1, 1): 10**6}
    policy.start_episode(percept(1, 1, [0, 1], 0))
    policy.step(percept(1, 2, [0, 1], 1, watched=1))
    # Contingency 1 restores at (1, 3); its way back is (1, 2), (1, 1).
    assert policy.step(percept(1, 3, [0, 0], 2, watched=0)) == Decision(U, Watch(1, 1, 1))
    assert policy._ep.stack[-1].route == [cell8(1, 2), cell8(1, 1)]
    # Its next cell to retrace is two steps away (as after a child moved it): pi acts.
    policy._ep.stack[-1].route = [cell8(1, 1)]
    d = policy._decide(percept(1, 3, [0, 0], 3, watched=0))
    assert len(policy._ep.stack) == 1 and d.action == R


def test_the_monitor_stays_quiet_while_a_held_back_percept_is_in_view(cfg):
    """After contingency 0 restored its percept pi keeps it in view (the monitor, P9); while a
    check holds contingency 1 back, the world reports the held-back percept instead, and its
    reading must not re-fire contingency 0."""
    policy = hand_built(cfg, [
        {'features': {cell8(1, 1): 0}, 'zone': [cell8(1, 1)], 'action': D},
        {'features': {cell8(5, 1): 1}, 'zone': [cell8(6, 1)], 'action': U},
    ], n_indicators=2)
    c0, c1 = policy.contingencies
    assert policy.start_episode(percept(1, 1, [1, 0], 0)) == Decision(D, Watch(1, 1, 0))
    assert policy.step(percept(1, 2, [0, 0], 1, watched=0)) == Decision(R, Watch(1, 1, 0))
    ep = policy._ep
    ep.held_back, ep.held_watch, ep.held_rejecting = c1, Watch(5, 1, 1), True
    # The held-back percept rejects (1, which is also what contingency 0 rejects).
    assert policy.step(percept(2, 2, [0, 0], 2, watched=1)) == Decision(R, Watch(5, 1, 1))
    assert c0.activations == 1 and len(ep.stack) == 1


def test_a_repair_starts_when_the_episode_ends(cfg):
    """A policy found failing in the middle of an episode (a contingency judged on its return)
    is repaired from the next episode on: the tree is fitted when the episode ends."""
    learner = ProspectiveLearner(8, 5, 1, cfg, np.random.default_rng(0))
    learner.mode = EXECUTE
    learner.start_episode(percept(1, 1, [0], 0))
    failed = EpisodeTrace(steps=50, success=False, failed=True, first_step={cell8(1, 1): 0},
                          first_bits={cell8(1, 1): 0})
    for _ in range(cfg.repair.repeated_failures):
        learner._outcome(learner.root, failed, PI)
    assert learner.root.failing()
    assert 'no_percept_found' not in event_kinds(learner.events)
    learner.step(percept(2, 1, [0], 1, end=True))
    assert 'no_percept_found' in event_kinds(learner.events)
    assert learner._pending is None



def test_a_compensatory_policy_failing_greedily_with_no_percept_to_blame_relearns(cfg):
    """pi_g's values on its path may only rise (P10), so a wrong way learned there (a loop)
    would stay for good: when its greedy runs fail and no percept tells the failures from its
    successes, it learns freely again; pi never does (its path is what P10 protects)."""
    learner = ProspectiveLearner(8, 5, 1, cfg, np.random.default_rng(0))
    learner.mode = EXECUTE
    pi_g = Policy(np.zeros((40, 4)), cfg.repair)
    pi_g.path = frozenset({cell8(1, 1), cell8(2, 1)})
    learner.contingencies.append(Contingency(
        index=0, parent=PI, reject_value=1, features={}, zone=frozenset(), trigger=(1, 1, 0),
        policy=pi_g))
    learner.root.path = frozenset({cell8(1, 1), cell8(2, 1)})

    def trace(success, greedy):  # the same readings in every activation: nothing to blame
        return EpisodeTrace(steps=5 if success else 50, success=success, failed=not success,
                            first_step={cell8(1, 1): 0, cell8(2, 1): 1},
                            first_bits={cell8(1, 1): 0, cell8(2, 1): 1}, greedy=greedy)

    for policy, key in ((learner.root, PI), (pi_g, 0)):
        policy.snapshot.extend(trace(True, False) for _ in range(10))
        policy.failures = [trace(False, True) for _ in range(5)]
        learner._start_repair(policy, key)
    assert learner._repair is None
    assert learner.root.path  # pi keeps its protected path
    assert pi_g.path == frozenset()
    assert [e['policy'] for e in learner.events if e['event'] == 'policy_relearns'] == [0]



def test_a_percept_that_arms_only_failures_is_dropped(cfg):
    """A feature of a contingency that armed ``feature_strikes`` failed activations and never a
    restore shows another door: it no longer arms the contingency. Its trigger's percept stays,
    and so does a feature that restored once."""
    learner = ProspectiveLearner(8, 5, 1, cfg, np.random.default_rng(0))
    learner.mode = EXECUTE
    c = Contingency(index=0, parent=PI, reject_value=1,
                    features={cell8(1, 1): 0, cell8(2, 1): 0, cell8(3, 1): 0},
                    zone=frozenset(), trigger=(1, 1, 0), policy=Policy(np.zeros((40, 4)),
                                                                      cfg.repair))
    learner._vote(c, Watch(3, 1, 0), True)
    for _ in range(cfg.repair.feature_strikes):
        for x in (1, 2, 3):
            learner._vote(c, Watch(x, 1, 0), False)
    assert set(c.features) == {cell8(1, 1), cell8(3, 1)}
    dropped = [e for e in learner.events if e['event'] == 'feature_dropped']
    assert [(e['x'], e['y']) for e in dropped] == [(2, 1)]


def contingency8(cfg, index: int, parent: int = PI, reject_value: int = 1,
                 features: dict | None = None) -> Contingency:
    return Contingency(index=index, parent=parent, reject_value=reject_value,
                       features=features or {cell8(1 + index, 1): 0}, zone=frozenset(),
                       trigger=(1 + index, 1, 0), restore_cell=(6, 3),
                       policy=Policy(np.zeros((40, 4)), cfg.repair))


def test_two_contingencies_that_undo_each_other_lose_the_newer(cfg):
    """Each of two contingencies of pi takes over right after the other's restore (a button
    that opens one's door closes the other's, or both readings of one door became percepts):
    after ``undo_handoffs`` such hand-overs each in one activation, the newer is removed and
    its percepts are left out of pi's later trees; the older keeps firing."""
    learner = ProspectiveLearner(8, 5, 1, cfg, np.random.default_rng(0))
    learner.mode = EXECUTE
    old, new = contingency8(cfg, 0), contingency8(cfg, 1, reject_value=0)
    learner.contingencies = [old, new]
    learner.root.given_up = set(new.features.items()) | {(cell8(7, 4), 0)}  # (say)
    frame = repair._Frame(None, None, 0)
    removed = []
    for _ in range(cfg.repair.undo_handoffs):
        for fires, after in ((new, old), (old, new)):
            frame.after = after
            removed.append(learner._undoes(frame, fires))
    assert removed[:-1] == [None] * (2 * cfg.repair.undo_handoffs - 1)
    assert removed[-1] is new and new.retired and not old.retired
    assert learner.root.futile == set(new.features.items())
    assert learner.root.given_up == {(cell8(7, 4), 0)}  # its percepts are never retried
    [event] = [e for e in learner.events if e['event'] == 'contingency_removed']
    assert event['contingency'] == 1 and event['undoes'] == 0
    # the one about to fire is the older: the newer, which just handed back, is removed
    frame = repair._Frame(None, None, 0)
    a, b = contingency8(cfg, 2), contingency8(cfg, 3)
    learner.contingencies += [a, b]
    for _ in range(cfg.repair.undo_handoffs - 1):
        for fires, after in ((b, a), (a, b)):
            frame.after = after
            assert learner._undoes(frame, fires) is None
    frame.after = a
    assert learner._undoes(frame, b) is None
    frame.after = b
    assert learner._undoes(frame, a) is b  # a, the older, fires; b is removed
    assert b.retired and not a.retired


def test_a_percept_that_rejects_what_a_merged_contingency_restores_is_refused(cfg):
    """The policy fails when A reads 0, where a merged contingency's feature F (another cell of
    the same door: it reads like A wherever both are seen) rejects 1 and so restores 0. A
    contingency on A would press that one's button back and the two would take turns: step 4
    leaves A out and learns the tree again, refusing every percept of that door (B, F too);
    with nothing else to blame it finds none. A contingency rejecting the same reading as g,
    or one of another door, refuses nothing."""
    rng = np.random.default_rng(3)
    B, F, G = 3 * W + 1, 5 * W + 3, 5 * W + 5
    successes, failures = synthetic_d(rng, {A: (1, 6), B: (0, 4)}, NOISE, reject_value=0)
    for t in (*successes, *failures):
        t.first_bits[F], t.first_step[F] = ((t.first_bits[A] >> 1) & 1) << 2, 3
        t.first_bits[G], t.first_step[G] = int(rng.integers(0, 1 << N_IND)), 5

    def learned(reject_value: int, features: dict[int, int]):
        learner = ProspectiveLearner(W, 6, N_IND, cfg, np.random.default_rng(0))
        learner.contingencies = [Contingency(
            index=0, parent=PI, reject_value=reject_value, features=features, zone=frozenset(),
            trigger=(F % W, F // W, 2), restore_cell=(0, 0),
            policy=Policy(np.zeros((6 * W, 4)), cfg.repair))]
        d, g = learner._find_percept(successes, failures, set())
        refused = [(e['y'] * W + e['x'], e['bit']) for e in learner.events
                   if e['event'] == 'percept_refused']
        return g, refused

    g, refused = learned(1, {F: 2})
    assert g is None and refused and set(refused) <= {(A, 1), (B, 0), (F, 2)}
    for reject_value, features in ((0, {F: 2}), (1, {G: 0})):
        g, refused = learned(reject_value, features)
        assert refused == [] and g is not None and g.reject_value == 0
        assert (g.y * W + g.x, g.bit) in {(A, 1), (B, 0), (F, 2)}


def took_over_in_half(cfg):
    """A learner on the 8 x 5 grid whose contingency 1 (pi's, trigger (5, 1), zone (5, 1) and
    (6, 1), button (6, 3)) took over in 10 of pi's activations and not in 10 others; in the
    first, cell (2, 1) read 1 on bit 0 before the takeover, in the others 0."""
    learner = ProspectiveLearner(8, 5, 1, cfg, np.random.default_rng(0))
    learner.mode = EXECUTE
    path = [cell8(x, 1) for x in range(7)]
    learner.root.path = frozenset(path)
    older = contingency8(cfg, 0)
    c = contingency8(cfg, 1, features={cell8(5, 1): 0})
    c.trigger, c.zone = (5, 1, 0), frozenset({cell8(5, 1), cell8(6, 1)})
    c.measured_steps, c.fire_step, c.measured_length = 9.0, 5.0, 4.0
    learner.contingencies = [older, c]
    for took_over in (True, False):
        for _ in range(10):
            cells = path[:5] if took_over else path
            bits = {cell: int(took_over and cell == cell8(2, 1)) for cell in cells}
            trace = EpisodeTrace(len(cells), True, False, {cell: i for i, cell in
                                                            enumerate(cells)}, bits)
            (c.fired if took_over else c.unfired).append(trace)
    return learner, older, c


def searching_earlier(cfg):
    """``took_over_in_half``, its search for an earlier trigger started."""
    learner, older, c = took_over_in_half(cfg)
    assert learner._search_earlier(c)
    return learner, older, c


def test_a_look_for_an_earlier_trigger_waits_for_activations_without_a_takeover(cfg):
    """A contingency learned while a stage keeps its door shut takes over in every activation
    of its parent: with nothing to compare, no look is made, and none of its few looks is
    spent. The first look once activations without a takeover are kept starts a search."""
    learner, _, c = took_over_in_half(cfg)
    rc = cfg.repair
    unfired = list(c.unfired)
    c.unfired.clear()
    for _ in range(rc.refine_lookups + 1):
        c.new_firings = rc.refine_after
        learner._look_earlier()
        assert c.lookups == 0 and learner._repair is None and learner.mode == EXECUTE
    c.unfired.extend(unfired)
    c.new_firings = rc.refine_after - 1
    learner._look_earlier()
    assert c.lookups == 0 and learner._repair is None
    c.new_firings = rc.refine_after
    learner._look_earlier()
    assert c.lookups == 1 and learner._repair.contingency is c
    assert learner.mode == repair.REPAIR and learner.events[-1]['event'] == 'trigger_search'


def test_a_search_for_an_earlier_trigger_measures_new_percepts_and_keeps_its_own(cfg):
    """The percept at (2, 1) predicts the takeovers: it arms the contingency while the search
    measures it (not in an evaluation's copy), the trigger the contingency has is the last
    candidate, already measured, and neither a restore elsewhere while it is designated nor
    the undo rule removes it. A search that finds nothing cheaper leaves its features as
    they were."""
    learner, older, c = searching_earlier(cfg)
    rs = learner._repair
    assert learner.mode == repair.REPAIR and rs.record.refines == 1 and rs.contingency is c
    assert [(k.x, k.y, k.bit) for k in rs.candidates] == [(2, 1, 0), (5, 1, 0)]
    now = rs.candidates[-1]
    assert now.is_g and now.measured(cfg.repair.measure_last) == 9.0
    assert c.features == {cell8(5, 1): 0, cell8(2, 1): 0}
    assert learner.frozen(np.random.default_rng(0), 0.0).contingencies[1].features == {
        cell8(5, 1): 0}
    assert rs.measuring and not rs.restored_at(1, 1, now) and not now.foreign
    assert sum(c is k for k in learner._all_contingencies()) == 1
    frame = repair._Frame(None, None, 0)
    for _ in range(cfg.repair.undo_handoffs):
        for fires, after in ((c, older), (older, c)):
            frame.after = after
            assert learner._undoes(frame, fires) is None
    assert not c.retired
    learner._merge()  # the search ends with nothing measured cheaper
    assert learner.mode == EXECUTE and learner._repair is None
    assert c.features == {cell8(5, 1): 0} and c.trigger == (5, 1, 0)
    assert learner.events[-1]['event'] == 'trigger_kept'


def test_a_cheaper_earlier_trigger_becomes_the_contingencys(cfg):
    """Measured cheaper, the earlier percept becomes the trigger, with its zone (which takes in
    the old one); of the new percepts only the chosen one stays a feature."""
    learner, _, c = searching_earlier(cfg)
    rs = learner._repair
    first = rs.candidates[0]
    first.restore_steps += [6, 6]
    first.fire_steps += [2, 2]
    first.lengths += [5, 5]
    old_zone = c.zone
    learner._merge()
    assert c.trigger == (2, 1, 0) and c.measured_steps == 6.0 and c.fire_step == 2.0
    assert c.zone > old_zone and cell8(2, 1) in c.zone
    assert c.features == {cell8(5, 1): 0, cell8(2, 1): 0}
    assert c.policy.designed == 5.0 and not c.fired and not c.unfired
    event = learner.events[-1]
    assert event['event'] == 'trigger_moved' and event['trigger'] == [2, 1, 0]
    assert learner.repairs[event['repair']].chosen == 0


def test_hand_overs_one_way_at_other_buttons_or_without_learning_remove_nothing(cfg):
    """One contingency that follows another's restore again and again (a nested door on the
    way) undoes nothing; nor do two that take turns but restore at different buttons (each
    one's path crosses the other's button); nor does a frozen learner (the evaluation)."""
    learner = ProspectiveLearner(8, 5, 1, cfg, np.random.default_rng(0))
    learner.mode = EXECUTE
    first, second = contingency8(cfg, 0), contingency8(cfg, 1)
    learner.contingencies = [first, second]
    frame = repair._Frame(None, None, 0)
    for _ in range(10):
        frame.after = first
        assert learner._undoes(frame, second) is None
    second.restore_cell = (1, 3)
    frame = repair._Frame(None, None, 0)
    for _ in range(10):
        for fires, after in ((second, first), (first, second)):
            frame.after = after
            assert learner._undoes(frame, fires) is None
    second.restore_cell = first.restore_cell
    learner.learning = False
    frame = repair._Frame(None, None, 0)
    for _ in range(10):
        for fires, after in ((second, first), (first, second)):
            frame.after = after
            assert learner._undoes(frame, fires) is None
    assert not first.retired and not second.retired


@pytest.mark.parametrize('restore_cell', [(6, 3), (2, 2)])
def test_a_repair_of_a_pi_g_that_restores_at_its_own_button_is_given_up(cfg, restore_cell):
    """A compensatory policy's repair whose percept came back at that policy's own button (or
    the button of one it serves) would toggle the very door it opens: it is given up, and its
    percepts are left out of that policy's later trees. At another button it is merged."""
    learner = ProspectiveLearner(8, 5, 1, cfg, np.random.default_rng(0))
    learner.mode = EXECUTE
    parent = contingency8(cfg, 0)  # its button: (6, 3)
    learner.contingencies = [parent]
    cands = [repair.Candidate(3, 1, 0, 1.0)]
    record = repair.RepairRecord(index=0, policy=0, failure_episodes=[], tree_episode=0,
                                 candidates=cands)
    child = contingency8(cfg, 1, parent=0, features={cell8(3, 1): 0})
    child.restore_cell = None
    learner._repair = repair._RepairState(record, child, {cell8(3, 1): 1.0}, 8, cfg.repair,
                                          parent=0)
    record.schedule = learner._repair.schedule  # as _start_repair has it
    learner._repair.next_designated()
    cands[0].restore_steps, cands[0].fire_steps, cands[0].lengths = [5, 5], [1, 1], [4, 4]
    record.restore_cell = restore_cell
    learner._merge()
    if restore_cell == (6, 3):
        assert record.abandoned and learner.contingencies == [parent]
        assert parent.policy.futile == {(cell8(3, 1), 0)}
        [event] = [e for e in learner.events if e['event'] == 'repair_abandoned']
        assert event['restored_at_served_button'] == [6, 3]
    else:
        assert not record.abandoned and learner.contingencies == [parent, child]


def test_a_merged_contingency_is_armed_by_its_trigger_bit(cfg):
    """Two candidates in one cell (doors a stage closes together read alike): the merged
    contingency arms on the chosen trigger's bit there, not on whichever candidate came first,
    in the Python step and in the arrays the compiled executor is handed."""
    learner = ProspectiveLearner(8, 5, 3, cfg, np.random.default_rng(0))
    learner.mode = EXECUTE
    cands = [repair.Candidate(3, 1, 0, 1.0), repair.Candidate(3, 1, 2, 1.0)]
    record = repair.RepairRecord(index=0, policy=PI, failure_episodes=[], tree_episode=0,
                                 candidates=cands)
    c = contingency8(cfg, 0, features={cell8(3, 1): 0})
    learner._repair = repair._RepairState(record, c, {cell8(3, 1): 1.0}, 8, cfg.repair)
    cands[1].restore_steps, cands[1].fire_steps, cands[1].lengths = [5, 5], [1, 1], [4, 4]
    record.restore_cell = (5, 2)
    assert learner._plain.features(learner._all_contingencies())[0, cell8(3, 1)] == 0
    learner._merge()
    assert learner.contingencies == [c]
    assert c.trigger == (3, 1, 2) and c.features == {cell8(3, 1): 2}
    assert c.restore_cell == (5, 2)
    assert learner._plain.features(learner._all_contingencies())[0, cell8(3, 1)] == 2


def repair_state(cfg, orders: list[float], **kw) -> repair._RepairState:
    cands = [repair.Candidate(x, 1, 0, o) for x, o in enumerate(orders)]
    record = repair.RepairRecord(index=0, policy=PI, failure_episodes=[], tree_episode=0,
                          candidates=cands)
    c = Contingency(index=0, parent=PI, reject_value=1, features={}, zone=frozenset(),
                    trigger=(0, 1, 0), policy=Policy(np.zeros((40, 4)), cfg.repair))
    order = {1 * 8 + x: o for x, o in enumerate(orders)}
    return repair._RepairState(record, c, order, 8, cfg.repair, **kw)


def test_a_repair_whose_percept_never_rejects_greedily_lets_the_parent_explore(cfg):
    """Run greedily, the failing policy never meets the percept (its failures came of
    exploration): after ``rounds`` such episodes it explores up to the trigger."""
    rs = repair_state(cfg, [1.0, 2.0, 3.0])
    for _ in range(cfg.repair.rounds - 1):
        rs.episode_done(fired=False, armed=False)
    assert not rs.explore_parent
    rs.episode_done(fired=False, armed=False)
    assert rs.explore_parent and not rs.done()


def test_the_search_widens_backwards_then_stops_when_no_candidate_can_be_cheaper(cfg):
    """Before a restore the search widens from the candidate nearest the failure backwards,
    ``rounds`` episodes each; once measured, a candidate whose lower bound is above the best
    measured cost is never tried."""
    rs = repair_state(cfg, [1.0, 2.0, 3.0])
    assert rs.next_designated() == 2  # the nearest the failure
    for _ in range(cfg.repair.rounds):
        rs.episode_done(fired=True, armed=True)
    assert rs.next_designated() == 1  # widened backwards
    cands = rs.candidates
    # A restore at (5, 1): the greedy failing policy entered the zones at steps 10, 12, 14.
    rs.greedy_path({1 * 8 + 0: 10, 1 * 8 + 1: 12, 1 * 8 + 2: 14})
    assert rs.restored_at(5, 1, cands[1])
    assert [c.bound for c in cands] == [15.0, 16.0, 17.0]
    cands[1].restore_steps += [16, 16]  # measured: 16 steps, within the budget
    rs.episode_done(fired=True, armed=True)
    assert rs.next_designated() == 0  # its bound (15) may still beat 16
    cands[0].restore_steps += [20, 20]
    rs.episode_done(fired=True, armed=True)
    assert rs.done()  # candidate 2's bound, 17, cannot beat 16
    assert rs.schedule == [2, 1, 0]


def test_a_search_for_an_earlier_trigger_waits_for_a_firing_before_it_stops(cfg):
    """A search for an earlier trigger knows its restore cell from the start, and its current
    trigger arrives measured. An episode in which the contingency was armed but could not take
    over (another contingency was acting) shows no greedy way, so no candidate has a bound yet:
    the search goes on (it used to stop there with nothing measured: traced on
    ``d4_nested_loops``, 26 such searches in the suite); after a firing it bounds and
    measures."""
    rs = repair_state(cfg, [1.0, 2.0, 3.0])
    now = rs.candidates[-1]
    now.is_g, now.restore_steps, now.fire_steps = True, [30, 30], [20, 20]
    rs._current = len(rs.candidates) - 1
    rs.restore_known((5, 1))
    for _ in range(2 * cfg.repair.rounds - 1):
        rs.episode_done(fired=False, armed=True)
        assert not rs.done()
    assert all(c.bound is None for c in rs.candidates)
    rs.greedy_path({1 * 8 + 0: 1, 1 * 8 + 1: 2, 1 * 8 + 2: 3})  # the firing's greedy way
    assert [c.bound for c in rs.candidates] == [6.0, 6.0, 6.0]
    rs.episode_done(fired=True, armed=True)
    assert not rs.done() and rs.next_designated() == 1  # the cheapest bound, latest first


@pytest.mark.parametrize('parent', [PI, 0])
def test_only_pis_repair_is_held_to_the_failing_policys_budget(cfg, parent):
    """A repair of pi stops only at a trigger that restores within pi's budget, and a greedy
    run of its pi_g longer than that budget counts as stuck. A nested repair (a pi_g that
    fails because another door blocks its way) is not held to its parent's budget: that is
    what its parent's own short way costs, and the button of the door in the way may lie
    much further."""
    rs = repair_state(cfg, [1.0, 2.0, 3.0], good_enough=10.0, parent=parent)
    assert rs.limit == (10.0 if parent == PI else 3 + 8)  # D's places plus the width
    for _ in range(cfg.repair.rounds):
        rs.episode_done(fired=True, armed=True)
    cands = rs.candidates
    rs.greedy_path({1 * 8 + 0: 10, 1 * 8 + 1: 12, 1 * 8 + 2: 14})
    assert rs.restored_at(5, 1, cands[1])
    cands[1].restore_steps += [16, 16]  # 16 steps: over the budget of 10
    rs.episode_done(fired=True, armed=True)
    cands[0].restore_steps += [20, 20]
    rs.episode_done(fired=True, armed=True)
    # Candidate 2's bound (17) cannot beat 16: a nested repair stops there; pi's measures it
    # too, since no trigger measured so far restores within its budget.
    assert rs.done() == (parent != PI)
    assert rs.next_designated() == (0 if parent != PI else 2)



@pytest.mark.parametrize('parent', [PI, 0])
def test_a_nested_repairs_greedy_runs_get_the_way_to_the_button(cfg, parent):
    """Once a restore is known, a greedy run of pi_g longer than the search's limit counts as
    stuck and explores from there on (it measures nothing). For pi's repair the limit is its
    budget or D's places plus the width; a nested repair's runs also get the grid distance from
    where pi_g took over to the button, which may lie far from its parent's short way (on
    ``d6_nested_anywhere`` every run to it counted as stuck, and the repair was given up)."""
    rs = repair_state(cfg, [1.0, 2.0, 3.0], good_enough=10.0, parent=parent)
    rs.contingency.index = 1  # (the contingency being learned; its parent is PI or 0)
    for _ in range(cfg.repair.rounds):
        rs.episode_done(fired=True, armed=True)
    assert rs.restored_at(7, 4, rs.candidates[2])  # the button, 7 + 3 cells from (0, 1)
    learner = ProspectiveLearner(8, 5, 1, cfg, np.random.default_rng(0))
    learner._repair = rs
    learner._ep = SimpleNamespace(probe=False, check=False, check_over=False, fired_repair=True)
    frame = _Frame(rs.contingency, None, 0)
    frame.cells, frame.own = [cell8(0, 1)], 12
    limit = 10.0 if parent == PI else 3 + 8 + 10
    assert rs.run_limit(cell8(0, 1)) == limit
    if parent == PI:  # over the budget of 10: stuck, it explores
        assert learner._exploration(frame) == (learner.epsilon, math.inf) and frame.explored
    else:  # 12 of 21 steps: still greedy, its run measures
        assert learner._exploration(frame) == (0.0, limit) and not frame.explored


def test_a_percept_whose_repair_was_given_up_waits_until_nothing_else_explains_failures(cfg):
    """A repair in which no candidate ever restored its percept is abandoned; the failing
    policy's later trees leave out the percepts pi_g was learned from, so the same futile
    repair does not come back every few hundred episodes. A candidate never tried stays (g
    may have shown another door, read alike in D). Once a full memory of failures
    (``failure_memory``) has come since and no other percept explains them, the percepts given
    up get another chance (the repair may have failed for a reason of its own); one left out
    because its contingency undid another (``_undoes``) is not retried."""
    learner = ProspectiveLearner(8, 5, 1, cfg, np.random.default_rng(0))
    learner.mode = EXECUTE
    sig, other = cell8(2, 1), cell8(4, 1)

    def trace(success):  # (2, 1) and (4, 1) read 1 in every failure, 0 in every success
        bit = 0 if success else 1
        return EpisodeTrace(steps=5 if success else 50, success=success, failed=not success,
                            first_step={cell8(1, 1): 0, sig: 1, other: 3},
                            first_bits={cell8(1, 1): 0, sig: bit, other: bit})

    def fail_repeatedly():
        learner.root.snapshot.extend(trace(True) for _ in range(20))
        learner.root.failures = [trace(False) for _ in range(10)]
        learner._start_repair(learner.root, PI)

    fail_repeatedly()
    record = learner.repairs[0]
    tried = record.candidates[learner._repair.next_designated()]  # g's own first
    [untried] = [c for c in record.candidates if c is not tried]
    assert tried.is_g
    learner._merge()  # no candidate was measured: given up
    assert record.abandoned
    assert learner.root.futile == {(tried.y * 8 + tried.x, tried.bit)}
    learner.root.futile.add((untried.y * 8 + untried.x, untried.bit))
    fail_repeatedly()
    assert learner._repair is None and len(learner.repairs) == 1
    assert event_kinds(learner.events)[-1] == 'no_percept_found'
    # A full memory of failures that no percept explains, not even one given up (it reads
    # rejecting in one of them): nothing changes, the learner's random numbers neither.
    alike = trace(True)
    learner.root.failures = [trace(False), *(
        EpisodeTrace(50, False, True, alike.first_step, alike.first_bits)
        for _ in range(cfg.repair.failure_memory - 1))]
    state, events = learner.rng.bit_generator.state, list(learner.events)
    learner._start_repair(learner.root, PI)
    assert learner._repair is None and learner.root.given_up
    assert learner.rng.bit_generator.state == state
    assert learner.events[:-1] == events and learner.events[-1]['event'] == 'no_percept_found'
    # A full memory of failures with nothing else to blame: the one given up is tried again,
    # the one left out for good stays out.
    learner.root.failures = [trace(False) for _ in range(cfg.repair.failure_memory)]
    learner._start_repair(learner.root, PI)
    assert event_kinds(learner.events)[-2:] == ['percepts_retried', 'tree_learned']
    assert len(learner.repairs) == 2 and learner._repair is not None
    assert [(c.x, c.y, c.bit) for c in learner.repairs[1].candidates] == [
        (tried.x, tried.y, tried.bit)]
    assert learner.root.futile == {(untried.y * 8 + untried.x, untried.bit)}
    assert learner.root.given_up == set()


# --- one door: a compensatory policy reaches its button ----------------------------------------

@pytest.fixture(scope='module')
def one_door(cfg):
    gmap = parse_map(DOOR_MAP, 'door.txt')
    c = small_cfg(cfg)
    cur = make_curriculum(gmap, [ALL_OPEN, {'name': 'close_door_1', 'closed': [1]}], 300)
    result, learner = run_keeping_learner(gmap, c, 0, cur)
    return gmap, c, result, learner


def test_one_door_repair_events_in_order(one_door):
    gmap, _, result, learner = one_door
    kinds = event_kinds(result['details']['events'])
    order = [first_index(kinds, k) for k in ('general_policy_acquired', 'failure',
                                             'tree_learned', 'contingency_added')]
    assert order == sorted(order) and len(set(order)) == 4
    assert kinds.count('contingency_added') == 1
    assert len(learner.contingencies) == 1
    # The tree found an indicator of the door (the map's only door) and rejects "closed".
    tree = next(e for e in result['details']['events'] if e['event'] == 'tree_learned')
    assert tree['reject_value'] == 1 and tree['accuracy'] == 1.0
    ind = result['details']['indicators']
    assert ind[gmap.cell(tree['x'], tree['y']), tree['bit']] == 0
    rec = learner.repairs[0]
    assert rec.chosen in rec.schedule and rec.tree is not None
    assert rec.candidates[rec.chosen].restore_steps  # the chosen trigger was measured
    assert result['details']['stage_starts'][1] > 0
    # Stage 1 learned pi (the fast kernel) before the door closed; the teacher moved on.
    assert result['stage'][0] == 0 and result['stage'][-1] == 1


def test_compensatory_policy_reaches_its_button(one_door):
    gmap, c, result, learner = one_door
    run = rollout(gmap, c, result['details']['indicators'], learner, mask=1)
    assert run.reached_goal
    button, door = gmap.button_cells[0], gmap.door_cells[0]
    assert button in run.cells
    assert run.cells.index(button) < run.cells.index(door)  # pressed before passing the door
    assert run.steps <= 2 * optimal_steps(gmap)[1]
    # The final evaluation (every door configuration, greedy) agrees.
    assert result['greedy_success'].all()


def test_contingency_fires_only_when_its_percept_rejects(one_door):
    gmap, c, result, learner = one_door
    ind = result['details']['indicators']
    before = learner.contingencies[0].activations
    # Door open: pi alone, greedy, the shortest path; no watch, no activation, no button.
    run = rollout(gmap, c, ind, learner, mask=0)
    assert run.reached_goal and run.steps == optimal_steps(gmap)[0]
    assert all(d.watch is None for d in run.decisions)
    assert run.policy.contingencies[0].activations == before
    assert gmap.button_cells[0] not in run.cells
    for cell, d in zip(run.cells, run.decisions):
        assert d.action == int(np.argmax(learner.pi[cell]))
    # Door closed: the contingency fires, watching one of its features.
    run = rollout(gmap, c, ind, learner, mask=1)
    watches = [d.watch for d in run.decisions if d.watch is not None]
    assert watches
    cont = run.policy.contingencies[0]
    assert cont.activations > before
    w = watches[0]
    assert cont.features.get(gmap.cell(w.x, w.y)) == w.bit
    fired_at = run.cells[next(i for i, d in enumerate(run.decisions) if d.watch is not None)]
    assert fired_at in cont.zone


# --- two doors: contingencies compose; a button behind another door ---------------------------

TWO_DOOR_STAGES = [ALL_OPEN, {'name': 'close_door_1', 'closed': [1]},
                   {'name': 'close_door_2', 'closed': [2]}, {'name': 'random', 'p_closed': 0.5}]


def two_door_run(cfg, text, name, seed, indicators_per_cell=None, stages=TWO_DOOR_STAGES,
                 episodes=600):
    gmap = parse_map(text, name)
    c = small_cfg(cfg, indicators_per_cell=indicators_per_cell)
    result, learner = run_keeping_learner(gmap, c, seed, make_curriculum(gmap, stages, episodes))
    return gmap, c, result, learner


@pytest.fixture(scope='module')
def series(cfg):
    return two_door_run(cfg, SERIES_MAP, 'series.txt', 1)


@pytest.fixture(scope='module')
def nested(cfg):
    return two_door_run(cfg, NESTED_MAP, 'nested.txt', 1)


def check_both_closed(gmap, c, result, learner):
    assert len(learner.contingencies) == 2
    assert result['details']['curriculum_finished']
    run = rollout(gmap, c, result['details']['indicators'], learner, mask=0b11)
    assert run.reached_goal
    for button in gmap.button_cells:
        assert button in run.cells
    # Both percepts were watched on the way: each contingency fired.
    for frozen, learned in zip(run.policy.contingencies, learner.contingencies):
        assert frozen.activations > learned.activations
    # Each repair's classifier g watches an indicator of its own door (doors 1, 2 in order;
    # a search for an earlier trigger of a merged contingency is a record without a tree).
    ind = result['details']['indicators']
    repairs = [rec for rec in learner.repairs if rec.refines is None]
    assert len(repairs) == 2
    for k, rec in enumerate(repairs):
        assert ind[gmap.cell(rec.tree.x, rec.tree.y), rec.tree.bit] == k
        assert rec.tree.reject_value == 1
    assert result['greedy_success'].all()  # every door configuration, greedy
    return run


def test_two_contingencies_compose(series):
    gmap, c, result, learner = series
    run = check_both_closed(gmap, c, result, learner)
    a, b = gmap.button_cells
    d1, d2 = gmap.door_cells
    assert run.cells.index(a) < run.cells.index(d1)
    assert run.cells.index(b) < run.cells.index(d2)


def test_nested_button_behind_another_door(nested):
    gmap, c, result, learner = nested
    run = check_both_closed(gmap, c, result, learner)
    a, b = gmap.button_cells
    d1, d2 = gmap.door_cells
    # a opens door 1, then the robot passes door 1 to reach b, then passes door 2.
    assert run.cells.index(a) < run.cells.index(d1) < run.cells.index(b) < run.cells.index(d2)
    # With exploration on, most episodes still reach the goal.
    ok = [rollout(gmap, c, result['details']['indicators'], learner, 0b11, 0.1, seed).reached_goal
          for seed in range(5)]
    assert sum(ok) >= 4


def test_nested_with_one_indicator_per_cell(cfg):
    failed = []
    for seed in range(6):
        gmap, c, result, learner = two_door_run(cfg, NESTED_MAP, 'nested.txt', seed,
                                                indicators_per_cell=1)
        run = rollout(gmap, c, result['details']['indicators'], learner, mask=0b11)
        if not run.reached_goal:
            failed.append(seed)
    assert failed == []


def test_nested_door_off_the_path(cfg):
    """Door 1 guards the room of button b but not the path: it matters only inside door 2's
    compensatory policy. pi_g of door 2 fails when door 1 is shut too, and that failure is
    repaired like pi's (Algorithm 1's loop back to step 3): a contingency of pi_g itself."""
    stages = [ALL_OPEN, {'name': 'close_door_1', 'closed': [1]},
              {'name': 'close_door_2', 'closed': [2]},
              {'name': 'close_both', 'closed': [1, 2]}, {'name': 'random', 'p_closed': 0.5}]
    gmap, c, result, learner = two_door_run(cfg, OFF_PATH_NESTED_MAP, 'off_path.txt', 1,
                                            stages=stages, episodes=800)
    run = rollout(gmap, c, result['details']['indicators'], learner, mask=0b11)
    assert run.reached_goal
    assert result['greedy_success'].all()  # every door configuration
    (door2,) = [c for c in learner.contingencies if c.parent == PI and not c.retired]
    nested = [c for c in learner.contingencies if c.parent == door2.index and not c.retired]
    assert nested, 'no contingency of pi_g itself'
    ind = result['details']['indicators']
    x, y, bit = nested[0].trigger
    assert gmap.door_labels[ind[gmap.cell(x, y), bit]] == '1'  # it watches door 1
    assert any(e['event'] == 'failure' and e['policy'] == door2.index
               for e in result['details']['events'])


def test_takeovers_in_the_compiled_executor_equal_the_python_step(cfg):
    """A contingency that fires where nothing else happens takes over inside the compiled
    executor (``executor.plain_step``): on top of pi, and a child of door 2's pi_g on top of
    that pi_g (OFF_PATH_NESTED_MAP); its pi_g also hands back there, while learning (judged
    in Python after the run) and in the final evaluation. The run equals the Python step's,
    episode by episode; firings that are more than a push (the contingency being learned, a
    hand-over counted for ``_undoes``, one held back) are left to the Python step."""
    stages = [ALL_OPEN, {'name': 'close_door_1', 'closed': [1]},
              {'name': 'close_door_2', 'closed': [2]},
              {'name': 'close_both', 'closed': [1, 2]}, {'name': 'random', 'p_closed': 0.5}]
    gmap = parse_map(OFF_PATH_NESTED_MAP, 'off_path.txt')
    c = small_cfg(cfg)
    cur = make_curriculum(gmap, stages, 800)
    depths, declined, hand_backs = [], [], []
    done, take_over = repair.PlainRuns.plain_run_done, repair.PlainRuns.plain_take_over

    def noting_done(self, run):
        kinds = run.events[:run.ist[repair.I_NE], 0].tolist()
        hand_backs.append((self.learning, kinds.count(repair.plain.EV_RETURN)))
        watch = done(self, run)
        if watch is not None:
            top = self._ep.stack[-1]
            assert watch == (top.monitor[1] if top.contingency is None else top.watch)
            depths.append(len(self._ep.stack))
        return watch

    def noting_ask(self, run, j):
        may = take_over(self, run, j)
        declined.append(not may)
        return may

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(repair.PlainRuns, 'plain_run_done', noting_done)
        mp.setattr(repair.PlainRuns, 'plain_take_over', noting_ask)
        # (trial 1: since the loop rule reads the cell's bits, trial 0 learns no child that
        # fires inside the executor)
        fast = prospective.run_prospective_trial('prospective', gmap, c, 1, 1, cur.episodes,
                                                 curriculum=cur)
    ref = prospective.run_prospective_trial('prospective', gmap, c, 1, 1, cur.episodes,
                                            curriculum=cur, fast=False)
    assert 2 in depths and 3 in depths, 'no takeover on top of pi and of a pi_g'
    assert sum(n for learning, n in hand_backs if not learning) > 0
    assert sum(n for learning, n in hand_backs if learning) > 0
    assert any(declined) and not all(declined)
    for key in ('reward', 'steps', 'stage', 'greedy_steps', 'epsilon_steps'):
        np.testing.assert_array_equal(fast[key], ref[key], err_msg=key)
    assert fast['details']['events'] == ref['details']['events']
    np.testing.assert_array_equal(fast['details']['pi'], ref['details']['pi'])
    for qf, qr in zip(fast['details']['pi_g'], ref['details']['pi_g'], strict=True):
        np.testing.assert_array_equal(qf, qr)


def test_a_trigger_learned_late_moves_earlier_where_that_pays(cfg):
    """``d4_corridor``: door 4's button lies beside the path, so its first failures came of
    the robot pressing it on its way (the door shut behind it) and its contingency was learned
    from percepts near the door only. Later takeovers show percepts earlier along pi that
    predict them; the search from there moves the trigger, each move cheaper than the trigger
    it replaced as measured in that search (its runs from the trigger it had go on counting
    there) and with a larger zone."""
    from prospective_repair.core.gridmap import load_map
    gmap = load_map(REPO_ROOT / 'config' / 'maps' / 'suite' / 'd4_corridor.txt')
    cur = load_curriculum(REPO_ROOT / 'config' / 'curriculum' / 'derived.yaml', gmap)
    result, learner = run_keeping_learner(gmap, cfg, 0, cur, evaluate=False)
    events = result['details']['events']
    moved = [e for e in events if e['event'] == 'trigger_moved']
    assert moved, 'no trigger moved'
    for e in moved:
        before = [b for b in events if b['episode'] <= e['episode']
                  and b['event'] in ('contingency_added', 'trigger_moved')
                  and b['contingency'] == e['contingency'] and b is not e][-1]
        record = learner.repairs[e['repair']]
        assert record.refines == e['contingency'] and record.chosen is not None
        last = cfg.repair.measure_last
        had = record.candidates[-1]  # the trigger it had, measured again in the search
        assert e['measured_steps'] == record.candidates[record.chosen].measured(last)
        assert e['measured_steps'] < had.measured(last)
        assert e['zone_cells'] > before['zone_cells']
    c = learner.contingencies[moved[-1]['contingency']]
    assert list(c.trigger) == moved[-1]['trigger']
    assert c.features[c.trigger[1] * gmap.width + c.trigger[0]] == c.trigger[2]


@pytest.mark.parametrize('seed', [0, 2, 3])
def test_nested_door_with_the_derived_curriculum(cfg, seed):
    """The same map with no curriculum given: the derived one teaches door 2, then doors 2 and 1
    together (door 1 guards door 2's button); every configuration is solved greedily."""
    gmap = parse_map(OFF_PATH_NESTED_MAP, 'off_path.txt')
    cur = load_curriculum(REPO_ROOT / 'config' / 'curriculum' / 'derived.yaml', gmap)
    assert [s.name for s in cur.stages] == ['all_open', 'close_door_2', 'close_doors_2_1',
                                            'random']
    c = small_cfg(cfg)
    result, learner = run_keeping_learner(gmap, c, seed, dataclasses.replace(cur, episodes=800))
    assert result['details']['curriculum_finished']
    assert result['greedy_success'].all()
    assert any(c.parent != PI for c in learner.contingencies if not c.retired)


# --- the learner sees percepts only (SPEC section 2) --------------------------------------------

# The learner is the package core/repair/: every module of it is held to the same rules.
REPAIR_SOURCES = sorted(Path(repair.__file__).parent.glob('*.py'))
HIDDEN_NAMES = {'GridWorld', 'HiddenState', 'hidden_state', 'GridMap', 'door_of', 'button_of',
                'door_cells', 'button_cells', 'closed_mask', 'indicator_doors', 'read_indicator',
                'optimal_steps'}


def test_repair_module_imports_only_percepts_from_the_world():
    own = {path.stem for path in REPAIR_SOURCES}
    assert {'__init__', 'learner', 'hybrid', 'classifier'} <= own
    local = {}  # core module -> names the package imports from it
    for path in REPAIR_SOURCES:
        tree = ast.parse(path.read_text(encoding='utf-8'))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    assert 'prospective_repair' not in alias.name, (path.name, alias.name)
                    assert alias.name != 'rclpy'
            elif isinstance(node, ast.ImportFrom):
                module = node.module or ''
                assert not module.startswith('prospective_repair'), 'use relative imports'
                if node.level == 1:
                    assert module in own, (path.name, module)  # a module of the package
                elif node.level:
                    assert node.level == 2, (path.name, module)
                    local.setdefault(module, set()).update(a.name for a in node.names)
        used = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
        used |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
        assert not used & HIDDEN_NAMES, path.name
    assert local['world'] == {'Percept', 'Watch'}
    assert set(local) <= {'config', 'draws', 'qlearning', 'rules', 'world'}


def test_executor_module_sees_percepts_only():
    """The learner's compiled step (core/executor.py, also run by the learner node's lane)
    imports only the learner's state layout (``repair.plain``) and the step rules, and names
    nothing hidden."""
    source = Path(repair.__file__).parents[1].joinpath('executor.py').read_text(encoding='utf-8')
    tree = ast.parse(source)
    local = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            local.add(node.module)
    assert local == {'repair.plain', 'rules'}, local
    used = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    used |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    assert not used & HIDDEN_NAMES


def reachable_objects(root, limit=200_000):
    """Every object reachable from ``root`` through attributes, slots and containers."""
    seen, stack, out = set(), [root], []
    while stack and len(seen) < limit:
        obj = stack.pop()
        if id(obj) in seen or isinstance(obj, (int, float, str, bytes, bool, type(None),
                                               np.ndarray, np.generic)):
            continue
        seen.add(id(obj))
        out.append(obj)
        if isinstance(obj, dict):
            stack.extend(obj.keys())
            stack.extend(obj.values())
        elif isinstance(obj, (list, tuple, set, frozenset, deque)):
            stack.extend(obj)
        elif isinstance(obj, np.random.Generator) or callable(obj):
            continue
        else:
            if hasattr(obj, '__dict__'):
                stack.extend(vars(obj).values())
            for slot in getattr(type(obj), '__slots__', ()):
                if hasattr(obj, slot):
                    stack.append(getattr(obj, slot))
    return out


def test_learner_holds_no_world_after_a_run(one_door):
    gmap, c, _, learner = one_door
    for root in (learner, learner.frozen(np.random.default_rng(0), 0.0)):
        objs = reachable_objects(root)
        assert any(isinstance(o, Contingency) for o in objs)  # the walk does reach inside
        leaked = [type(o).__name__ for o in objs
                  if isinstance(o, (GridWorld, HiddenState, GridMap))]
        assert leaked == []
    # What it keeps of a run is sized by the map, not by its contents.
    assert learner.pi.shape == (gmap.n_cells, 4)
    assert learner.n_indicators == min(c.world.indicators_per_cell, gmap.n_doors)
