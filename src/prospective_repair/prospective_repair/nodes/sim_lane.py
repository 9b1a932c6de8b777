"""The simulator node's compiled lane: a world step answered in one numba call.

Most actions ask for the same thing: check the action, move the robot, publish the percepts of
its new cell. In Python (``common.ActionReader``, ``GridWorld.step``, the observation's
encoding) that costs the simulator about as much CPU per step as the bare transport does, so
for those steps one compiled call goes from the action's bytes to the observation's bytes,
with every check that ``ActionReader`` and ``GridworldSim`` make and exactly the dynamics of
``GridWorld.step`` (tested against it).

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

from .common import ACTION_FIELDS, observation_fields, WireFormat
from ..core.world import GridWorld

# Slots of the int64 state array
SEQ, CELL, MASK, LIVE, STEP, EPISODE, STAGE, WIDTH, HEIGHT, N_IND, GOAL, STEP_CAP, \
    ACT_OFFSET, OBS_OFFSET, N_OBS = range(15)
HEAD = 16

DECLINED = -1


@numba.njit(cache=True, nogil=True)
def _world_step(buf, st, move, door_of, button_of, cell_doors, fl, out):  # pragma: no cover
    """One world step from an action's bytes, its observation written to ``out``: 0, or
    DECLINED (nothing changed)."""
    a = buf[st[ACT_OFFSET]:st[ACT_OFFSET] + 28].view(np.int32)
    seq, episode, step, action = np.int64(a[0]), np.int64(a[1]), np.int64(a[2]), a[3]
    wx, wy, wb = a[4], a[5], a[6]
    # What action_from_values accepts, and the node's checks: the answer to the last observation.
    if seq < 0 or episode < 0 or step < 0 or not 0 <= action < 4:
        return DECLINED
    watch = not (wx == -1 and wy == -1 and wb == -1)
    if watch and not (0 <= wx < st[WIDTH] and 0 <= wy < st[HEIGHT] and 0 <= wb < st[N_IND]):
        return DECLINED
    if seq != st[SEQ] or episode != st[EPISODE] or step != st[STEP]:
        return DECLINED
    # GridWorld.step
    cell, mask = st[CELL], st[MASK]
    nxt = np.int64(move[cell, action])
    door = door_of[nxt]
    if door >= 0 and (mask >> door) & 1:
        nxt = cell
    bumped = nxt == cell
    if not bumped and st[LIVE] and button_of[nxt] >= 0:
        mask ^= np.int64(1) << button_of[nxt]
    step += 1
    if nxt == st[GOAL] or step >= st[STEP_CAP]:
        return DECLINED  # the episode ends: the Python path's
    watched = -1
    if watch:
        watched = (mask >> cell_doors[wy * st[WIDTH] + wx, wb]) & 1
    st[CELL], st[MASK], st[STEP] = nxt, mask, step
    st[SEQ] += 1
    # the observation's values, in observation_fields order
    o = out[st[OBS_OFFSET]:st[OBS_OFFSET] + 8 * st[N_OBS]].view(np.float64)
    o[0], o[1], o[2], o[3] = st[SEQ], episode, step, st[STAGE]
    o[4], o[5], o[6], o[7] = st[WIDTH], st[HEIGHT], nxt % st[WIDTH], nxt // st[WIDTH]
    o[8] = fl[0]
    o[9] = o[10] = o[11] = 0.0
    o[12] = 1.0 if bumped else 0.0
    o[13] = watched
    for i in range(st[N_IND]):
        o[14 + i] = (mask >> cell_doors[nxt, i]) & 1
    return 0


def warm_up() -> None:
    """Compile the lane (or load it from numba's cache) now, not on the first step."""
    i64 = np.zeros((1, 4), dtype=np.int64)
    buf = np.zeros(64, dtype=np.uint8)  # seq -1 > the lane's: declined
    buf[:4] = 255
    st = np.zeros(HEAD, dtype=np.int64)
    if _world_step(buf, st, i64, i64[0], i64[0], i64, np.zeros(1), buf) != DECLINED:
        raise RuntimeError('the compiled lane accepted an action with a negative seq')


class WorldStepLane:
    """The compiled lane of one simulator's world. ``arm`` after the Python path published an
    observation within an episode; then ``step(msg)`` returns the next observation's bytes, or
    None, after which the caller must ``take_back`` before its Python path reads the world."""

    def __init__(self, world: GridWorld, obs_wire: WireFormat):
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
        self.move = np.ascontiguousarray(gmap.move, dtype=np.int64)
        self.door_of = np.ascontiguousarray(gmap.door_of, dtype=np.int64)
        self.button_of = np.ascontiguousarray(gmap.button_of, dtype=np.int64)
        self.cell_doors = np.ascontiguousarray(world.indicator_doors, dtype=np.int64)
        if self.cell_doors.shape[1] == 0:
            self.cell_doors = np.zeros((gmap.n_cells, 1), dtype=np.int64)
        self.fl = np.array([world.cfg.step_reward])
        st = self.st = np.zeros(HEAD, dtype=np.int64)
        st[WIDTH], st[HEIGHT], st[N_IND] = gmap.width, gmap.height, world.n_indicators
        st[GOAL], st[STEP_CAP] = gmap.goal, world.cfg.step_cap
        st[ACT_OFFSET], st[OBS_OFFSET] = len(act.prefix), len(obs_wire.prefix)
        st[N_OBS] = len(observation_fields(world.n_indicators))
        self.out_buf = bytearray(obs_wire.encode((0,) * int(st[N_OBS])))
        self.out = np.frombuffer(self.out_buf, dtype=np.uint8)
        self.armed = False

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
        if not self.matches(msg):
            return None
        if _world_step(np.frombuffer(msg, dtype=np.uint8), self.st, self.move, self.door_of,
                       self.button_of, self.cell_doors, self.fl, self.out) < 0:
            return None
        return bytes(self.out_buf)

    def take_back(self) -> int:
        """Hand the world its hidden state back; returns the last observation's seq."""
        h, st = self.world.hidden_state(), self.st
        h.cell, h.closed_mask, h.step = int(st[CELL]), int(st[MASK]), int(st[STEP])
        self.armed = False
        return int(st[SEQ])
