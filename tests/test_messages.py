"""``nodes/messages.py``: the message layouts round trip with their labels; bad observations say
what is wrong."""

from __future__ import annotations

import pytest
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from prospective_repair.core.world import Percept, Watch
from prospective_repair.nodes import messages
from prospective_repair.nodes.messages import BadMessage


# -- message layouts ---------------------------------------------------------------------------

def test_observation_round_trip_and_labels():
    p = Percept(x=3, y=2, indicators=(1, 0, 1), reward=-0.01, episode_start=False,
                episode_end=True, reached_goal=True, bumped=False, watched=1, episode=7, step=12)
    msg = Float64MultiArray(layout=messages.labelled_layout(messages.observation_fields(3)),
                            data=messages.encode_observation(41, 2, 11, 5, p))
    obs = messages.decode_observation(msg)
    assert (obs.seq, obs.stage, obs.width, obs.height) == (41, 2, 11, 5)
    assert obs.percept == p
    label = msg.layout.dim[0].label.split(',')
    assert label[:9] == ['seq', 'episode', 'step', 'stage', 'width', 'height', 'x', 'y', 'reward']
    assert label[-3:] == ['indicator_0', 'indicator_1', 'indicator_2']
    assert msg.layout.dim[0].size == len(msg.data) == len(label)


@pytest.mark.parametrize('index, value, needle', [
    (8, float('nan'), 'reward'), (6, float('nan'), 'x'), (6, 11.0, 'x is 11'),
    (7, -1.0, 'y is -1'), (14, 2.0, 'indicator_0'), (0, 1.5, 'not an integer'),
    (13, 3.0, 'watched'), (2, float('inf'), 'step'), (9, 1.0, 'episode_start with step'),
])
def test_bad_observations_say_what_is_wrong(index, value, needle):
    p = Percept(x=3, y=2, indicators=(1, 0, 1), reward=-0.01, episode_start=False,
                episode_end=False, reached_goal=False, bumped=False, watched=-1, episode=7,
                step=12)
    data = list(messages.encode_observation(41, 2, 11, 5, p))
    data[index] = value
    with pytest.raises(BadMessage, match=needle):
        messages.decode_observation(Float64MultiArray(data=data))
    with pytest.raises(BadMessage, match='values'):
        messages.decode_observation(Float64MultiArray(data=data[:5]))


def test_action_and_command_round_trip():
    msg = Int32MultiArray(data=messages.encode_action(5, 1, 3, 2, Watch(4, 1, 2)))
    a = messages.decode_action(msg, 11, 5, 3)
    assert (a.seq, a.episode, a.step, a.action, a.watch) == (5, 1, 3, 2, Watch(4, 1, 2))
    assert messages.decode_action(Int32MultiArray(data=messages.encode_action(5, 1, 3, 0, None)),
                                  11, 5, 3).watch is None
    with pytest.raises(BadMessage, match='unknown action 4'):
        messages.decode_action(Int32MultiArray(data=[5, 1, 3, 4, -1, -1, -1]), 11, 5, 3)
    with pytest.raises(BadMessage, match='watch'):
        messages.decode_action(Int32MultiArray(data=[5, 1, 3, 0, 11, 0, 0]), 11, 5, 3)
    c = messages.decode_command(Int32MultiArray(data=messages.encode_command(4, 2, True, [2])),
                                ('1', '2'), 4)
    assert (c.episode, c.stage, c.buttons_live, c.closed_mask, c.closed_doors) == (
        4, 2, True, 0b10, (2,))
    with pytest.raises(BadMessage, match='unknown door 3'):
        messages.decode_command(Int32MultiArray(data=[4, 2, 1, 3]), ('1', '2'), 4)
    with pytest.raises(BadMessage, match='unknown stage 4'):
        messages.decode_command(Int32MultiArray(data=[4, 4, 1]), ('1', '2'), 4)
