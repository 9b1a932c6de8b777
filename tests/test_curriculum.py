"""The teacher's curriculum (``core/curriculum.py``): the advancement rule on synthetic curves,
when the teacher advances, each stage's episode configuration, and how a curriculum file is
validated against a map."""

from __future__ import annotations

import numpy as np
import pytest

from prospective_repair.core.config import ConfigError
from prospective_repair.core.curriculum import (AdvanceRule, Curriculum, door_lessons,
                                                load_curriculum, parse_curriculum, Stage, Teacher)
from prospective_repair.core.gridmap import load_map, parse_map
from prospective_repair.core.seeding import random_door_mask

from conftest import DERIVED, REPO_ROOT, SUITE


# Three doors on row 1 (row 2 is an open corridor, so the goal is reachable); buttons a, b, c.
THREE_DOORS = '\n'.join([
    '#########',
    '#S1.2.3G#',
    '#abc....#',
    '#########',
]) + '\n'

# Doors 1 and 3 only: door indices stay dense (door 3 is index 1).
SKIPPED_DIGIT = '\n'.join([
    '#######',
    '#S1.3G#',
    '#a.c..#',
    '#######',
]) + '\n'


@pytest.fixture(scope='module')
def three_doors():
    return parse_map(THREE_DOORS, 'three.txt')


# --- the advancement rule ------------------------------------------------------------------------

RULE = AdvanceRule(window=10, success_rate=0.95, max_improvement=0.05, max_spread=0.5)


def curve(*windows: list[float]) -> np.ndarray:
    return np.concatenate([np.asarray(w, dtype=float) for w in windows])


def test_settled_flat_curve():
    steps = curve([12] * 10, [11, 13] * 5)
    assert RULE.settled(steps, np.ones(20, bool))


def test_not_settled_before_two_windows():
    assert not RULE.settled(np.full(19, 12.0), np.ones(19, bool))


def test_not_settled_while_improving():
    steps = curve([30] * 10, [12] * 10)
    assert not RULE.settled(steps, np.ones(20, bool))


def test_improvement_threshold_is_relative():
    ok = curve([20] * 10, [19] * 10)  # 5% better: within max_improvement
    assert RULE.settled(ok, np.ones(20, bool))
    still = curve([20] * 10, [18.5] * 10)  # 7.5% better: still improving
    assert not RULE.settled(still, np.ones(20, bool))


def test_not_settled_with_low_success():
    steps = np.full(20, 12.0)
    success = np.ones(20, bool)
    success[-2:] = False  # 80% in the last window
    assert not RULE.settled(steps, success)
    # Failures before the last window do not count.
    success = np.ones(20, bool)
    success[:10] = False
    assert RULE.settled(steps, success)


def test_not_settled_with_high_spread():
    steps = curve([2, 40] * 5, [2, 40] * 5)  # no improvement, but std 19 > 0.5 * mean 21
    assert not RULE.settled(steps, np.ones(20, bool))


def test_a_worse_window_counts_as_no_longer_improving():
    steps = curve([12] * 10, [14] * 10)
    assert RULE.settled(steps, np.ones(20, bool))


# --- the teacher ---------------------------------------------------------------------------------

def make_teacher(stages, rule=RULE, n_doors=3, seed=0):
    cur = Curriculum(name='t', stages=tuple(stages), rule=rule, episodes=10_000)
    return Teacher(cur, n_doors, np.random.default_rng(seed))


def test_teacher_advances_at_max_episodes():
    never = AdvanceRule(window=5, success_rate=1.0)
    t = make_teacher([Stage('a', min_episodes=3, max_episodes=12), Stage('b', closed=(0,))],
                     rule=never)
    advanced = [t.record(500, False) for _ in range(12)]
    assert advanced == [False] * 11 + [True]
    assert t.stage_index == 1 and t.stage.name == 'b'
    assert t.stage_starts == [0, 12]
    assert t.finished and t.advanced_by == 'its cap'


