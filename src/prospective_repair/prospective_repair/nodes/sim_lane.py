"""The simulator node's compiled lane: a world step answered in one numba call.

Most actions ask for the same thing: check the action, move the robot, publish the percepts of
its new cell. In Python (``wire.ActionReader``, ``GridWorld.step``, the observation's
encoding) that costs the simulator about as much CPU per step as the bare transport does, so
for those steps one compiled call goes from the action's bytes to the observation's bytes,
with every check that ``ActionReader`` and ``GridworldSim`` make and the world's move rule
itself (``core.rules.world_move``, which ``GridWorld.step`` calls too). Where each value sits in
the messages comes from their layouts (``ACTION_FIELDS``, ``observation_fields``), handed to the
compiled code in its state array.

It declines, changing nothing, whatever it is not sure of: a message it does not accept, a
repeat, an action for another step, and every step that ends an episode (the goal or the step
cap: the Python path publishes the episode's statistics). ``take_back`` then hands the world its
hidden state back (``GridWorld.hidden_state()`` is the simulator's own).
"""

from __future__ import annotations

import sys

import numba
import numpy as np
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from .messages import ACTION_FIELDS, action_problem, observation_fields, OK
from .wire import direct_call, WireFormat
from ..core.rules import world_move
from ..core.world import GridWorld

# Slots of the int64 state array; the map's tables follow at the offsets in MOVE..DOORS
SEQ, CELL, MASK, LIVE, STEP, EPISODE, STAGE, WIDTH, HEIGHT, N_IND, GOAL, STEP_CAP, \
    ACT_OFFSET, OBS_OFFSET, N_OBS, MOVE, DOOR_OF, BUTTON_OF, DOORS, DOORS_STRIDE = range(20)
# Then the position of each action field and each observation field the lane writes
ACT_AT = 20
ACT_NAMES = ('seq', 'episode', 'step', 'action', 'watch_x', 'watch_y', 'watch_bit')
OBS_AT = ACT_AT + len(ACT_NAMES)
OBS_NAMES = ('seq', 'episode', 'step', 'stage', 'width', 'height', 'x', 'y', 'episode_start',
             'episode_end', 'reached_goal', 'bumped', 'watched', 'indicator_0')
(A_SEQ, A_EPISODE, A_STEP, A_ACTION, A_WX, A_WY, A_WB) = range(ACT_AT, OBS_AT)
(O_SEQ, O_EPISODE, O_STEP, O_STAGE, O_WIDTH, O_HEIGHT, O_X, O_Y, O_START, O_END, O_GOAL,
 O_BUMPED, O_WATCHED, O_BITS) = range(OBS_AT, OBS_AT + len(OBS_NAMES))
ACT_VALUES = OBS_AT + len(OBS_NAMES)  # the action's values, read from its bytes
HEAD = ACT_VALUES + len(ACTION_FIELDS)

DECLINED = -1


@numba.njit(cache=True, nogil=True, inline='always')
def _int32_at(buf, at):  # pragma: no cover - compiled
    """The little-endian int32 at ``buf[at:at + 4]`` (``buf`` is the message's bytes, read
    without numpy: np.frombuffer would cost the step a quarter of a microsecond)."""
    v = (np.int64(buf[at]) | (np.int64(buf[at + 1]) << 8) | (np.int64(buf[at + 2]) << 16)
         | (np.int64(buf[at + 3]) << 24))
    return v - (np.int64(1) << 32) if v >= (np.int64(1) << 31) else v


@numba.njit(cache=True, nogil=True)
def _world_step(buf, st, out):  # pragma: no cover - compiled; tested against GridWorld.step
    """One world step from an action's bytes, its observation written to ``out``: 0, or
    DECLINED (nothing changed). ``st`` holds the state and the map's tables (one array: each
    argument costs the call about 0.1 us); the observation's reward is written once, by
    ``WorldStepLane``, as no step the lane makes ends an episode."""
    at = st[ACT_OFFSET]
    d = st[ACT_VALUES:HEAD]
    for i in range(d.shape[0]):
        d[i] = _int32_at(buf, at + 4 * i)
    # What action_from_values accepts (the same rule), and the node's checks: the answer to
    # the last observation.
    if action_problem(d, st[WIDTH], st[HEIGHT], st[N_IND], 4) != OK:
        return DECLINED
    seq, episode, step, action = d[st[A_SEQ]], d[st[A_EPISODE]], d[st[A_STEP]], d[st[A_ACTION]]
    wx, wy, wb = d[st[A_WX]], d[st[A_WY]], d[st[A_WB]]
    watch = not (wx == -1 and wy == -1 and wb == -1)
    if seq != st[SEQ] or episode != st[EPISODE] or step != st[STEP]:
        return DECLINED
    cell = st[CELL]
    nxt, mask, bumped = world_move(st[st[MOVE]:st[DOOR_OF]], st[st[DOOR_OF]:st[BUTTON_OF]],
                                   st[st[BUTTON_OF]:st[DOORS]], cell, st[MASK], st[LIVE], action)
    step += 1
    if nxt == st[GOAL] or step >= st[STEP_CAP]:
        return DECLINED  # the episode ends: the Python path's
    watched = -1
    if watch:
        watched = (mask >> st[st[DOORS] + (wy * st[WIDTH] + wx) * st[DOORS_STRIDE] + wb]) & 1
    st[CELL], st[MASK], st[STEP] = nxt, mask, step
    st[SEQ] += 1
    # the observation's values, each where observation_fields puts it
    o = out[st[OBS_OFFSET]:st[OBS_OFFSET] + 8 * st[N_OBS]].view(np.float64)
    o[st[O_SEQ]], o[st[O_EPISODE]], o[st[O_STEP]], o[st[O_STAGE]] = (st[SEQ], episode, step,
                                                                     st[STAGE])
    o[st[O_WIDTH]], o[st[O_HEIGHT]] = st[WIDTH], st[HEIGHT]
    o[st[O_X]], o[st[O_Y]] = nxt % st[WIDTH], nxt // st[WIDTH]
    o[st[O_START]] = o[st[O_END]] = o[st[O_GOAL]] = 0.0
    o[st[O_BUMPED]] = 1.0 if bumped else 0.0
    o[st[O_WATCHED]] = watched
    doors = st[DOORS] + nxt * st[DOORS_STRIDE]
    for i in range(st[N_IND]):
        o[st[O_BITS] + i] = (mask >> st[doors + i]) & 1
    return 0


