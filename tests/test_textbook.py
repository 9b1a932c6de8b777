"""``core/textbook.py``: the textbook baseline follows the world's rules and learns like the core's
learner."""

from __future__ import annotations

import numpy as np

from prospective_repair.core import textbook
from prospective_repair.core.config import LearningConfig
from prospective_repair.core.gridmap import Action


def test_textbook_env_matches_the_world_rules(door_map):
    cfg = LearningConfig()
    env = textbook.TextbookGridEnv(door_map, cfg.world, 'doors', buttons_live=True)
    assert env.n_states == door_map.n_cells * 2
    s = env.reset(1)
    assert s == door_map.start * 2 + 1
    moves = [Action.RIGHT, Action.RIGHT, Action.DOWN, Action.RIGHT]  # bump the closed door
    for a in moves:
        s, r, done = env.step(a)
    assert env.pos == (3, 2) and not done and r == cfg.world.step_reward
    for a in (Action.LEFT, Action.LEFT, Action.DOWN):  # onto the button: door opens
        s, r, done = env.step(a)
    assert env.pos == (1, 3) and env.closed == 0
    env.step(Action.LEFT)  # bump on the button: no toggle
    assert env.closed == 0
    for a in (Action.RIGHT, Action.RIGHT, Action.UP, Action.RIGHT, Action.RIGHT, Action.RIGHT):
        s, r, done = env.step(a)
    assert done and env.pos == (6, 2)
    assert r == cfg.world.step_reward + cfg.world.goal_reward


def test_textbook_learner_reaches_the_optimum(tiny_map):
    cfg = LearningConfig()
    res = textbook.train(tiny_map, cfg.world, cfg.q_learning, 'xy', False,
                         np.zeros(1500, dtype=np.int64), seed=0)
    assert res['episodes'] == 1500
    env = textbook.TextbookGridEnv(tiny_map, cfg.world, 'xy', buttons_live=False)
    s, q = env.reset(0), res['q']
    for t in range(1, 20):
        s, _, done = env.step(int(np.argmax(q[s])))
        if done:
            break
    assert done and t == 6