def test_teacher_advances_when_settled_but_not_before_min_episodes():
    t = make_teacher([Stage('a', min_episodes=1, max_episodes=100),
                      Stage('b', min_episodes=30, max_episodes=100), Stage('c')],
                     rule=AdvanceRule(window=3))
    # Settled as soon as two windows of 3 are flat and successful.
    assert [t.record(10, True) for _ in range(6)] == [False] * 5 + [True]
    assert t.stage_starts == [0, 6] and t.advanced_by == 'settled'
    # In stage b the rule is met after 6 episodes but min_episodes is 30.
    assert [t.record(10, True) for _ in range(30)] == [False] * 29 + [True]
    assert t.stage_starts == [0, 6, 36]
    assert t.episodes == 36


def test_budget_share_cuts_a_stage_that_never_settles():
    """With ``budget_share`` a stage runs at most that many times its share of the episodes
    left (left at its start, over the stages left): here 2 x (100 - 10) / 3 = 60 episodes."""
    never = AdvanceRule(window=5, success_rate=1.0, budget_share=2.0)
    cur = Curriculum(name='t', stages=(Stage('a', min_episodes=1, max_episodes=10),
                                       Stage('b', min_episodes=1, max_episodes=1000),
                                       Stage('c', min_episodes=1, max_episodes=1000),
                                       Stage('d')), rule=never, episodes=100)
    t = Teacher(cur, 1, np.random.default_rng(0))
    for _ in range(10):
        t.record(500, False)
    assert t.stage_starts == [0, 10]
    advanced = [t.record(500, False) for _ in range(60)]
    assert advanced == [False] * 59 + [True] and t.advanced_by == 'its share of the budget'
    # Stage c: 2 x (100 - 70) / 2 = 30 episodes.
    assert [t.record(500, False) for _ in range(30)] == [False] * 29 + [True]
    assert t.stage_starts == [0, 10, 70, 100] and t.finished


def test_budget_share_spares_a_stage_that_waits_for_an_event():
    """The first context waits for the learner's general policy: the share does not cut it,
    its own cap does."""
    never = AdvanceRule(window=5, success_rate=1.0, budget_share=1.0)
    cur = Curriculum(name='t', stages=(Stage('a', min_episodes=1, max_episodes=80,
                                             require_event='general_policy_acquired'),
                                       Stage('b')), rule=never, episodes=100)
    t = Teacher(cur, 1, np.random.default_rng(0))
    assert [t.record(500, False) for _ in range(80)] == [False] * 79 + [True]
    assert t.advanced_by == 'its cap'


def test_budget_share_off_by_default():
    assert AdvanceRule().share_cap(100, 0, 2) == float('inf')
    t = make_teacher([Stage('a', min_episodes=1, max_episodes=40), Stage('b')],
                     rule=AdvanceRule(window=5, success_rate=1.0))
    assert [t.record(500, False) for _ in range(40)] == [False] * 39 + [True]


def test_budget_share_follows_the_runs_budget_and_min_episodes():
    """The share is of the run's budget when it differs from the curriculum's (``--episodes``,
    the teacher node's ``episodes``), and never ends a stage before its ``min_episodes``."""
    never = AdvanceRule(window=5, success_rate=1.0, budget_share=1.0)
    stages = (Stage('a', min_episodes=1, max_episodes=1000), Stage('b', min_episodes=20),
              Stage('c'))
    cur = Curriculum(name='t', stages=stages, rule=never, episodes=100)
    t = Teacher(cur, 1, np.random.default_rng(0), budget=300)
    assert [t.record(500, False) for _ in range(100)] == [False] * 99 + [True]  # 300 / 3
    # Stage b: 1 x (300 - 100) / 2 = 100 episodes.
    assert [t.record(500, False) for _ in range(100)] == [False] * 99 + [True]
    t = Teacher(cur, 1, np.random.default_rng(0), budget=30)
    assert [t.record(500, False) for _ in range(10)] == [False] * 9 + [True]
    # Stage b's share, 1 x 20 / 2 = 10 episodes, is below its min_episodes (20).
    assert [t.record(500, False) for _ in range(20)] == [False] * 19 + [True]


def test_shipped_curricula_take_a_share_of_two(paper_map):
    for name in ('paper.yaml', 'derived.yaml'):
        cur = load_curriculum(REPO_ROOT / 'config' / 'curriculum' / name, paper_map)
        assert cur.rule.budget_share == 2.0


