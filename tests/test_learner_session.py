"""LearnerSession without ROS: observations fed as bytes, the answers checked (repeats, a
restarted simulator, late joins, gaps, stale and bad observations, the episode's report)."""

from __future__ import annotations

import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray

from prospective_repair.core.config import load_learning_config
from prospective_repair.core.world import Percept
from prospective_repair.nodes.learner_session import LearnerSession
from prospective_repair.nodes.messages import decode_action, observation_fields, observation_values
from prospective_repair.nodes.wire import WireFormat

from conftest import LEARNING_YAML
from ros_support import Log


W, H, K = 7, 5, 2


def obs(seq: int, episode: int, step: int, x: int = 1, start: bool = False,
        end: bool = False, stage: int = 0) -> bytes:
    p = Percept(x=x, y=2, indicators=(0, 1), reward=-0.01, episode_start=start,
                episode_end=end, reached_goal=end, bumped=False, watched=-1, episode=episode,
                step=step)
    wire = WireFormat(Float64MultiArray, observation_fields(K))
    return wire.encode(observation_values(seq, stage, W, H, p))


@pytest.fixture(params=[True, False], ids=['compiled', 'python'])
def session(request):
    log = Log()
    s = LearnerSession(load_learning_config(LEARNING_YAML), np.random.default_rng(0), log, log,
                       compiled=request.param)
    s.test_log = log
    return s


def answer(out: bytes):
    return decode_action(out, W, H, K)


def test_an_episode_is_answered_step_by_step_and_reported(session):
    a = answer(session.on_observation(obs(0, 0, 0, start=True)))
    assert (a.seq, a.episode, a.step) == (0, 0, 0)
    for step in range(1, 5):
        a = answer(session.on_observation(obs(step, 0, step, x=step % W)))
        assert (a.seq, a.episode, a.step) == (step, 0, step)
    report = session.on_observation(obs(5, 0, 5, end=True))
    assert report['episode'] == 0 and report['stage'] == 0 and isinstance(report['events'], list)
    session.settle()
    assert session.counts['actions'] == 5 and session.counts['episodes'] == 1
    assert session.counts['gaps'] == 0 and not session.in_episode


def test_a_repeat_gets_the_same_answer_and_nothing_is_learned(session):
    session.on_observation(obs(0, 0, 0, start=True))
    first = session.on_observation(obs(1, 0, 1))
    pi = session.learner.pi.copy()
    assert session.on_observation(obs(1, 0, 1)) == first
    assert session.on_observation(obs(1, 0, 1)) == first
    session.settle()
    assert session.counts['duplicates'] == 2 and np.array_equal(session.learner.pi, pi)


def test_an_older_observation_is_stale_unless_it_starts_an_episode(session):
    session.on_observation(obs(0, 0, 0, start=True))
    session.on_observation(obs(1, 0, 1))
    session.on_observation(obs(2, 0, 2))
    assert session.on_observation(obs(1, 0, 1)) is None
    session.settle()
    assert session.counts['stale'] == 1 and session.test_log.bad[-1][0] == 'observation'
    # A simulator restarted from a state saved before seq 2 starts the episode again at seq 2:
    # not a repeat (another episode and step), answered for itself.
    a = answer(session.on_observation(obs(2, 1, 0, start=True)))
    assert (a.seq, a.episode, a.step) == (2, 1, 0)
    assert session.counts['restarts'] == 1 and session.counts['cut_episodes'] == 1


def test_a_late_join_starts_where_it_joins_and_skips_an_unseen_end(session):
    assert session.on_observation(obs(40, 3, 9, end=True)) is None  # nothing to answer
    a = answer(session.on_observation(obs(41, 4, 0, start=True)))
    assert (a.seq, a.episode) == (41, 4)
    other = LearnerSession(session.cfg, np.random.default_rng(1), session.test_log,
                           session.test_log, compiled=session.compiled)
    a = answer(other.on_observation(obs(70, 6, 12)))  # inside an episode
    assert (a.seq, a.episode, a.step) == (70, 6, 12) and other.counts['late_joins'] == 1


def test_gaps_are_counted_and_wrong_steps_refused(session):
    session.on_observation(obs(0, 0, 0, start=True))
    assert session.on_observation(obs(1, 0, 5)) is None  # step 1 expected
    a = answer(session.on_observation(obs(4, 0, 1)))  # seq 1..3 lost
    assert a.seq == 4
    session.settle()
    assert session.counts['gaps'] == 1 and session.counts['missing_observations'] == 3
    assert session.on_observation(b'\0' * 12) is None
    assert [t for t, _ in session.test_log.bad] == ['observation', 'observation']


def test_a_world_of_another_size_is_refused(session):
    session.on_observation(obs(0, 0, 0, start=True))
    p = Percept(x=0, y=0, indicators=(0,), reward=0.0, episode_start=True, episode_end=False,
                reached_goal=False, bumped=False, watched=-1, episode=1, step=0)
    wire = WireFormat(Float64MultiArray, observation_fields(1))
    assert session.on_observation(wire.encode(observation_values(9, 0, W, H, p))) is None
    assert 'built for (7, 5, 2)' in session.test_log.bad[-1][1]
