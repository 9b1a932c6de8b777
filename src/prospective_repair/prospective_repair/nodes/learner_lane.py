"""The learner node's compiled lane: the hybrid policy's plain steps answered in one numba call.

Almost every observation asks the learner for a plain step (``core.executor.plain_step``): the
acting policy, pi or a compensatory pi_g on its way to its button, backs up, notes first
visits, arms or disarms contingencies and chooses. In Python, with the decoding and the node's
checks, that costs the learner more CPU than the lock-step round trip itself. So one compiled
call reads the observation's bytes, makes every check that ``wire.ObservationReader`` and the
learner session make, runs the schema executor's ``plain_step`` (the same function the batch
runner runs, on the learner's own ``PlainRun`` arrays and random block) and writes the action
message. Where each value sits in the messages comes from their layouts (``observation_fields``,
``ACTION_FIELDS``), handed to the compiled code in its state array.

Whatever it is not sure of, it declines before changing anything, and the node's Python path
takes over after ``take_back``: an episode's start or end, a gap, a repeat, a message it does
not accept, and every step ``plain_step`` declines (a restore, a firing that is more than a
push, a budget overrun, a NaN where the greedy choice reads, ...). A contingency that takes
over in a step keeps its percept in view in the answers from then on. Results are bit for bit
those of the Python path (tested).

Like the node, this sees percepts only: the observation's bytes and the learner's own state.
"""

from __future__ import annotations

from collections.abc import Callable
import sys
from dataclasses import dataclass

import numba
import numpy as np
from numba.typed import List
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from .messages import ACTION_FIELDS, OK, observation_fields, observation_problem
from .wire import direct_call, WireFormat
from ..core.draws import DrawBlock, STEP_DRAWS
from ..core.executor import DECLINED, plain_step
from ..core.repair import (C_AFTER, C_RESTORE, EVENTS, I_N, I_NE, I_WANTS, I_WATCH, N_FSLOTS,
                           N_SLOTS, PlainRun, ProspectiveLearner, watch_code)
from ..core.world import Watch

# Slots of the lane's int64 state array
LAST_SEQ, EXP_EPISODE, EXP_STEP, WIDTH, HEIGHT, N_VALUES, OFFSET, WATCH_X, WATCH_Y, \
    WATCH_BIT = range(10)
# then where each observation field sits (observation_fields), and each action field
OBS_AT = 10
OBS_NAMES = ('seq', 'episode', 'step', 'stage', 'width', 'height', 'x', 'y', 'reward',
             'episode_start', 'episode_end', 'reached_goal', 'bumped', 'watched', 'indicator_0')
(O_SEQ, O_EPISODE, O_STEP, O_STAGE, O_WIDTH, O_HEIGHT, O_X, O_Y, O_REWARD, O_START, O_END,
 O_GOAL, O_BUMPED, O_WATCHED, O_BITS) = range(OBS_AT, OBS_AT + len(OBS_NAMES))
ACT_AT = OBS_AT + len(OBS_NAMES)
ACT_NAMES = ('seq', 'episode', 'step', 'action', 'watch_x', 'watch_y', 'watch_bit')
(A_SEQ, A_EPISODE, A_STEP, A_ACTION, A_WX, A_WY, A_WB) = range(ACT_AT, ACT_AT + len(ACT_NAMES))
VALUES = ACT_AT + len(ACT_NAMES)  # the observation's values, as their bits
MAX_VALUES = 32
HEAD = VALUES + MAX_VALUES

EMPTY = -3  # the random block has no room for a choice