def warm_up() -> None:
    """Compile the lane (or load it from numba's cache) now, not on the first step."""
    msg = b'\xff' * 64  # seq -1: declined
    st = np.zeros(HEAD, dtype=np.int64)
    st[ACT_AT:OBS_AT] = range(len(ACT_NAMES))
    if _world_step(msg, st, np.zeros(64, dtype=np.uint8)) != DECLINED:
        raise RuntimeError('the compiled lane accepted an action with a negative seq')


class WorldStepLane:
    """The compiled lane of one simulator's world. ``arm`` after the Python path published an
    observation within an episode; then ``step(msg)`` returns the next observation's bytes, or
    None, after which the caller must ``take_back`` before its Python path reads the world."""

    def __init__(self, world: GridWorld, obs_wire: WireFormat) -> None:
        act = WireFormat(Int32MultiArray, ACTION_FIELDS)
        if sys.byteorder != 'little' or obs_wire.prefix[1] != 1 or act.prefix[1] != 1:
            raise RuntimeError('the compiled lane reads little-endian CDR on a little-endian '
                               'machine only')
        if obs_wire.msg_type is not Float64MultiArray or \
                len(obs_wire.prefix) + 8 * len(observation_fields(world.n_indicators)) \
                != obs_wire.size:
            raise RuntimeError("the observation layout is not this world's")
        gmap = world.map
        self.world = world
        self.matches = act.matches
        tables = [np.asarray(t, dtype=np.int64).ravel() for t in
                  (gmap.move, gmap.door_of, gmap.button_of, world.indicator_doors)]
        st = self.st = np.zeros(HEAD + sum(t.size for t in tables), dtype=np.int64)
        at = HEAD
        for slot, t in zip((MOVE, DOOR_OF, BUTTON_OF, DOORS), tables):
            st[slot] = at
            st[at:at + t.size] = t
            at += t.size
        st[DOORS_STRIDE] = world.n_indicators
        fields = observation_fields(world.n_indicators)
        st[ACT_AT:OBS_AT] = [ACTION_FIELDS.index(name) for name in ACT_NAMES]
        st[OBS_AT:ACT_VALUES] = [fields.index(name) if name in fields else len(fields)
                                 for name in OBS_NAMES]
        st[WIDTH], st[HEIGHT], st[N_IND] = gmap.width, gmap.height, world.n_indicators
        st[GOAL], st[STEP_CAP] = gmap.goal, world.cfg.step_cap
        st[ACT_OFFSET], st[OBS_OFFSET] = len(act.prefix), len(obs_wire.prefix)
        st[N_OBS] = len(observation_fields(world.n_indicators))
        values = [0.0] * int(st[N_OBS])
        values[fields.index('reward')] = world.cfg.step_reward  # every step the lane makes
        self.out_buf = bytearray(obs_wire.encode(values))
        self.out = np.frombuffer(self.out_buf, dtype=np.uint8)
        self.armed = False
        self._step = direct_call(_world_step)  # after warm_up(): its one signature

    def arm(self, seq: int, stage: int) -> None:
        """Take over the world's steps from observation ``seq`` of an episode under way."""
        h = self.world.hidden_state()
        if h.done:
            return
        st = self.st
        st[SEQ], st[STAGE] = seq, stage
        st[CELL], st[MASK], st[LIVE], st[STEP], st[EPISODE] = \
            h.cell, h.closed_mask, h.buttons_live, h.step, h.episode
        self.armed = True

    def step(self, msg: bytes) -> bytes | None:
        if type(msg) is not bytes or not self.matches(msg):
            return None
        if self._step(msg, self.st, self.out) < 0:
            return None
        return bytes(self.out_buf)

    def take_back(self) -> int:
        """Hand the world its hidden state back; returns the last observation's seq."""
        h, st = self.world.hidden_state(), self.st
        h.cell, h.closed_mask, h.step = int(st[CELL]), int(st[MASK]), int(st[STEP])
        self.armed = False
        return int(st[SEQ])
