"""What the three nodes share: message layouts and their validation, QoS, parameters, spinning.

The nodes talk over standard types only (SPEC section 6). Each lock-step message is a flat
``std_msgs`` multi-array whose single layout dimension is labelled with the field names, so a
recording reads without this code:

- ``observation`` (``Float64MultiArray``, simulator -> learner): ``OBSERVATION_FIELDS`` and then
  one ``indicator_<i>`` per indicator bit. Everything in it is a percept (SPEC section 2).
- ``action`` (``Int32MultiArray``, learner -> simulator): ``ACTION_FIELDS``; ``seq`` is the
  sequence number of the observation the action answers; no watch is ``-1, -1, -1``.
- ``command`` (``Int32MultiArray``, teacher or ``send_command`` -> simulator): ``episode``,
  ``stage``, ``buttons_live`` and then the digits of the doors closed at the episode start.
- ``episode_stats``, ``learner_events`` and ``curriculum_status`` are ``std_msgs/String`` with
  one JSON object each; ``learner_events`` has one per episode, with the learner's events since
  the previous one (the teacher's ``record`` takes them, as in the batch runner).

A decoder raises ``BadMessage`` saying what is wrong; a node logs that and ignores the message.
This module must not import the world's dynamics or hidden state: the learner imports it.
"""

from __future__ import annotations

from array import array
import dataclasses
from dataclasses import dataclass
import errno
import fcntl
import json
import math
import os
import random
import re
import signal
import struct
import sys
import time
from typing import Any

from geometry_msgs.msg import Point
import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import ColorRGBA, Float64MultiArray, Int32MultiArray, MultiArrayDimension
from std_msgs.msg import MultiArrayLayout, String

from ..core import paths
from ..core import results
from ..core.config import check_value, ConfigError, from_mapping, LearningConfig
from ..core.config import load_learning_config
from ..core.world import Percept, Watch

# -- QoS --------------------------------------------------------------------------------------
# Lock-step traffic: reliable, nothing kept for late joiners (a stale action must not replay).
LOCKSTEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
# What the lock-step publishers keep (gridworld_sim's observations, the learner's actions): a
# deep history, so that a reader that falls behind (the recorder, starved by other load or
# stopped for a moment) is repaired from it by the middleware instead of losing messages. The
# lock step itself never needs more than one; the memory is freed as the readers acknowledge.
# At the fastest measured rate (~17,000 steps/s) 100,000 messages are about 6 s of traffic; a
# reader that falls further behind loses the oldest, and its middleware reports them lost
# (the recorder logs that and the bag shows the gap). ``lockstep_depth`` overrides it.
LOCKSTEP_DEPTH = 100_000


def lockstep_pub_qos(depth: int = LOCKSTEP_DEPTH) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


LOCKSTEP_DEPTH_PARAM_DOC = ('history depth of this lock-step publisher: how far a reader (the '
                            'recorder) may fall behind before it loses messages')
# The last value is kept for late joiners: the map, markers, the teacher's latest command.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# The teacher's commands and status: latched with a deep history, so a recorder that matches
# the teacher late still receives every command sent so far (the start-up race of issue 5);
# the simulator ignores commands for episodes it has passed.
HISTORY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Low-rate reports (episode statistics): reliable, a deep queue.
REPORT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# The learner's per-episode event reports: as REPORT_QOS, and the last 1,000 are kept for a
# teacher that joins late or restarts (it needs the report of every episode it decides on) and
# for a recorder that restarts.
EVENTS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)

# -- message layouts --------------------------------------------------------------------------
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


@dataclass(frozen=True, slots=True)
class EpisodeStats:
    """The part of an ``episode_stats`` message the teacher decides on."""

    episode: int
    stage: int
    steps: int
    reward: float
    success: bool
    data: dict


def observation_values(seq: int, stage: int, width: int, height: int, p: Percept) -> tuple:
    """An observation's values, in ``observation_fields`` order."""
    return (seq, p.episode, p.step, stage, width, height, p.x, p.y, p.reward, p.episode_start,
            p.episode_end, p.reached_goal, p.bumped, p.watched, *p.indicators)


