"""SimSession without ROS: actions and commands fed as plain values, what it returns checked
(sequence numbers, repeats, the command queue, resends, resuming)."""

from __future__ import annotations

import pytest
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from prospective_repair.core.config import WorldConfig
from prospective_repair.core.seeding import TrialStreams
from prospective_repair.core.world import draw_indicators, GridWorld
from prospective_repair.nodes.messages import encode_command, observation_fields
from prospective_repair.nodes.sim_session import RUNNING, SimSession, WAITING_COMMAND
from prospective_repair.nodes.wire import ObservationReader, WireFormat

from ros_support import Log


READ = ObservationReader()
ACT = WireFormat(Int32MultiArray, ('seq', 'episode', 'step', 'action', 'watch_x', 'watch_y',
                                   'watch_bit'))


@pytest.fixture(params=[True, False], ids=['compiled', 'python'])
def session(request, door_map):
    world = GridWorld(door_map, draw_indicators(door_map, TrialStreams.make(0, 0).layout, 2),
                      WorldConfig(step_cap=5, indicators_per_cell=2))
    log = Log()
    s = SimSession(world, WireFormat(Float64MultiArray, observation_fields(world.n_indicators)),
                   log, log, compiled=request.param)
    s.test_log = log
    return s


def command(episode: int, stage: int = 0, doors=()) -> Int32MultiArray:
    return Int32MultiArray(data=encode_command(episode, stage, True, list(doors)))


def reply(out: list, action: int = 0) -> bytes:
    o = READ(out[-1])
    return ACT.encode((o.seq, o.percept.episode, o.percept.step, action, -1, -1, -1))


def step(session, out):
    """Answer the last observation and let the node arm the lane, as it does."""
    new = session.on_action(reply(out))
    if session.to_arm:
        session.arm()
    return new


def test_each_episode_waits_for_its_command(session):
    assert session.peers_ready() == [] and session.state == WAITING_COMMAND
    assert session.on_command(command(1)) == []  # queued for episode 1
    out = session.on_command(command(0, 2))
    o = READ(out[0])
    assert (o.seq, o.stage, o.percept.episode_start) == (0, 2, True)
    while True:
        out = step(session, out)
        if isinstance(out[-1], dict) or len(out) > 1:
            break
    stats = next(m for m in out if isinstance(m, dict))
    assert stats['episode'] == 0 and stats['stage'] == 2 and stats['steps'] == 5
    assert stats['seq_first'] == 0 and stats['seq_last'] == 5
    assert READ(out[-1]).percept.episode == 1  # its command was queued: it starts at once
    assert session.on_command(command(0)) == [] and session.counts['stale_commands'] == 1


def test_repeats_and_answers_to_other_observations_do_not_move_the_world(session):
    session.peers_ready()
    out = session.on_command(command(0))
    first = reply(out)
    out = step(session, out)
    assert session.on_action(first) == []  # an answer to a re-sent observation
    session.settle()
    assert session.counts['duplicate_actions'] == 1 and session.counts['steps'] == 1
    o = READ(out[-1])
    ahead = ACT.encode((o.seq + 1, o.percept.episode, o.percept.step, 0, -1, -1, -1))
    wrong_step = ACT.encode((o.seq, o.percept.episode, o.percept.step + 1, 0, -1, -1, -1))
    assert session.on_action(ahead) == [] and session.on_action(wrong_step) == []
    assert session.on_action(b'junk') == []
    assert len(session.test_log.bad) == 3 and session.counts['steps'] == 1


def test_resends_the_last_observation_or_statistics(session):
    session.peers_ready()
    t = session.t_sent
    assert session.resend(t + 0.5, 1.0) is None
    assert session.resend(t + 2.0, 1.0) == []  # waiting for the first command: nothing to send
    out = session.on_command(command(0))
    assert session.state == RUNNING
    assert session.resend(session.t_sent + 2.0, 1.0) == out
    assert session.counts['resent_observations'] == 1


def test_a_command_by_hand_wins_at_the_next_start(session, door_map):
    session.peers_ready()
    session.on_command(command(1, 1))  # the teacher's, for episode 1
    out = session.on_command(command(-1, 3, [int(door_map.door_labels[0])]))
    assert READ(out[0]).stage == 3 and session.current.closed_doors  # started at once
    assert session.pending == {1: session.pending[1]}  # still queued, for after it
    assert any('command by hand' in line for _, line in session.test_log.lines)


def test_resume_goes_on_at_the_next_seq_and_restarts_the_cut_episode(session):
    r = session.resume(41, 6, False)
    assert r == {'last_seq': 41, 'episode': 6, 'cut_episode': True}
    session.peers_ready()
    o = READ(session.on_command(command(6))[0])
    assert (o.seq, o.percept.episode, o.percept.step) == (42, 6, 0)
