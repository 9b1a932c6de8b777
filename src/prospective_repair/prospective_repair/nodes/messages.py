"""The lock-step messages: their labelled layouts, encoders and validating decoders.

The nodes talk over standard types only (SPEC section 6). Each lock-step message is a flat
``std_msgs`` multi-array whose single layout dimension is labelled with the field names, so a
recording reads without this code:

- ``observation`` (``Float64MultiArray``, simulator -> learner): ``OBSERVATION_FIELDS`` and then
  one ``indicator_<i>`` per indicator bit. Everything in it is a percept (SPEC section 2).
- ``action`` (``Int32MultiArray``, learner -> simulator): ``ACTION_FIELDS``; ``seq`` is the
  sequence number of the observation the action answers; no watch is ``-1, -1, -1``.
- ``command`` (``Int32MultiArray``, teacher or ``send_command`` -> simulator): ``episode``,
  ``stage``, ``buttons_live`` and then the digits of the doors closed at the episode start.

The JSON reports (``episode_stats``, ``learner_events``, ``curriculum_status``) are in
``reports``; the fast path of the two lock-step messages (bytes serialized by hand) in ``wire``.
A decoder raises ``BadMessage`` saying what is wrong; a node logs that and ignores the message.
What an observation or an action must be is one rule each, compiled (``observation_problem``,
``action_problem``): the Python decoders raise its finding with a message naming the field, the
nodes' compiled lanes decline on it.
This module must not import the world's dynamics or hidden state: the learner imports it.
"""

from __future__ import annotations

from array import array
from collections.abc import Sequence
from dataclasses import dataclass
import math
import struct

import numba
import numpy as np
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray, Int32MultiArray, MultiArrayDimension
from std_msgs.msg import MultiArrayLayout

from ..core.world import Percept, Watch

OBSERVATION_FIELDS = ('seq', 'episode', 'step', 'stage', 'width', 'height', 'x', 'y', 'reward',
                      'episode_start', 'episode_end', 'reached_goal', 'bumped', 'watched')
ACTION_FIELDS = ('seq', 'episode', 'step', 'action', 'watch_x', 'watch_y', 'watch_bit')
COMMAND_FIELDS = ('episode', 'stage', 'buttons_live')  # then the closed doors' digits
MAX_INDICATORS = 9
_N_OBS = len(OBSERVATION_FIELDS)
_MAX_INT = 2 ** 31 - 1


class BadMessage(ValueError):
    """A message is malformed or out of range; the text says what was wrong."""


# What observation_problem and action_problem find (the first problem, in field order)
(OK, WRONG_LENGTH, NOT_FINITE, NOT_INTEGER, OUT_OF_RANGE, START_WITH_STEPS, GOAL_WITHOUT_END,
 NEGATIVE_COUNTER, UNKNOWN_ACTION, WATCH_OUTSIDE) = range(10)
# The observation's fields by position (OBSERVATION_FIELDS order; numba compiles them in, and
# its cache follows this file)
(_SEQ, _EPISODE, _STEP, _STAGE, _WIDTH, _HEIGHT, _X, _Y, _REWARD, _START, _END, _GOAL,
 _BUMPED, _WATCHED) = (OBSERVATION_FIELDS.index(name) for name in (
    'seq', 'episode', 'step', 'stage', 'width', 'height', 'x', 'y', 'reward', 'episode_start',
    'episode_end', 'reached_goal', 'bumped', 'watched'))

(_A_SEQ, _A_EPISODE, _A_STEP, _A_ACTION, _A_WX, _A_WY, _A_WB) = (
    ACTION_FIELDS.index(name) for name in ('seq', 'episode', 'step', 'action', 'watch_x',
                                           'watch_y', 'watch_bit'))


@numba.njit(cache=True, nogil=True, inline='always')
def _integral_problem(x: float, lo: int, hi: int) -> int:  # pragma: no cover - compiled
    if not math.isfinite(x):
        return NOT_FINITE
    if x != math.floor(x):
        return NOT_INTEGER
    if not lo <= x <= hi:
        return OUT_OF_RANGE
    return OK