@numba.njit(cache=True, nogil=True)
def _lane_step(buf, st, out, qs, paths, tried, features, reject, armed, fires, zones, child_i,
               child_f, seen, start, ist, fst, cells, prev, rewards, visits, draws, pos, knows,
               sav_i, sav_f, events):  # pragma: no cover - compiled; tested through the node
    """One plain step from an observation's bytes: the action (0..3) written to ``out``, or
    DECLINED / EMPTY, with nothing changed. A contingency that took over in the step keeps
    its percept in view from this answer on."""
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
    if observation_problem(v)[0] != OK:  # what the Python reader refuses
        return DECLINED
    reward = v[st[O_REWARD]]
    x, y, watched = v[st[O_X]], v[st[O_Y]], v[st[O_WATCHED]]
    bits = 0
    for i in range(n - st[O_BITS]):
        bits |= np.int64(v[st[O_BITS] + i]) << i
    # The session's checks: the next observation of the episode under way, not its end, this
    # world.
    seq, episode, step = np.int64(v[st[O_SEQ]]), np.int64(v[st[O_EPISODE]]), \
        np.int64(v[st[O_STEP]])
    if (seq != st[LAST_SEQ] + 1 or episode != st[EXP_EPISODE] or step != st[EXP_STEP]
            or v[st[O_START]] != 0 or v[st[O_END]] != 0 or v[st[O_GOAL]] != 0
            or np.int64(v[st[O_WIDTH]]) != st[WIDTH]
            or np.int64(v[st[O_HEIGHT]]) != st[HEIGHT]):
        return DECLINED
    if pos[0] + 2 > draws.shape[0]:
        return EMPTY
    cell = np.int64(y) * st[WIDTH] + np.int64(x)
    kept = ist[I_WATCH]
    # (an episode's end is declined above: the node's session reports it)
    action = plain_step(cell, bits, reward, np.int64(watched), step, False, False, qs, paths,
                        tried, features, reject, armed, fires, zones, seen, start, ist, fst,
                        cells, prev, rewards, visits, (draws, pos), child_i, child_f, knows,
                        sav_i, sav_f, events)
    if action < 0:
        return DECLINED
    if ist[I_WATCH] != kept:  # a contingency took over (or handed back): what is in view now
        watch = ist[I_WATCH]
        if watch < 0:
            st[WATCH_X] = st[WATCH_Y] = st[WATCH_BIT] = -1
        else:
            st[WATCH_X], st[WATCH_Y] = (watch // 16) % st[WIDTH], (watch // 16) // st[WIDTH]
            st[WATCH_BIT] = watch % 16
    st[LAST_SEQ], st[EXP_EPISODE], st[EXP_STEP] = seq, episode, step + 1
    out[st[A_SEQ]], out[st[A_EPISODE]], out[st[A_STEP]], out[st[A_ACTION]] = (seq, episode, step,
                                                                             action)
    out[st[A_WX]], out[st[A_WY]], out[st[A_WB]] = st[WATCH_X], st[WATCH_Y], st[WATCH_BIT]
    return action


@dataclass(frozen=True)
class LaneState:
    """What the node takes back from the lane: the last observation it answered (its seq, the
    (episode, step) expected next), that answer, how many steps it made, the cells it was in."""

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
        (0,) * len(observation_fields(0)))  # width 0: declined
    run = _warm_run()
    if lane._call(lane._step, probe, run) != DECLINED:
        raise RuntimeError('the compiled lane accepted an observation of a 0 x 0 world')


def _warm_run() -> PlainRun:
    i64 = np.zeros(1, dtype=np.int64)
    i64_2 = np.zeros((1, 1), dtype=np.int64)
    q = np.zeros((1, 4))
    return PlainRun(q=q, qs=List([q]), paths=np.zeros((1, 1), dtype=np.uint8),
                    tried=i64.copy(), features=i64_2, reject=i64, armed=i64.copy(),
                    fires=i64_2.copy(), zones=np.zeros((1, 1), dtype=np.uint8),
                    child_i=np.zeros((0, C_RESTORE + 1), dtype=np.int64),
                    child_f=np.zeros((0, C_AFTER + 1)),
                    seen=i64_2.copy(), start=i64.copy(), ist=np.zeros(N_SLOTS, dtype=np.int64),
                    fst=np.zeros(N_FSLOTS), cells=i64.copy(), prev=i64_2.copy(),
                    rewards=np.zeros(1),
                    visits=i64_2.copy(), draws=DrawBlock(np.random.default_rng(0), STEP_DRAWS),
                    knows=np.zeros(1, dtype=np.uint8), sav_i=np.zeros(N_SLOTS, dtype=np.int64),
                    sav_f=np.zeros(N_FSLOTS), events=np.zeros((EVENTS, 5), dtype=np.int64),
                    contingencies=[])