def encode_observation(seq: int, stage: int, width: int, height: int, p: Percept) -> array:
    """The ``data`` of an observation message."""
    return array('d', observation_values(seq, stage, width, height, p))


# -- the lock-step messages serialized by hand ------------------------------------------------
# Publishing pre-serialized bytes and taking raw bytes skips rclpy's conversion between Python
# message objects and C structs, about half the CPU of a round trip here. On the wire they are
# the same standard messages (any tool reads them); every message is checked against rclpy's
# own serializer when a codec is built, and anything this reader does not follow is handed to
# rclpy's deserializer.

class WireFormat:
    """A ``Float64MultiArray`` or ``Int32MultiArray`` with a fixed labelled layout: the CDR
    bytes up to the data, computed once by rclpy, then the packed values. ``decode`` reads a
    message of exactly this layout with two comparisons and one unpack.

    CDR pads the label string to 4 bytes and a ``Float64MultiArray``'s data to 8, and leaves the
    padding's content open (rclpy's serializer leaves whatever was in memory there). So
    ``prefix``, what ``encode`` sends, has zeroed padding, and ``decode`` compares the bytes
    around the padding only: ``head`` (up to the label's end) and ``dims`` (size, stride,
    data_offset and the data's length, at ``dims_at``)."""

    def __init__(self, msg_type: type, fields: tuple[str, ...]):
        self.msg_type = msg_type
        self.typecode = 'd' if msg_type is Float64MultiArray else 'i'
        n = len(fields)
        template = msg_type(layout=labelled_layout(fields), data=array(self.typecode, [0] * n))
        raw = serialize_message(template)
        endian = '<' if raw[1] == 1 else '>'
        values = struct.Struct(f'{endian}{n}{self.typecode}')
        self._pack = values.pack
        self._unpack_from = values.unpack_from
        self.size = len(raw)
        data_at = len(raw) - values.size
        ndim, n_chars = struct.unpack_from(f'{endian}2I', raw, 4)
        label_end = 12 + n_chars
        self.dims_at = 4 + (label_end - 4 + 3) // 4 * 4  # alignment counts from byte 4
        self.head = raw[:label_end]
        self.dims = raw[self.dims_at:self.dims_at + 16]
        if (ndim != 1 or len(self.dims) != 16 or data_at - self.dims_at - 16 not in (0, 4)
                or struct.unpack(f'{endian}4I', self.dims) != (n, n, 0, n)):
            raise RuntimeError(f'unexpected CDR layout of a serialized {msg_type.__name__}')
        self.prefix = (self.head + bytes(self.dims_at - label_end) + self.dims
                       + bytes(data_at - self.dims_at - 16))
        probe = tuple(range(1, n + 1))
        back = deserialize_message(self.encode(probe), msg_type)
        if tuple(back.data) != probe or back.layout.dim[0].label != ','.join(fields):
            raise RuntimeError(f'hand-serialized {msg_type.__name__} does not round-trip')
        if self.decode(self.encode(probe)) != probe:
            raise RuntimeError(f'hand-deserialized {msg_type.__name__} does not round-trip')

    def matches(self, buf: bytes) -> bool:
        """Whether ``buf`` is a message of this layout (whatever its padding holds)."""
        return (len(buf) == self.size and buf.startswith(self.head)
                and buf.startswith(self.dims, self.dims_at))

    def encode(self, values) -> bytes:
        return self.prefix + self._pack(*values)

    def decode(self, buf: bytes) -> tuple | None:
        """The values of ``buf`` if it is this layout byte for byte up to the data, else None
        (then ``multiarray_values`` reads it)."""
        if (len(buf) == self.size and buf.startswith(self.head)  # matches(), inlined: this
                and buf.startswith(self.dims, self.dims_at)):   # runs for every message
            return self._unpack_from(buf, len(self.prefix))
        return None