@numba.njit(cache=True, nogil=True)
def observation_problem(v: np.ndarray) -> tuple[int, int, int, int]:  # pragma: no cover
    """The first problem of an observation's values (float64, ``observation_fields`` order),
    field by field: (code, field index, low, high), code OK when there is none. Counters and
    the map's size are integers in [0 or 1, 2**31 - 1], x and y on the map, the reward finite,
    flags and indicator bits 0 or 1, watched -1, 0 or 1; an episode starts at step 0 and not
    at its end; the goal ends an episode."""
    n = v.shape[0]
    if not _N_OBS <= n <= _N_OBS + MAX_INDICATORS:
        return WRONG_LENGTH, -1, 0, 0
    for i in (_SEQ, _EPISODE, _STEP, _STAGE, _WIDTH, _HEIGHT):
        lo = 1 if i == _WIDTH or i == _HEIGHT else 0
        code = _integral_problem(v[i], lo, _MAX_INT)
        if code != OK:
            return code, i, lo, _MAX_INT
    for i, size in ((_X, _WIDTH), (_Y, _HEIGHT)):
        hi = np.int64(v[size]) - 1
        code = _integral_problem(v[i], 0, hi)
        if code != OK:
            return code, i, 0, hi
    if not math.isfinite(v[_REWARD]):
        return NOT_FINITE, _REWARD, 0, 0
    for i in range(_START, n):
        lo = -1 if i == _WATCHED else 0
        code = _integral_problem(v[i], lo, 1)
        if code != OK:
            return code, i, lo, 1
    if v[_START] == 1 and (v[_STEP] != 0 or v[_END] == 1):
        return START_WITH_STEPS, _START, 0, 0
    if v[_GOAL] == 1 and v[_END] != 1:
        return GOAL_WITHOUT_END, _GOAL, 0, 0
    return OK, -1, 0, 0


@numba.njit(cache=True, nogil=True)
def action_problem(d: np.ndarray, width: int, height: int, n_indicators: int,
                   n_actions: int) -> int:  # pragma: no cover - compiled
    """The first problem of an action's values (int64, ``ACTION_FIELDS`` order) for a world of
    ``width`` x ``height`` cells with ``n_indicators`` bits: a code, OK when there is none.
    Counters are not negative, the action is one of ``n_actions``, and the watch is (-1, -1,
    -1) or a cell of the map and one of its bits."""
    if d.shape[0] != len(ACTION_FIELDS):
        return WRONG_LENGTH
    if d[_A_SEQ] < 0 or d[_A_EPISODE] < 0 or d[_A_STEP] < 0:
        return NEGATIVE_COUNTER
    if not 0 <= d[_A_ACTION] < n_actions:
        return UNKNOWN_ACTION
    wx, wy, wb = d[_A_WX], d[_A_WY], d[_A_WB]
    if wx == -1 and wy == -1 and wb == -1:
        return OK
    if not (0 <= wx < width and 0 <= wy < height and 0 <= wb < n_indicators):
        return WATCH_OUTSIDE
    return OK


def labelled_layout(fields: tuple[str, ...] | list[str]) -> MultiArrayLayout:
    """One dimension whose label names the fields in order (``seq,episode,...``)."""
    n = len(fields)
    return MultiArrayLayout(dim=[MultiArrayDimension(label=','.join(fields), size=n, stride=n)],
                            data_offset=0)


def observation_fields(n_indicators: int) -> tuple[str, ...]:
    return OBSERVATION_FIELDS + tuple(f'indicator_{i}' for i in range(n_indicators))


def command_fields(n_closed: int) -> tuple[str, ...]:
    return COMMAND_FIELDS + ('closed_door',) * n_closed


# Observation and ActionRequest are built once per step: plain slotted records (a frozen
# dataclass takes about 1 us more to build here, a tenth of a node's Python work per step).
@dataclass(slots=True)
class Observation:
    """A decoded observation: the percept plus the transport's counters and the world's size."""

    seq: int
    stage: int
    width: int
    height: int
    percept: Percept


@dataclass(slots=True)
class ActionRequest:
    """A decoded action: which observation it answers, the move and the indicator to watch."""

    seq: int
    episode: int
    step: int
    action: int
    watch: Watch | None