def test_teacher_stays_in_the_last_stage():
    t = make_teacher([Stage('only', min_episodes=1, max_episodes=2)])
    assert t.finished
    assert not any(t.record(10, True) for _ in range(10))
    assert t.stage_index == 0 and t.stage_starts == [0]


def test_stage_history_resets_on_advance():
    """A new stage is judged on its own episodes only."""
    t = make_teacher([Stage('a', min_episodes=1, max_episodes=4), Stage('b', max_episodes=100,
                                                                     min_episodes=1),
                      Stage('c')], rule=AdvanceRule(window=2))
    for _ in range(4):
        t.record(50, False)
    assert t.stage_index == 1
    # Two windows of 2 settled episodes in stage b suffice; stage a's failures are forgotten.
    assert [t.record(10, True) for _ in range(4)] == [False, False, False, True]


def test_episode_config_closed_stage():
    t = make_teacher([Stage('c13', closed=(0, 2), buttons_live=True),
                      Stage('open', buttons_live=False)])
    assert t.episode_config() == (0b101, True)
    t.stage_index = 1
    assert t.episode_config() == (0, False)


def test_episode_config_p_closed_stage():
    t = make_teacher([Stage('random', p_closed=0.5)], seed=5)
    rng = np.random.default_rng(5)
    masks = [t.episode_config() for _ in range(2000)]
    assert all(live for _, live in masks)
    # The teacher's draws are the trial's door stream, one random_door_mask per episode.
    assert [m for m, _ in masks[:50]] == [random_door_mask(rng, 3, 0.5) for _ in range(50)]
    bits = np.array([[(m >> k) & 1 for k in range(3)] for m, _ in masks])
    assert np.all(np.abs(bits.mean(axis=0) - 0.5) < 0.05)
    assert len({m for m, _ in masks}) == 8
    never = make_teacher([Stage('r0', p_closed=0.0)])
    assert {never.episode_config()[0] for _ in range(50)} == {0}
    always = make_teacher([Stage('r1', p_closed=1.0)])
    assert {always.episode_config()[0] for _ in range(50)} == {0b111}


# --- parse_curriculum and load_curriculum ------------------------------------------------------

def doc(**over):
    base = {'episodes': 100, 'stages': [{'name': 'all_open', 'buttons_live': False},
                                        {'name': 'close_1', 'closed': [1]}]}
    base.update(over)
    return base


def test_parse_builds_stages_and_rule(three_doors):
    cur = parse_curriculum({
        'name': 'mine', 'episodes': 900,
        'advance': {'window': 7, 'success_rate': 0.9, 'max_improvement': 0.1, 'max_spread': 1},
        'defaults': {'min_episodes': 5, 'max_episodes': 80},
        'stages': [{'name': 'all_open', 'buttons_live': False},
                   {'name': 'c31', 'closed': [3, 1], 'max_episodes': 40},
                   {'name': 'every', 'closed': 'all'},
                   {'name': 'random', 'p_closed': 0.5}]}, three_doors, 'mine.yaml')
    assert cur.name == 'mine' and cur.episodes == cur.total_episode_cap() == 900
    assert cur.rule == AdvanceRule(window=7, success_rate=0.9, max_improvement=0.1,
                                   max_spread=1.0)
    s0, s1, s2, s3 = cur.stages
    assert (s0.closed, s0.buttons_live, s0.p_closed) == ((), False, None)
    assert (s1.closed, s1.min_episodes, s1.max_episodes) == ((0, 2), 5, 40)
    assert s2.closed == (0, 1, 2) and s2.buttons_live
    assert (s3.closed, s3.p_closed, s3.max_episodes) == ((), 0.5, 80)
    assert cur.source == 'mine.yaml'


def test_door_labels_map_to_dense_indices():
    gmap = parse_map(SKIPPED_DIGIT, 'skip.txt')
    cur = parse_curriculum({'episodes': 10, 'stages': [{'name': 'c3', 'closed': [3]}]}, gmap,
                           'skip.yaml')
    assert cur.stages[0].closed == (1,)
    t = Teacher(cur, gmap.n_doors, np.random.default_rng(0))
    assert t.episode_config() == (0b10, True)