class PlainStepLane:
    """The compiled lane of one learner (its world's size and indicator count).

    ``arm`` after an answer of the Python path; it takes over when ``learner.plain_run()``
    allows. Then ``step(msg)`` returns the action message to publish, or None, after which the
    caller must ``take_back`` before its Python path looks at the message."""

    def __init__(self, width: int, height: int, n_indicators: int) -> None:
        fields = observation_fields(n_indicators)
        obs = WireFormat(Float64MultiArray, fields)
        act = WireFormat(Int32MultiArray, ACTION_FIELDS)
        if sys.byteorder != 'little' or obs.prefix[1] != 1 or act.prefix[1] != 1:
            raise RuntimeError('the compiled lane reads little-endian CDR on a little-endian '
                               'machine only')
        if len(fields) > MAX_VALUES:
            raise ValueError(f'{len(fields)} observation values; the lane reads {MAX_VALUES}')
        self.matches = obs.matches  # the observation layout of this indicator count
        self.n_cells = width * height
        self.st = np.full(HEAD, -1, dtype=np.int64)
        st = self.st
        st[WIDTH], st[HEIGHT] = width, height
        st[N_VALUES], st[OFFSET] = len(fields), len(obs.prefix)
        st[OBS_AT:ACT_AT] = [fields.index(name) if name in fields else len(fields)
                             for name in OBS_NAMES]
        st[ACT_AT:VALUES] = [ACTION_FIELDS.index(name) for name in ACT_NAMES]
        self.out_buf = bytearray(act.encode((0,) * len(ACTION_FIELDS)))
        self.out = np.frombuffer(self.out_buf, dtype=np.int32, count=len(ACTION_FIELDS),
                                 offset=len(act.prefix))
        self.armed = False
        self.learner: ProspectiveLearner | None = None
        self.run: PlainRun | None = None
        self.steps = 0
        self.takeovers = 0  # runs in which a contingency took over
        self._step = direct_call(_lane_step)  # after warm_up(): its one signature

    def arm(self, learner: ProspectiveLearner, last_seq: int, expect: tuple[int, int],
            watch: Watch | None = None) -> bool:
        """Take over the plain steps from here, if ``learner.plain_run()`` allows; True if so.
        ``watch`` is the indicator the last answer keeps in view (it stays while steps are
        plain)."""
        run = learner.plain_run()
        if run is None:
            return False
        q = run.q
        if (q.dtype != np.float64 or q.shape != (self.n_cells, 4) or not q.flags.c_contiguous
                or not q.flags.writeable):
            learner.plain_run_done(run)  # nothing was done: hand it straight back
            return False
        st = self.st
        st[LAST_SEQ], (st[EXP_EPISODE], st[EXP_STEP]) = last_seq, expect
        st[WATCH_X], st[WATCH_Y], st[WATCH_BIT] = (-1, -1, -1) if watch is None else \
            (watch.x, watch.y, watch.bit)
        run.ist[I_WATCH] = watch_code(watch, int(st[WIDTH]))
        self.learner, self.run = learner, run
        self.steps = 0
        self.armed = True
        return True

    def _call(self, fn: Callable[..., int], msg: bytes, run: PlainRun) -> int:
        draws, pos = run.source
        return fn(msg, self.st, self.out, run.qs, run.paths, run.tried, run.features,
                  run.reject, run.armed, run.fires, run.zones, run.child_i, run.child_f, run.seen,
                  run.start, run.ist, run.fst, run.cells, run.prev, run.rewards, run.visits, draws,
                  pos, run.knows, run.sav_i, run.sav_f, run.events)

    def step(self, msg: bytes) -> bytes | None:
        if type(msg) is not bytes or not self.matches(msg):
            return None
        run = self.run
        code = self._call(self._step, msg, run)
        if code == EMPTY:
            run.draws.ready(STEP_DRAWS)
            code = self._call(self._step, msg, run)
        if code == DECLINED and run.ist[I_WANTS] >= 0:
            j = int(run.ist[I_WANTS])  # a contingency may take over: if the learner lets it
            run.ist[I_WANTS] = -1
            if self.learner.plain_take_over(run, j):
                code = self._call(self._step, msg, run)
        if code >= 0:
            self.steps += 1
            return bytes(self.out_buf)
        return None

    def take_back(self) -> LaneState:
        """Hand the learner its state back (``plain_run_done``) and return the node's; the lane
        is then disarmed."""
        run, st = self.run, self.st
        visited = run.cells[:int(run.ist[I_N])].tolist()  # the cells it stepped into
        self.takeovers += int(run.ist[I_NE] > 0)
        self.learner.plain_run_done(run)
        self.armed = False
        self.learner = self.run = None
        return LaneState(int(st[LAST_SEQ]), (int(st[EXP_EPISODE]), int(st[EXP_STEP])),
                         bytes(self.out_buf), self.steps, visited)
