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
This module must not import the world's dynamics or hidden state: the learner imports it.
"""

from __future__ import annotations

from array import array
from collections.abc import Sequence
from dataclasses import dataclass
import math
import struct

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


def _integral(name: str, v: float, lo: int, hi: int = _MAX_INT) -> int:
    if not math.isfinite(v):
        raise BadMessage(f'{name} is {v!r}, not a finite number')
    i = int(v)
    if i != v:
        raise BadMessage(f'{name} is {v!r}, not an integer')
    if not lo <= i <= hi:
        raise BadMessage(f'{name} is {i}, outside [{lo}, {hi}]')
    return i


def decode_observation(msg: Float64MultiArray | bytes) -> Observation:
    """Validate an observation (a message, or its serialized bytes); raise BadMessage naming
    the first problem."""
    if isinstance(msg, bytes):
        v = multiarray_values(msg, Float64MultiArray)
    else:
        v = msg.data.tolist() if isinstance(msg.data, array) else [float(a) for a in msg.data]
    return observation_from_values(v)


_BITS = frozenset((0, 1))


def observation_from_values(v: list[float] | tuple[float, ...]) -> Observation:
    """An ``Observation`` from its values (floats, ``observation_fields`` order), validated."""
    n = len(v)
    if not _N_OBS <= n <= _N_OBS + MAX_INDICATORS:
        raise BadMessage(f'observation has {n} values, expected {_N_OBS} + 0..{MAX_INDICATORS} '
                         f'indicators ({",".join(OBSERVATION_FIELDS)},indicator_...)')
    # The fast path: a few cheap checks in C; any doubt goes to the field-by-field check, which
    # names the problem. (A tuple of ints equals the tuple of floats it came from only when
    # every float is integral; int() of NaN or infinity raises.)
    v = tuple(v)
    head, tail, reward = v[:8], v[9:], v[8]
    try:
        ihead, itail = tuple(map(int, head)), tuple(map(int, tail))
    except (ValueError, OverflowError):
        return _decode_observation_checked(v)
    if ihead != head or itail != tail or not -1e300 < reward < 1e300:
        return _decode_observation_checked(v)
    seq, episode, step, stage, width, height, x, y = ihead
    start, end, goal, bumped, watched = itail[:5]
    bits = itail[5:]
    if (min(seq, episode, step, stage) < 0
            or max(seq, episode, step, stage, width, height) > _MAX_INT
            or not (0 <= x < width and 0 <= y < height and -1 <= watched <= 1)
            or not (_BITS.issuperset(bits) and _BITS.issuperset(itail[:4]))
            or (start and (step or end)) or (goal and not end)):
        return _decode_observation_checked(v)
    return Observation(seq, stage, width, height,
                       Percept(x, y, bits, reward, start == 1, end == 1, goal == 1, bumped == 1,
                               watched, episode, step))


def _decode_observation_checked(d: list[float]) -> Observation:
    n = len(d)
    seq = _integral('seq', d[0], 0)
    episode = _integral('episode', d[1], 0)
    step = _integral('step', d[2], 0)
    stage = _integral('stage', d[3], 0)
    width = _integral('width', d[4], 1)
    height = _integral('height', d[5], 1)
    x = _integral('x', d[6], 0, width - 1)
    y = _integral('y', d[7], 0, height - 1)
    reward = d[8]
    if not math.isfinite(reward):
        raise BadMessage(f'reward is {reward!r}, not a finite number')
    start, end, goal, bumped = (_integral(OBSERVATION_FIELDS[i], d[i], 0, 1)
                                for i in (9, 10, 11, 12))
    watched = _integral('watched', d[13], -1, 1)
    bits = tuple(_integral(f'indicator_{i}', d[_N_OBS + i], 0, 1) for i in range(n - _N_OBS))
    if start and (step != 0 or end):
        raise BadMessage(f'episode_start with step {step} and episode_end {end}')
    if goal and not end:
        raise BadMessage('reached_goal without episode_end')
    p = Percept(x=x, y=y, indicators=bits, reward=float(reward), episode_start=bool(start),
                episode_end=bool(end), reached_goal=bool(goal), bumped=bool(bumped),
                watched=watched, episode=episode, step=step)
    return Observation(seq=seq, stage=stage, width=width, height=height, percept=p)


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
    """An ``ActionRequest`` from its values (``ACTION_FIELDS`` order), validated."""
    if len(d) != len(ACTION_FIELDS):
        raise BadMessage(f'action has {len(d)} values, expected {len(ACTION_FIELDS)} '
                         f'({",".join(ACTION_FIELDS)})')
    seq, episode, step, action, wx, wy, wb = map(int, d)
    if seq < 0 or episode < 0 or step < 0:
        raise BadMessage(f'negative counter: seq {seq}, episode {episode}, step {step}')
    if not 0 <= action < n_actions:
        raise BadMessage(f'unknown action {action} (expected 0..{n_actions - 1}: up, down, '
                         'left, right)')
    if wx == -1 and wy == -1 and wb == -1:
        return ActionRequest(seq, episode, step, action, None)
    if not (0 <= wx < width and 0 <= wy < height and 0 <= wb < n_indicators):
        raise BadMessage(f'watch ({wx}, {wy}, bit {wb}) is outside the {width} x {height} map '
                         f'or its {n_indicators} indicator bits')
    return ActionRequest(seq, episode, step, action, Watch(wx, wy, wb))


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