def test_name_defaults_to_the_file_stem(three_doors):
    assert parse_curriculum(doc(), three_doors, 'conf/easy.yaml').name == 'easy'


@pytest.mark.parametrize('data, message', [
    (doc(bogus=1), "cur.yaml: unknown key 'bogus'"),
    (doc(advance={'windw': 3}), "cur.yaml.advance: unknown key 'windw'"),
    (doc(stages=[{'name': 'x', 'colsed': [1]}]), "cur.yaml.stages[0]: unknown key 'colsed'"),
    (doc(stages=[{'name': 'ok'}, {'name': 'x', 'closed': [4]}]),
     "cur.yaml.stages[1].closed: door '4' is not on map three.txt (doors: 1, 2, 3)"),
    (doc(stages=[{'name': 'x', 'closed': [1], 'p_closed': 0.5}]),
     'cur.yaml.stages[0]: give closed or p_closed, not both'),
    (doc(stages=[{'name': 'x', 'min_episodes': 100, 'max_episodes': 50}]),
     'cur.yaml.stages[0].max_episodes: 50 is outside [100, inf]'),
    ({'stages': [{'name': 'x'}]}, 'cur.yaml.episodes: expected a number, got None'),
    (doc(stages=[]), 'cur.yaml.stages: expected a non-empty list'),
    (doc(stages=[{'closed': [1]}]), 'cur.yaml.stages[0].name: expected a stage name'),
    (doc(stages=[{'name': 'x', 'p_closed': 1.5}]), 'cur.yaml.stages[0].p_closed: 1.5 is outside'),
    (doc(stages=[{'name': 'x', 'closed': 2}]), 'cur.yaml.stages[0].closed: expected a list'),
    (doc(advance={'success_rate': 2}), 'cur.yaml.advance.success_rate: 2.0 is outside'),
    (doc(advance={'budget_share': 0.5}), 'cur.yaml.advance.budget_share: 0.5 is outside'),
    (doc(advance={'budget_share': 'x'}), 'cur.yaml.advance.budget_share: expected a number'),
    (doc(defaults={'min_episodes': 0}), 'cur.yaml.stages[0].min_episodes: 0 is outside'),
    ([1, 2], 'cur.yaml: expected a mapping'),
])
def test_parse_errors_name_the_file_and_key(three_doors, data, message):
    with pytest.raises(ConfigError) as exc:
        parse_curriculum(data, three_doors, 'cur.yaml')
    assert message in str(exc.value)


def test_load_curriculum_errors_name_the_file(three_doors, write_file):
    path = write_file('bad.yaml', 'episodes: 10\nstages:\n  - {name: x, closed: [7]}\n')
    with pytest.raises(ConfigError, match=r'bad\.yaml\.stages\[0\]\.closed: door .7.'):
        load_curriculum(path, three_doors)
    path = write_file('broken.yaml', 'episodes: 10\nstages: [\n')
    with pytest.raises(ConfigError, match=r'broken\.yaml:\d+:\d+: invalid YAML'):
        load_curriculum(path, three_doors)
    with pytest.raises(ConfigError, match='missing.yaml: cannot read'):
        load_curriculum(path.with_name('missing.yaml'), three_doors)


def test_paper_curriculum(paper_map):
    cur = load_curriculum(REPO_ROOT / 'config' / 'curriculum' / 'paper.yaml', paper_map)
    names = [s.name for s in cur.stages]
    assert names == ['all_open', *[f'close_door_{k}' for k in range(1, 7)], 'random']
    assert not cur.stages[0].buttons_live and cur.stages[0].closed == ()
    for k in range(1, 7):
        st = cur.stages[k]
        assert st.closed == (paper_map.door_labels.index(str(k)),) and st.buttons_live
    assert cur.stages[-1].p_closed == 0.5 and cur.stages[-1].buttons_live
    assert cur.episodes == 2000
    assert all(s.min_episodes <= s.max_episodes for s in cur.stages)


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
