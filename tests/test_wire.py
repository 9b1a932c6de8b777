"""``nodes/wire.py``, the fast codecs: they read what the general ones of ``nodes/messages.py``
read and refuse the same messages."""

from __future__ import annotations

from array import array
import math
import random

import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from prospective_repair.core.world import Percept
from prospective_repair.nodes.messages import (BadMessage, decode_action, decode_observation,
                                               labelled_layout, MAX_INDICATORS, Observation,
                                               OBSERVATION_FIELDS, observation_fields)
from prospective_repair.nodes.wire import ActionReader, ObservationReader, WireFormat


# -- the fast codecs ------------------------------------------------------------------------------
def _outcome(fn, arg):
    try:
        return fn(arg)
    except BadMessage as exc:
        return f'BadMessage: {exc}'


def _observation_values(rng: random.Random, k: int) -> list[float]:
    end = rng.random() < 0.1
    start = not end and rng.random() < 0.1
    v = [rng.randrange(100000), rng.randrange(50), 0 if start else rng.randrange(1, 2000),
         rng.randrange(8), 30, 30, rng.randrange(30), rng.randrange(30),
         rng.choice([-0.01, 0.99, 0.0]), int(start), int(end), int(end and rng.random() < 0.5),
         rng.randrange(2), rng.randrange(-1, 2), *(rng.randrange(2) for _ in range(k))]
    return [float(x) for x in v]


def _spoil(rng: random.Random, v: list[float]) -> list[float]:
    v = list(v)
    i = rng.randrange(len(v))
    v[i] = rng.choice([math.nan, math.inf, -math.inf, 0.5, -3.0, 2.0 ** 40, 7.0, 1e301, -0.0,
                       2.0 ** 31, 2.0 ** 31 - 1, 1.0 + 2 ** -40])
    return v


def _reference_integral(name: str, v: float, lo: int, hi: int = 2 ** 31 - 1) -> int:
    if not math.isfinite(v):
        raise BadMessage(f'{name} is {v!r}, not a finite number')
    i = int(v)
    if i != v:
        raise BadMessage(f'{name} is {v!r}, not an integer')
    if not lo <= i <= hi:
        raise BadMessage(f'{name} is {i}, outside [{lo}, {hi}]')
    return i


def reference_observation(d: list[float]) -> Observation:
    """The observation rule field by field in plain Python (the previous decoder): the oracle
    of ``observation_problem`` and its messages."""
    n = len(d)
    seq = _reference_integral('seq', d[0], 0)
    episode = _reference_integral('episode', d[1], 0)
    step = _reference_integral('step', d[2], 0)
    stage = _reference_integral('stage', d[3], 0)
    width = _reference_integral('width', d[4], 1)
    height = _reference_integral('height', d[5], 1)
    x = _reference_integral('x', d[6], 0, width - 1)
    y = _reference_integral('y', d[7], 0, height - 1)
    reward = d[8]
    if not math.isfinite(reward):
        raise BadMessage(f'reward is {reward!r}, not a finite number')
    start, end, goal, bumped = (_reference_integral(OBSERVATION_FIELDS[i], d[i], 0, 1)
                                for i in (9, 10, 11, 12))
    watched = _reference_integral('watched', d[13], -1, 1)
    k = len(OBSERVATION_FIELDS)
    bits = tuple(_reference_integral(f'indicator_{i}', d[k + i], 0, 1) for i in range(n - k))
    if start and (step != 0 or end):
        raise BadMessage(f'episode_start with step {step} and episode_end {end}')
    if goal and not end:
        raise BadMessage('reached_goal without episode_end')
    p = Percept(x=x, y=y, indicators=bits, reward=float(reward), episode_start=bool(start),
                episode_end=bool(end), reached_goal=bool(goal), bumped=bool(bumped),
                watched=watched, episode=episode, step=step)
    return Observation(seq=seq, stage=stage, width=width, height=height, percept=p)


def test_observation_reader_agrees_with_decode_observation():
    """Over valid and spoiled observations of every indicator count, the fast reader returns
    what ``decode_observation`` returns and refuses with the same message."""
    rng = random.Random(7)
    read = ObservationReader()
    refused = 0
    for _ in range(3000):
        k = rng.randrange(MAX_INDICATORS + 1)
        v = _observation_values(rng, k)
        if rng.random() < 0.5:
            v = _spoil(rng, v)
        wire = WireFormat(Float64MultiArray, observation_fields(k))
        fast = wire.encode(v)
        general = serialize_message(Float64MultiArray(data=array('d', v)))  # no labels
        expected = _outcome(decode_observation, Float64MultiArray(data=array('d', v)))
        # the compiled rule decides, and names the problem, as the field-by-field reference
        assert expected == _outcome(reference_observation, list(v))
        assert _outcome(read, fast) == expected
        assert _outcome(read, general) == expected
        refused += isinstance(expected, str)
    assert 300 < refused < 2700  # both kinds were exercised


def test_wire_format_decodes_only_its_own_layout():
    obs3 = WireFormat(Float64MultiArray, observation_fields(3))
    obs2 = WireFormat(Float64MultiArray, observation_fields(2))
    values = tuple(float(i) for i in range(17))
    assert obs3.decode(obs3.encode(values)) == values
    assert obs2.decode(obs3.encode(values)) is None  # other length
    fields = observation_fields(3)
    same_size = [  # the same length as obs3's messages, another layout: must not be read
        Float64MultiArray(layout=labelled_layout(('Seq',) + fields[1:]),
                          data=array('d', values)),  # one letter of the label differs
        Float64MultiArray(layout=labelled_layout(fields), data=array('d', values)),
    ]
    same_size[1].layout.data_offset = 1
    same_size.append(Float64MultiArray(layout=labelled_layout(fields),
                                       data=array('d', values)))
    same_size[2].layout.dim[0].stride = 99
    for msg in same_size:
        raw = serialize_message(msg)
        assert len(raw) == obs3.size and obs3.decode(raw) is None
    assert obs3.decode(obs3.encode(values)[:-1]) is None  # truncated


@pytest.mark.parametrize('junk', [b'', b'\x00', b'\x00\x01\x00\x00', b'\xff' * 40,
                                  b'\x00\x01\x00\x00' + b'\xff' * 64, b'not CDR at all'])
def test_readers_refuse_bytes_that_are_no_message(junk):
    """Bytes rclpy's deserializer cannot read are a BadMessage (logged and ignored by the
    nodes), not its RMWError."""
    with pytest.raises(BadMessage, match='not a serialized Float64MultiArray'):
        ObservationReader()(junk)
    with pytest.raises(BadMessage, match='not a serialized Int32MultiArray'):
        ActionReader(11, 5, 3)(junk)


def test_action_reader_agrees_with_decode_action():
    rng = random.Random(3)
    read = ActionReader(11, 5, 3)
    for _ in range(2000):
        v = [rng.randrange(-2, 50), rng.randrange(-1, 9), rng.randrange(-1, 9),
             rng.randrange(-1, 6), rng.randrange(-2, 12), rng.randrange(-2, 6),
             rng.randrange(-2, 4)]
        if rng.random() < 0.4:
            v[4:] = [-1, -1, -1]
        msg = Int32MultiArray(data=array('i', v))
        expected = _outcome(lambda m: decode_action(m, 11, 5, 3), msg)
        assert _outcome(read, read.wire.encode(v)) == expected
        assert _outcome(read, serialize_message(msg)) == expected