@dataclass(frozen=True, slots=True)
class Command:
    """A decoded curriculum command. ``episode`` -1 means: at the next episode start."""

    episode: int
    stage: int
    buttons_live: bool
    closed_mask: int  # bit k = door index k (the map's k-th door digit) closed
    closed_doors: tuple[int, ...]  # the closed doors' digits, as sent


def observation_values(seq: int, stage: int, width: int, height: int, p: Percept) -> tuple:
    """An observation's values, in ``observation_fields`` order."""
    return (seq, p.episode, p.step, stage, width, height, p.x, p.y, p.reward, p.episode_start,
            p.episode_end, p.reached_goal, p.bumped, p.watched, *p.indicators)


def encode_observation(seq: int, stage: int, width: int, height: int, p: Percept) -> array:
    """The ``data`` of an observation message."""
    return array('d', observation_values(seq, stage, width, height, p))


def multiarray_values(buf: bytes, msg_type: type) -> list:
    """The data of a serialized ``Float64MultiArray`` / ``Int32MultiArray`` (any layout)."""
    typecode, size = ('d', 8) if msg_type is Float64MultiArray else ('i', 4)
    try:
        if buf[0] == 0 and buf[1] in (0, 1):  # plain CDR, big or little endian
            endian = '<' if buf[1] == 1 else '>'
            u32 = struct.Struct(endian + 'I').unpack_from
            pos = 4  # alignment counts from here, the end of the encapsulation header
            (ndim,) = u32(buf, pos)
            pos += 4
            if ndim <= 64:
                for _ in range(ndim):
                    (n_chars,) = u32(buf, pos)
                    pos = 4 + (pos + 4 + n_chars - 4 + 3) // 4 * 4 + 8  # label, size, stride
                (n,) = u32(buf, pos + 4)  # after data_offset
                pos = 4 + (pos + 8 - 4 + size - 1) // size * size
                if pos + n * size <= len(buf):
                    return list(struct.unpack_from(f'{endian}{n}{typecode}', buf, pos))
    except (IndexError, struct.error):
        pass
    try:
        return list(deserialize_message(buf, msg_type).data)
    except Exception as exc:  # rclpy raises its RMWError (or others) on bytes it cannot read
        raise BadMessage(f'{len(buf)} bytes that are not a serialized {msg_type.__name__} '
                         f'({type(exc).__name__})') from None


def decode_observation(msg: Float64MultiArray | bytes) -> Observation:
    """Validate an observation (a message, or its serialized bytes); raise BadMessage naming
    the first problem."""
    if isinstance(msg, bytes):
        v = multiarray_values(msg, Float64MultiArray)
    else:
        v = msg.data.tolist() if isinstance(msg.data, array) else [float(a) for a in msg.data]
    return observation_from_values(v)


def observation_from_values(v: list[float] | tuple[float, ...]) -> Observation:
    """An ``Observation`` from its values (floats, ``observation_fields`` order), validated by
    ``observation_problem``; BadMessage names the first problem."""
    code, i, lo, hi = observation_problem(np.asarray(v, dtype=np.float64))
    if code != OK:
        raise BadMessage(_observation_message(v, code, i, lo, hi))
    seq, episode, step, stage, width, height, x, y = map(int, v[:_REWARD])
    start, end, goal, bumped, watched, *bits = map(int, v[_START:])
    return Observation(seq, stage, width, height,
                       Percept(x, y, tuple(bits), float(v[_REWARD]), start == 1, end == 1,
                               goal == 1, bumped == 1, watched, episode, step))


def _observation_message(v: Sequence[float], code: int, i: int, lo: int, hi: int) -> str:
    n = len(v)
    if code == WRONG_LENGTH:
        return (f'observation has {n} values, expected {_N_OBS} + 0..{MAX_INDICATORS} '
                f'indicators ({",".join(OBSERVATION_FIELDS)},indicator_...)')
    if code == START_WITH_STEPS:
        return f'episode_start with step {int(v[_STEP])} and episode_end {int(v[_END])}'
    if code == GOAL_WITHOUT_END:
        return 'reached_goal without episode_end'
    name = observation_fields(n - _N_OBS)[i]
    if code == NOT_FINITE:
        return f'{name} is {v[i]!r}, not a finite number'
    if code == NOT_INTEGER:
        return f'{name} is {v[i]!r}, not an integer'
    return f'{name} is {int(v[i])}, outside [{lo}, {hi}]'