def direct_call(dispatcher):
    """The compiled entry point of a numba function that has one signature: a call without the
    dispatcher's type resolution (half of the call's ~0.3 us here). Only for callers that always
    pass arguments of that signature (the lanes, with their own arrays and the message's bytes);
    without exactly one signature, the dispatcher itself."""
    sigs = dispatcher.signatures
    if len(sigs) != 1:
        return dispatcher
    try:
        return dispatcher.overloads[sigs[0]].entry_point
    except (AttributeError, KeyError):  # another numba: the dispatcher does the same, slower
        return dispatcher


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


class ObservationReader:
    """``decode_observation`` for serialized observations, with a ``WireFormat`` fast path for
    each indicator count (what ``gridworld_sim`` sends); any other layout is read in full."""

    def __init__(self):
        wires = (WireFormat(Float64MultiArray, observation_fields(k))
                 for k in range(MAX_INDICATORS + 1))
        self._by_size = {w.size: w for w in wires}

    def __call__(self, buf: bytes) -> Observation:
        wire = self._by_size.get(len(buf))
        v = None if wire is None else wire.decode(buf)
        return observation_from_values(multiarray_values(buf, Float64MultiArray) if v is None
                                       else v)


class ActionReader:
    """``decode_action`` for serialized actions of one world, with a ``WireFormat`` fast path."""

    def __init__(self, width: int, height: int, n_indicators: int, n_actions: int = 4):
        self.wire = WireFormat(Int32MultiArray, ACTION_FIELDS)
        self.world = (width, height, n_indicators, n_actions)

    def __call__(self, buf: bytes) -> ActionRequest:
        v = self.wire.decode(buf)
        return action_from_values(multiarray_values(buf, Int32MultiArray) if v is None else v,
                                  *self.world)


def _integral(name: str, v: float, lo: int, hi: int = _MAX_INT) -> int:
    if not math.isfinite(v):
        raise BadMessage(f'{name} is {v!r}, not a finite number')
    i = int(v)
    if i != v:
        raise BadMessage(f'{name} is {v!r}, not an integer')
    if not lo <= i <= hi:
        raise BadMessage(f'{name} is {i}, outside [{lo}, {hi}]')
    return i


def decode_observation(msg) -> Observation:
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


def decode_action(msg, width: int, height: int, n_indicators: int,
                  n_actions: int = 4) -> ActionRequest:
    """Validate an action (a message, or its serialized bytes) against the world's size;
    raise BadMessage."""
    d = multiarray_values(msg, Int32MultiArray) if isinstance(msg, bytes) else msg.data
    return action_from_values(d, width, height, n_indicators, n_actions)


