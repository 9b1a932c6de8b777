"""The learner node's compiled lane: pi's plain steps answered in one numba call.

While the learner acquires pi (the first context) almost every observation asks for the same
small thing: back up pi, note a first visit, draw the epsilon-greedy action. In Python, with the
decoding and the node's checks, that is about 10 us of the learner's ~45 us CPU per lock-step
round trip here, and more in cache misses; the round trip itself is only ~55 us. So for those
steps one compiled call reads the observation's bytes, makes every check that
``wire.ObservationReader`` and ``LearnerNode`` make, does exactly what
``ProspectiveLearner.step`` would (the same float arithmetic as ``core.qlearning``, the same
random numbers in the same order) and writes the action message.

Whatever it is not sure of, it declines before changing anything, and the node's Python path
takes over after ``take_back`` (an episode's start or end, a gap, a repeat, a message it does
not accept, a NaN where the greedy choice reads, any other mode). Results are bit for bit those
of the Python path (tested).

Random numbers: compiled code cannot draw from the learner's ``numpy`` Generator cheaply, so
the lane draws blocks ahead (``Generator.random(n)`` gives the same numbers as ``n`` calls of
``random()``) and, when it hands back, puts the generator where single draws would have left it
(its state at the block's start, advanced by the numbers used: for PCG64 and PCG64DXSM,
advance(n) is n draws; with another bit generator the lane stays off). Anything else that
draws from the generator (a new Q table, the tree, a checkpoint of its state) sees the same
stream.

Like the node, this sees percepts only: the observation's bytes and pi.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numba
import numpy as np
from numpy.random import PCG64, PCG64DXSM

from std_msgs.msg import Float64MultiArray, Int32MultiArray

# (numba freezes _MAX_INT and _N_OBS into the cached kernel, and its cache watches this file
# only: after changing those constants in messages.py, touch this file.)
from .messages import _MAX_INT, _N_OBS, ACTION_FIELDS, observation_fields
from .wire import direct_call, WireFormat
from ..core.repair import ProspectiveLearner

# Slots of the lane's int64 state array
LAST_SEQ, EXP_EPISODE, EXP_STEP, S, A, WIDTH, HEIGHT, LEARN, POS, N_NEW, N_VALUES, \
    OFFSET = range(12)
VALUES = 16  # the observation's values, as their bits (23 slots)
HEAD = 40  # then first_step[n_cells], first_bits[n_cells], visit order[n_cells]
# Slots of the float64 array; the drawn-ahead random numbers follow
ALPHA, GAMMA, EPSILON, ROW = 0, 1, 2, 3  # ROW..ROW+3: pi's row of the new cell, after the backup
DRAWS = 8
BLOCK = 4096  # random numbers drawn ahead at a time

DECLINED, EMPTY = -1, -3


@numba.njit(cache=True, nogil=True)
def _plain_step(buf, pi, st, fl, out):  # pragma: no cover - compiled; tested through the node
    """One plain step from an observation's bytes: the action (0..3) written to ``out``, or
    DECLINED / EMPTY, with nothing changed. A NaN in the row the greedy choice reads is
    declined too: the Python path then makes the same step and raises."""
    n = st[N_VALUES]
    off = st[OFFSET]
    # The little-endian doubles of buf (the message's bytes, read without numpy: np.frombuffer
    # would cost the step a quarter of a microsecond), through their bits in st.
    for i in range(n):
        at = off + 8 * i
        bits = np.int64(0)
        for j in range(8):
            bits |= np.int64(buf[at + j]) << (8 * j)
        st[VALUES + i] = bits
    v = st[VALUES:VALUES + n].view(np.float64)
    # What observation_from_values' fast path accepts: integral values (but the reward), in
    # range, flags and bits 0 or 1.
    for i in range(n):
        if i != 8:
            x = v[i]
            if not (math.isfinite(x) and x == math.floor(x)):
                return DECLINED
    reward = v[8]
    if not -1e300 < reward < 1e300:
        return DECLINED
    for i in range(6):  # seq, episode, step, stage, width, height
        if v[i] < 0 or v[i] > _MAX_INT:
            return DECLINED
    if not (0 <= v[6] < v[4] and 0 <= v[7] < v[5] and -1 <= v[13] <= 1):
        return DECLINED
    for i in range(9, n):
        if i != 13 and v[i] != 0 and v[i] != 1:
            return DECLINED
    # The node's checks: the next observation of the episode under way, not its end, this world.
    seq, episode, step = np.int64(v[0]), np.int64(v[1]), np.int64(v[2])
    if (seq != st[LAST_SEQ] + 1 or episode != st[EXP_EPISODE] or step != st[EXP_STEP]
            or v[9] != 0 or v[10] != 0 or v[11] != 0
            or np.int64(v[4]) != st[WIDTH] or np.int64(v[5]) != st[HEIGHT]):
        return DECLINED
    pos = st[POS]
    if pos + 2 > fl.size - DRAWS:
        return EMPTY
    # ProspectiveLearner.step for pi alone: the backup (q_update, non-terminal), the first visit
    # (_record), the epsilon-greedy choice (epsilon_greedy). Decided first, written after.
    cell = np.int64(v[7]) * st[WIDTH] + np.int64(v[6])
    s, a = st[S], st[A]
    backup = 0.0
    if st[LEARN]:
        best = pi[cell, 0]
        for j in range(1, 4):  # max() of the row's values: the first largest
            if pi[cell, j] > best:
                best = pi[cell, j]
        old = pi[s, a]
        backup = old + fl[ALPHA] * ((reward + fl[GAMMA] * best) - old)
    for j in range(4):
        fl[ROW + j] = backup if st[LEARN] and s == cell and j == a else pi[cell, j]
    u = fl[DRAWS + pos]
    pos += 1
    if u < fl[EPSILON]:
        action = np.int64(fl[DRAWS + pos] * 4)
        pos += 1
    else:
        best = fl[ROW]
        for j in range(1, 4):
            if fl[ROW + j] > best:
                best = fl[ROW + j]
        if best != best:
            return DECLINED
        ties = 0
        action = -1
        for j in range(4):
            if fl[ROW + j] == best:
                ties += 1
                if action < 0:
                    action = j
        if ties > 1:
            pick = np.int64(fl[DRAWS + pos] * ties)
            pos += 1
            for j in range(4):
                if fl[ROW + j] == best:
                    if pick == 0:
                        action = j
                        break
                    pick -= 1
    if st[LEARN]:
        pi[s, a] = backup
    n_cells = st[WIDTH] * st[HEIGHT]
    if st[HEAD + cell] < 0:
        bits = 0
        for i in range(14, n):
            bits |= np.int64(v[i]) << (i - 14)
        st[HEAD + cell] = step
        st[HEAD + n_cells + cell] = bits
        st[HEAD + 2 * n_cells + st[N_NEW]] = cell
        st[N_NEW] += 1
    st[POS] = pos
    st[S], st[A] = cell, action
    st[LAST_SEQ], st[EXP_EPISODE], st[EXP_STEP] = seq, episode, step + 1
    out[0], out[1], out[2], out[3] = seq, episode, step, action
    out[4] = out[5] = out[6] = -1
    return action


@dataclass(frozen=True)
class LaneState:
    """What the node takes back from the lane: the last observation it answered (its seq, the
    (episode, step) expected next), that answer, how many steps it made, the cells it saw."""

    last_seq: int
    expect: tuple[int, int]
    action_bytes: bytes
    steps: int
    visited: list[int]


def warm_up() -> None:
    """Compile the lane (or load it from numba's cache) now, not on the first step; the world's
    size does not change the compiled code."""
    lane = PlainStepLane(1, 1, 0)
    probe = WireFormat(Float64MultiArray, observation_fields(0)).encode(
        (0,) * _N_OBS)  # width 0: declined
    if _plain_step(probe, np.zeros((1, 4)), lane.st, lane.fl, lane.out) != DECLINED:
        raise RuntimeError('the compiled lane accepted an observation of a 0 x 0 world')


class PlainStepLane:
    """The compiled lane of one learner (its world's size and indicator count).

    ``arm`` after an answer of the Python path when ``learner.plain_steps()`` allows it; then
    ``step(msg)`` returns the action message to publish, or None, after which the caller must
    ``take_back`` before its Python path looks at the message."""

    def __init__(self, width: int, height: int, n_indicators: int, block: int | None = None):
        obs = WireFormat(Float64MultiArray, observation_fields(n_indicators))
        act = WireFormat(Int32MultiArray, ACTION_FIELDS)
        if sys.byteorder != 'little' or obs.prefix[1] != 1 or act.prefix[1] != 1:
            raise RuntimeError('the compiled lane reads little-endian CDR on a little-endian '
                               'machine only')
        self.matches = obs.matches  # the observation layout of this indicator count
        self.n_cells = width * height
        self.st = np.full(HEAD + 3 * self.n_cells, -1, dtype=np.int64)
        self.st[WIDTH], self.st[HEIGHT] = width, height
        self.st[N_VALUES], self.st[OFFSET] = _N_OBS + n_indicators, len(obs.prefix)
        block = BLOCK if block is None else block
        if block < 2:
            raise ValueError(f'block {block}: a step may draw 2 random numbers')
        self.block = block
        self.fl = np.zeros(DRAWS + block)
        self.out_buf = bytearray(act.encode((0,) * len(ACTION_FIELDS)))
        self.out = np.frombuffer(self.out_buf, dtype=np.int32, count=len(ACTION_FIELDS),
                                 offset=len(act.prefix))
        self.armed = False
        self.learner: ProspectiveLearner | None = None
        self.pi: np.ndarray | None = None
        self.steps = 0
        self._rng_state: dict | None = None  # the generator's state at the block's start
        self._step = direct_call(_plain_step)  # after warm_up(): its one signature

    def arm(self, learner: ProspectiveLearner, last_seq: int, expect: tuple[int, int]) -> bool:
        """Take over the plain steps from here, if ``learner.plain_steps()`` allows; True if so."""
        plain = learner.plain_steps()
        pi = learner.pi
        if (plain is None or pi.dtype != np.float64 or pi.shape != (self.n_cells, 4)
                or not pi.flags.c_contiguous or not pi.flags.writeable
                or type(learner.rng.bit_generator) not in (PCG64, PCG64DXSM)):
            return False
        st, n = self.st, self.n_cells
        st[LAST_SEQ], (st[EXP_EPISODE], st[EXP_STEP]) = last_seq, expect
        st[S], st[A], st[LEARN] = plain.s, plain.a, plain.learn
        st[N_NEW] = 0
        first = st[HEAD:HEAD + n]
        first.fill(-1)
        if plain.first_step:
            cells = np.fromiter(plain.first_step.keys(), dtype=np.int64)
            first[cells] = np.fromiter(plain.first_step.values(), dtype=np.int64)
        qc = learner.qc
        self.fl[ALPHA], self.fl[GAMMA], self.fl[EPSILON] = qc.alpha, qc.gamma, plain.epsilon
        self.learner, self.pi = learner, learner.pi
        self._draw_block()
        self.steps = 0
        self.armed = True
        return True

    def step(self, msg: bytes) -> bytes | None:
        if type(msg) is not bytes or not self.matches(msg):
            return None
        code = self._step(msg, self.pi, self.st, self.fl, self.out)
        if code == EMPTY:
            self._sync_rng()
            self._draw_block()
            code = self._step(msg, self.pi, self.st, self.fl, self.out)
        if code >= 0:
            self.steps += 1
            return bytes(self.out_buf)
        return None

    def take_back(self) -> LaneState:
        """Hand the learner its state back (pi's last step, first visits, the generator where
        single draws would have left it) and return the node's; the lane is then disarmed."""
        st, n = self.st, self.n_cells
        self._sync_rng()
        order = st[HEAD + 2 * n:HEAD + 2 * n + st[N_NEW]].tolist()
        first, bits = st[HEAD:HEAD + n], st[HEAD + n:HEAD + 2 * n]
        visits = [(c, int(first[c]), int(bits[c])) for c in order]
        self.learner.plain_steps_done(int(st[S]), int(st[A]), visits)
        self.armed = False
        self.learner = self.pi = None
        return LaneState(int(st[LAST_SEQ]), (int(st[EXP_EPISODE]), int(st[EXP_STEP])),
                         bytes(self.out_buf), self.steps, order)

    def _draw_block(self) -> None:
        bg = self.learner.rng.bit_generator
        self._rng_state = bg.state
        self.fl[DRAWS:] = self.learner.rng.random(self.block)
        self.st[POS] = 0

    def _sync_rng(self) -> None:
        """Put the generator where ``POS`` single draws from the block's start leave it."""
        if self._rng_state is None:
            return
        bg = self.learner.rng.bit_generator
        start = self._rng_state
        bg.state = start
        bg.advance(int(self.st[POS]))
        # advance() forgets a buffered 32-bit half; single double draws would have kept it.
        if 'has_uint32' in start:
            now = bg.state
            now['has_uint32'], now['uinteger'] = start['has_uint32'], start['uinteger']
            bg.state = now
        self._rng_state = None