def encode_action(seq: int, episode: int, step: int, action: int, watch: Watch | None) -> array:
    if watch is None:
        return array('i', (seq, episode, step, action, -1, -1, -1))
    return array('i', (seq, episode, step, action, watch.x, watch.y, watch.bit))


def decode_action(msg: Int32MultiArray | bytes, width: int, height: int, n_indicators: int,
                  n_actions: int = 4) -> ActionRequest:
    """Validate an action (a message, or its serialized bytes) against the world's size;
    raise BadMessage."""
    d = multiarray_values(msg, Int32MultiArray) if isinstance(msg, bytes) else msg.data
    return action_from_values(d, width, height, n_indicators, n_actions)


def action_from_values(d: Sequence[int], width: int, height: int, n_indicators: int,
                       n_actions: int = 4) -> ActionRequest:
    """An ``ActionRequest`` from its values (``ACTION_FIELDS`` order), validated by
    ``action_problem``; BadMessage says what is wrong."""
    code = action_problem(np.asarray(d, dtype=np.int64), width, height, n_indicators, n_actions)
    if code == WRONG_LENGTH:
        raise BadMessage(f'action has {len(d)} values, expected {len(ACTION_FIELDS)} '
                         f'({",".join(ACTION_FIELDS)})')
    seq, episode, step, action, wx, wy, wb = (int(d[i]) for i in (
        _A_SEQ, _A_EPISODE, _A_STEP, _A_ACTION, _A_WX, _A_WY, _A_WB))
    if code == NEGATIVE_COUNTER:
        raise BadMessage(f'negative counter: seq {seq}, episode {episode}, step {step}')
    if code == UNKNOWN_ACTION:
        raise BadMessage(f'unknown action {action} (expected 0..{n_actions - 1}: up, down, '
                         'left, right)')
    if code == WATCH_OUTSIDE:
        raise BadMessage(f'watch ({wx}, {wy}, bit {wb}) is outside the {width} x {height} map '
                         f'or its {n_indicators} indicator bits')
    watch = None if (wx, wy, wb) == (-1, -1, -1) else Watch(wx, wy, wb)
    return ActionRequest(seq, episode, step, action, watch)


def encode_command(episode: int, stage: int, buttons_live: bool,
                   closed_doors: list[int] | tuple[int, ...]) -> array:
    return array('i', (episode, stage, int(buttons_live), *closed_doors))


def decode_command(msg: Int32MultiArray, door_labels: tuple[str, ...],
                   n_stages: int | None) -> Command:
    """Validate a curriculum command against the map's doors and the curriculum's stages."""
    d = msg.data
    if len(d) < len(COMMAND_FIELDS) or len(d) > len(COMMAND_FIELDS) + len(door_labels):
        raise BadMessage(f'command has {len(d)} values, expected {len(COMMAND_FIELDS)} '
                         f'(episode,stage,buttons_live) + up to {len(door_labels)} door digits')
    episode, stage, live = (int(v) for v in d[:3])
    if episode < -1:
        raise BadMessage(f'episode {episode} (expected -1 for "next episode", or >= 0)')
    if stage < 0 or (n_stages is not None and stage >= n_stages):
        known = 'a stage index >= 0' if n_stages is None else f'0..{n_stages - 1}'
        raise BadMessage(f'unknown stage {stage} (expected {known})')
    if live not in (0, 1):
        raise BadMessage(f'buttons_live is {live}, expected 0 or 1')
    mask, doors = 0, []
    for v in d[3:]:
        label = str(int(v))
        if label not in door_labels:
            raise BadMessage(f'unknown door {int(v)} (doors on this map: '
                             f'{", ".join(door_labels) or "none"})')
        k = door_labels.index(label)
        if (mask >> k) & 1:
            raise BadMessage(f'door {label} listed twice')
        mask |= 1 << k
        doors.append(int(v))
    return Command(episode, stage, bool(live), mask, tuple(doors))