def action_from_values(d, width: int, height: int, n_indicators: int,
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


def decode_command(msg, door_labels: tuple[str, ...], n_stages: int | None) -> Command:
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


def jsonable(obj: Any) -> Any:
    """Plain JSON data: numpy scalars and arrays to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def json_msg(obj: Any) -> String:
    return String(data=json.dumps(jsonable(obj), allow_nan=False, separators=(',', ':')))


def _no_constants(name: str) -> None:
    raise BadMessage(f'JSON holds {name}, not a finite number')


def decode_json(msg) -> dict:
    try:
        data = json.loads(msg.data, parse_constant=_no_constants)
    except BadMessage:
        raise
    except ValueError as exc:
        raise BadMessage(f'not JSON: {exc}') from None
    if not isinstance(data, dict):
        raise BadMessage(f'expected a JSON object, got {type(data).__name__}')
    return data


def decode_learner_report(msg) -> tuple[int, list[dict]]:
    """Validate a ``learner_events`` message: ``(episode, events)``, each event a JSON object
    with an ``event`` name."""
    data = decode_json(msg)
    episode, events = data.get('episode'), data.get('events')
    if isinstance(episode, bool) or not isinstance(episode, int) or episode < 0:
        raise BadMessage(f'episode is {episode!r}, expected an integer >= 0')
    if not isinstance(events, list):
        raise BadMessage(f'events is {events!r}, expected a list')
    for ev in events:
        if not isinstance(ev, dict) or not isinstance(ev.get('event'), str):
            raise BadMessage(f'an event without a name: {str(ev)[:80]}')
    return episode, events


def decode_episode_stats(msg, n_stages: int) -> EpisodeStats:
    """Validate an ``episode_stats`` message for the teacher."""
    data = decode_json(msg)
    missing = [k for k in ('episode', 'stage', 'steps', 'reward', 'success') if k not in data]
    if missing:
        raise BadMessage(f'episode_stats lacks {", ".join(missing)}')

    def integer(key: str, lo: int) -> int:
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise BadMessage(f'{key} is {v!r}, expected an integer >= {lo}')
        return v

    episode, stage, steps = integer('episode', 0), integer('stage', 0), integer('steps', 0)
    if stage >= n_stages:
        raise BadMessage(f'unknown stage {stage} (the curriculum has 0..{n_stages - 1})')
    reward = data['reward']
    if isinstance(reward, bool) or not isinstance(reward, (int, float)) or not math.isfinite(
            reward):
        raise BadMessage(f'reward is {reward!r}, expected a finite number')
    if not isinstance(data['success'], bool):
        raise BadMessage(f'success is {data["success"]!r}, expected true or false')
    return EpisodeStats(episode, stage, steps, float(reward), data['success'], data)


# -- bad input --------------------------------------------------------------------------------
class BadInputLog:
    """Counts rejected messages per topic and logs each with what was wrong: the first ``full``
    of a topic as warnings, later ones at debug level plus a warning with the running count at
    most every ``period`` seconds, so a flood cannot drown the log."""

    def __init__(self, logger, full: int = 20, period: float = 5.0):
        self.logger, self.full, self.period = logger, full, period
        self.counts: dict[str, int] = {}

    def __call__(self, topic: str, reason: str) -> None:
        n = self.counts[topic] = self.counts.get(topic, 0) + 1
        if n <= self.full:
            self.logger.warning(f'ignored a bad message on {topic!r}: {reason}')
        else:
            self.logger.debug(f'ignored a bad message on {topic!r}: {reason}')
            self.logger.warning(f'ignored {n} bad messages on {topic!r} so far; last: {reason}',
                                throttle_duration_sec=self.period)

    @property
    def total(self) -> int:
        return sum(self.counts.values())


# -- parameters -------------------------------------------------------------------------------
_TYPE_NAMES = {bool: 'true or false', int: 'an integer', float: 'a number', str: 'a string'}


@dataclass(frozen=True)
class Param:
    """A node parameter: typed default, what it means, its range, whether it may change."""

    name: str
    default: bool | int | float | str
    doc: str
    lo: float | None = None
    hi: float | None = None
    read_only: bool = True
    as_text: bool = False  # a string parameter that also takes a number (-p cpus:=0)

    @property
    def kind(self) -> type:
        return type(self.default)

    def constraints(self) -> str:
        out = _TYPE_NAMES[self.kind]
        if self.lo is not None or self.hi is not None:
            lo = '-inf' if self.lo is None else self.lo
            hi = 'inf' if self.hi is None else self.hi
            out += f' in [{lo}, {hi}]'
        if self.read_only:
            out += '; read-only after start'
        return out

    def check(self, value: Any) -> Any:
        if self.as_text and isinstance(value, int) and not isinstance(value, bool):
            value = str(value)
        return check_value(f'parameter {self.name}', value, self.kind,
                           {'lo': self.lo, 'hi': self.hi})


def declare_params(node, params: list[Param]) -> dict[str, Any]:
    """Declare every parameter with a typed default and a descriptor; read and validate them.

    Numbers are declared with dynamic typing, so ``1`` and ``1.0`` both work from YAML; the
    value is then checked by the core's ``check_value``. Raises ConfigError naming the
    parameter. Afterwards, changes at run time go through ``on_set`` (validated the same way)
    and read-only parameters are refused by rclpy.
    """
    values = {}
    for prm in params:
        desc = ParameterDescriptor(name=prm.name, description=prm.doc,
                                   additional_constraints=prm.constraints(),
                                   read_only=prm.read_only,
                                   dynamic_typing=prm.kind in (int, float) or prm.as_text)
        try:
            value = node.declare_parameter(prm.name, prm.default, desc).value
        except InvalidParameterTypeException as exc:
            raise ConfigError(f'parameter {prm.name}: expected {_TYPE_NAMES[prm.kind]} '
                              f'({exc})') from None
        except InvalidParameterValueException as exc:
            raise ConfigError(f'parameter {prm.name}: {exc}') from None
        values[prm.name] = prm.check(value)
    by_name = {p.name: p for p in params}

    def on_set(changed) -> SetParametersResult:
        for p in changed:
            spec = by_name.get(p.name)
            if spec is None:
                continue
            try:
                spec.check(p.value)
            except ConfigError as exc:
                node.get_logger().warning(f'refused: {exc}')
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return values


LEARNING_SECTIONS = ('world', 'q_learning', 'evaluation', 'repair')
CPUS_PARAM = Param(
    'cpus', '', "CPUs for every thread of this process: '0', '0,2' or '1-3'; '' = the OS "
    'decides. gridworld_sim and learner in lock step are fastest on one shared core (the '
    'launch scripts do that, see README)', as_text=True)


_CPU_PART = re.compile(r'[0-9]+(-[0-9]+)?')
MAX_CPU = 8191  # the largest CPU number Linux builds allow (CONFIG_NR_CPUS <= 8192)


def parse_cpus(spec: str) -> set[int]:
    """``'0'``, ``'0,2'``, ``'1-3'`` -> a CPU set; ``''`` -> the empty set. ConfigError names
    the bad part."""
    if not spec.strip():
        return set()
    cpus: set[int] = set()
    for part in (p.strip() for p in spec.split(',')):
        if not _CPU_PART.fullmatch(part):
            raise ConfigError(f'parameter cpus: {part!r} in {spec!r} is not a CPU number or a '
                              "range like '1-3'")
        lo, _, hi = part.partition('-')
        first, last = int(lo), int(hi or lo)
        if last < first:
            raise ConfigError(f'parameter cpus: {part!r} in {spec!r} is not a valid range')
        if last > MAX_CPU:
            raise ConfigError(f'parameter cpus: CPU {last} in {spec!r} does not exist (CPU '
                              f'numbers go up to {MAX_CPU} at most)')
        cpus.update(range(first, last + 1))
    return cpus


def pin_threads(spec: str) -> set[int] | None:
    """Pin every thread of this process (rclpy's and the middleware's too, which exist before
    the node reads its parameters) to the CPUs of ``spec``; None when ``spec`` is empty.
    Raises ConfigError when a CPU is not available to this process."""
    cpus = parse_cpus(spec)
    if not cpus:
        return None
    allowed = os.sched_getaffinity(0)
    if not cpus <= allowed:
        raise ConfigError(f'parameter cpus: CPU {min(cpus - allowed)} of {spec!r} is not '
                          f'available to this process (it may use {sorted(allowed)})')
    try:
        threads = [int(t) for t in os.listdir('/proc/self/task')]
    except FileNotFoundError:  # no /proc: this thread and those it starts
        threads = [0]
    for tid in threads:
        try:
            os.sched_setaffinity(tid, cpus)
        except ProcessLookupError:  # the thread ended meanwhile
            pass
        except OSError as exc:  # e.g. a cpuset or seccomp policy forbids it
            raise ConfigError(f'parameter cpus: cannot pin to {spec!r}: {exc}') from None
    return cpus


LEARNING_CONFIG_PARAM = Param(
    'learning_config', '',
    'learning parameters file (config/learning.yaml layout) that sets the defaults of the '
    'world.*, q_learning.* and repair.* parameters; empty = the shipped config/learning.yaml')


def learning_params(base: LearningConfig, sections: tuple[str, ...]) -> list[Param]:
    """One parameter per field of the given LearningConfig sections, named ``section.field``,
    with the field's doc and range, defaulting to ``base``'s value."""
    out = []
    for sec in sections:
        sub = getattr(base, sec)
        for f in dataclasses.fields(sub):
            out.append(Param(f'{sec}.{f.name}', getattr(sub, f.name), f.metadata.get('doc', ''),
                             f.metadata.get('lo'), f.metadata.get('hi')))
    return out


def load_base_learning_config(path: str) -> LearningConfig:
    return load_learning_config(path or paths.default_learning_config())


def declare_learning_config(node, sections: tuple[str, ...]) -> LearningConfig:
    """``learning_config`` names the base file; each field of ``sections`` is a parameter that
    overrides it. Returns the validated LearningConfig; raises ConfigError."""
    base_path = declare_params(node, [LEARNING_CONFIG_PARAM])['learning_config']
    base = load_base_learning_config(base_path)
    values = declare_params(node, learning_params(base, sections))
    data = dataclasses.asdict(base)
    for name, v in values.items():
        sec, key = name.split('.', 1)
        data[sec][key] = v
    return from_mapping(LearningConfig, data, 'parameters')


def help_text(prog: str, description: str, params: list[Param]) -> str:
    """``--help`` output: usage and a table of the node's parameters."""
    lines = [f'usage: {prog} [--help] [--ros-args --params-file FILE -p NAME:=VALUE ...]', '',
             description, '', 'parameters (set with -p NAME:=VALUE or a params file):']
    width = max(len(p.name) for p in params)
    for p in params:
        default = repr(p.default) if isinstance(p.default, str) else str(p.default).lower() \
            if isinstance(p.default, bool) else str(p.default)
        lines.append(f'  {p.name:<{width}}  {default:<10} {p.doc} ({p.constraints()})')
    return '\n'.join(lines)


def handle_cli(args: list[str] | None, prog: str, description: str,
               params_fn) -> int | None:
    """Non-ROS command-line arguments: ``--help`` prints the parameters and returns 0; anything
    else unknown returns 2. None means: go on and start the node."""
    argv = sys.argv if args is None else list(args)
    rest = rclpy.utilities.remove_ros_args(argv)[1:]
    if any(a in ('-h', '--help') for a in rest):
        print(help_text(prog, description, params_fn()))
        return 0
    if rest:
        print(f'{prog}: error: unknown argument {rest[0]!r} (node parameters go after '
              f'--ros-args, e.g. --ros-args -p seed:=3; see --help)', file=sys.stderr)
        return 2
    return None


# -- executing --------------------------------------------------------------------------------
SPIN_TIMEOUT_S = 0.2


def make_executor(context=None):
    """The EventsExecutor (about 5x the default executor's round trips here, SPEC section 6),
    or the default one where the experimental executor is missing."""
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:  # pragma: no cover - other rclpy builds
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def spin_until(executor, done, context=None, stopped=None) -> None:
    """Spin until ``done`` (an rclpy Future) completes, ``stopped()`` is true or the context shuts
    down, always with a timeout: in this build ``EventsExecutor.spin()`` without one busy-loops
    and ignores SIGTERM."""
    ctx = context or rclpy.get_default_context()
    while ctx.ok() and not done.done() and not (stopped and stopped()):
        executor.spin_until_future_complete(done, timeout_sec=SPIN_TIMEOUT_S)


class SubscriberWait:
    """``wait_for_subscriber``: whether the node called ``name`` subscribes to every one of
    ``publishers``' topics yet (always, when ``name`` is empty). A node's name reaches the
    others separately from its endpoints (rmw's discovery info), and once in a loaded
    full-suite run it never reached a restarted simulator, which then waited for good: after
    ``timeout`` seconds (10) the wait ends with a warning (what the subscriber then misses, the
    bag's completeness check reports)."""

    TIMEOUT_S = 10.0

    def __init__(self, node, name: str, publishers, timeout: float = TIMEOUT_S):
        self.node, self.name, self.publishers = node, name, tuple(publishers)
        self.deadline = time.monotonic() + timeout
        self.done = not name

    def ready(self) -> bool:
        if self.done:
            return True
        if all(any(i.node_name == self.name for i in
                   self.node.get_subscriptions_info_by_topic(p.topic_name))
               for p in self.publishers):
            self.done = True
        elif time.monotonic() > self.deadline:
            self.done = True
            self.node.get_logger().warning(
                f'{self.name} has not been seen subscribing to '
                + ', '.join(p.topic_name for p in self.publishers)
                + f' after {SubscriberWait.TIMEOUT_S:.0f} s; going on without it')
        return self.done


def wait_acked(node, publishers, seconds: float = 3.0) -> None:
    """Before a node ends: wait (``seconds`` at most each) until every reliable subscriber
    acknowledged what ``publishers`` sent, so that a reader that fell behind (the recorder)
    still gets the last messages from the publishers' history. Nothing to wait for once the
    context is shut down."""
    if not node.context.ok():
        return
    for pub in publishers:
        try:
            pub.wait_for_all_acked(Duration(seconds=seconds))
        except Exception:  # noqa: BLE001 - a publisher already gone: nothing to wait for
            pass


def run_node(args: list[str] | None, name: str, description: str, params_fn, make_node,
             refuse: tuple[type[BaseException], ...]) -> int:
    """The Jazzy ``main`` (ros2/demos ``talker.py``) shared by the nodes: init, build, spin with a
    timeout until the node is done, then ``close()`` (if it has one), destroy and shut down. An
    exception of a ``refuse`` type while building is a bad input: one fatal line, exit 2."""
    code = handle_cli(args, name, description, params_fn)
    if code is not None:
        return code
    # SIGINT and SIGTERM end the spinning and leave the context up, so that ``close`` can still
    # wait for the subscribers' acknowledgements (``wait_acked``); a second signal shuts the
    # context down at once.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signals = []

    def on_signal(signum, _frame) -> None:
        signals.append(signum)
        if len(signals) > 1:
            rclpy.try_shutdown()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    node = None
    try:
        node = make_node()
        executor = make_executor()
        executor.add_node(node)
        spin_until(executor, node.done, stopped=lambda: bool(signals))
    except refuse as exc:
        rclpy.logging.get_logger(name).fatal(f'refusing to start: {exc}')
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # A signal shut the context down while the node was starting: a clean stop too.
    finally:
        if node is not None:
            if hasattr(node, 'close'):
                node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


# -- markers and map frame --------------------------------------------------------------------
def cell_point(x: float, y: float, height: int, z: float = 0.0) -> Point:
    """The centre of cell (x, y) in the map frame: 1 m cells, row 0 of the text at the top."""
    return Point(x=float(x) + 0.5, y=float(height - 1 - y) + 0.5, z=z)


def color(r: float, g: float, b: float, a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=r, g=g, b=b, a=a)


# -- domain ids -------------------------------------------------------------------------------
DOMAIN_LOCK_DIR = '/tmp/prospective_repair_domains'
DOMAIN_RANGE = (10, 100)


def reserve_domain_id(ids: list[int] | None = None) -> tuple[int, int]:
    """A ROS_DOMAIN_ID no other run of this project holds: ``(id, fd)``; the id stays reserved
    while ``fd`` is open (a ``flock`` on ``DOMAIN_LOCK_DIR/<id>.lock``, the same lock the
    launch scripts take). ``ids``: the ones to try, in order (default: ``DOMAIN_RANGE``,
    shuffled)."""
    os.makedirs(DOMAIN_LOCK_DIR, exist_ok=True)
    if ids is None:
        ids = list(range(DOMAIN_RANGE[0], DOMAIN_RANGE[1] + 1))
        random.SystemRandom().shuffle(ids)
    for i in ids:
        fd = os.open(os.path.join(DOMAIN_LOCK_DIR, f'{i}.lock'), os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EAGAIN, errno.EACCES):
                continue
            raise
        return i, fd
    raise RuntimeError(f'no free ROS_DOMAIN_ID among {min(ids)}-{max(ids)} (locks in '
                       f'{DOMAIN_LOCK_DIR})')


def write_json(path: str, obj: Any) -> None:
    """Write JSON atomically (temporary file, then rename)."""
    results.write_json(path, jsonable(obj))
