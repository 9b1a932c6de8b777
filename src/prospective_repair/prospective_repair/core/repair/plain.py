"""The plain steps of pi', for compiled callers: the state the compiled executor
(``core/executor.py``) and the learner node's lane need to make the hybrid policy's plain steps
themselves, and taking back what they did. A plain step is one in which the acting policy backs
up, notes first visits, arms contingencies and chooses, and nothing else happens; the Python
step (``learner.ProspectiveLearner.step``) is the reference they equal.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from itertools import islice
import math
from typing import TYPE_CHECKING

import numpy as np
from numba.typed import List

from ..draws import DrawBlock
from ..rules import BUTTON_CELL
from ..world import Watch
from .hybrid import _Frame

if TYPE_CHECKING:
    from .hybrid import _EpisodeState
    from .schema import Contingency, Policy


@dataclass(eq=False)
class PlainRun:
    """``ProspectiveLearner.plain_run``: the state the compiled executor (``executor.py``) needs
    to make the hybrid policy's plain steps, as arrays it updates in place, and what it logs
    for ``plain_run_done``. A plain step is one in which the acting policy (pi, or a pi_g on
    its way to restore its percept) backs up, notes first visits, arms contingencies and
    chooses, and nothing else happens: no budget overrun, no change of exploration. A firing
    is made too when nothing else happens in it (``ProspectiveLearner._takes_over_plainly``):
    the contingency goes on top and its pi_g acts from there, and hands back where it restores
    its percept and its parent knows its way (learning: at its button's cell, and no takeover
    follows in the run). pi's last step of an episode is made too (``executor._ends``). The
    executor declines any other step, changing nothing."""

    q: np.ndarray  # the acting policy's Q table (``qs[ist[I_Q]]``)
    qs: object  # numba typed List: pi's Q table, then each live contingency's, by row
    paths: np.ndarray  # uint8[row, cell]: row 0 the acting policy's path, row 1 + j that of
    # contingency j of row 0 of ``fires``: 1 on its path, where it learns raise-only (P10); 2
    # added where its step ends the activation (a pi_g's ``rejoin`` cells); BUTTON_CELL (4)
    # added at the other contingencies' buttons, where R' charges a pi_g's step (``_buttons``)
    tried: np.ndarray  # int64[cell]: the moves chosen there in a segment, by reading (``looped``)
    features: np.ndarray  # int64[contingency, cell]: the indicator bit that arms it there, or -1
    reject: np.ndarray  # int64[contingency]: the reading it rejects
    armed: np.ndarray  # int64[contingency]: cell * 16 + bit of its arming watch, or -1
    fires: np.ndarray  # int64[row, 1 + k]: how many contingencies may take over from the
    # acting policy (row 0; _fireable), then they, in order; row 1 + j: from contingency j
    zones: np.ndarray  # uint8[contingency, cell]: the live contingencies' zones
    child_i: np.ndarray  # int64[j, C_*]: contingency j of row 0, were it to take over
    child_f: np.ndarray  # float64[j, C_*]
    seen: np.ndarray  # int64[frame, cell]: the running activations' first visits (-1: none),
    # and a spare last row
    start: np.ndarray  # int64[frame]: the episode step at which each took control (and spare)
    ist: np.ndarray  # int64 slots (I_*)
    fst: np.ndarray  # float64 slots (F_*)
    cells: np.ndarray  # log: the cell of each plain step made
    prev: np.ndarray  # log: int64[step, 2], the (state, action) it backed up
    rewards: np.ndarray  # log: the reward of each step
    visits: np.ndarray  # log: int64[visit, 4], (frame, cell, step, bits) of first visits
    draws: DrawBlock  # the learner's random numbers, drawn ahead
    knows: np.ndarray  # uint8[cell]: where the acting policy knows its way (for hand-backs)
    sav_i: np.ndarray  # the acting policy's slots while a contingency that took over acts
    sav_f: np.ndarray
    events: np.ndarray  # log: int64[event, 5], (EV_*, logged step, j, watch, episode step) of
    # takeovers and hand-backs
    contingencies: list  # the Contingency of each row of ``features``
    fire: list = field(default_factory=list)  # the Contingency of each entry of row 0

    @property
    def source(self) -> tuple[np.ndarray, np.ndarray]:
        """What compiled code reads the random numbers from, ``(draws, pos)``."""
        return self.draws.source


# PlainRun.ist slots
(I_S, I_A, I_OWN, I_SEG, I_ACTING_G, I_TOP_REJECT, I_LEARN, I_CHECK_BUDGET, I_LIMITED,
 I_MON_REJECT, I_HELD_REJECT, I_HELD_REJECTING, I_REPAIR, I_ARMED_REPAIR, I_N, I_NV,
 I_AVOID, I_EPOCH,
 I_ROW,  # the acting policy's row of ``paths`` and ``fires`` (0, or 1 + j once j took over)
 I_Q,  # its Q table in ``qs``
 I_DEPTH,  # the running activations (rows of ``seen`` and ``start`` in use)
 I_PUSH_OK,  # 1: a contingency may take over in the run (``executor.plain_step``)
 I_PUSH_J,  # the one acting now, if one took over in the run (its index in row 0 of ``fires``)
 I_WATCH,  # the indicator kept in view (cell * 16 + bit, or -1): set by the caller, and
 # where the contingency that took over was armed
 I_WANTS,  # a step was declined because contingency j of row 0 may take over, and whether
 # it may do so in the run is not yet known (``plain_take_over``), or -1
 I_RECORD,  # 1: learning (first visits are noted: nothing reads them otherwise)
 I_NE,  # events logged (``events``)
 I_ENDED,  # 1: the run's last step ended the episode (``executor.plain_step``'s ``ends``)
 ) = range(28)
N_SLOTS = 28
# PlainRun.events rows: (kind, logged step, j, watch, episode step); an EV_RETURN's watch
# column holds instead the number of first visits logged before it (``visits``)
EV_PUSH, EV_RETURN = 1, 2
EVENTS = 512
# PlainRun.fst slots (F_SUBGOAL: R', paid where a pi_g restores its percept; F_BUTTON: what
# R' charges for a step into another contingency's button)
F_ALPHA, F_GAMMA, F_EPSILON, F_BUDGET, F_LIMIT, F_SUBGOAL, F_BUTTON = range(7)
N_FSLOTS = 7
# PlainRun.child_i columns, per contingency that may take over (row 0 of ``fires``):
# C_RESTORE is its button's cell, where its restores are its own (-1: not yet known)
C_ASKED, C_PUSHABLE, C_LEARN, C_CHECK_BUDGET, C_LIMITED, C_Q, C_RESTORE = range(7)
# PlainRun.child_f columns (C_AFTER: its parent's budget once it handed back)
C_EPSILON, C_LIMIT, C_BUDGET, C_AFTER = range(4)
PLAIN_LOG = 2048  # plain steps one run logs at most (then the executor declines)
_NONE: frozenset = frozenset()


def watch_code(watch: Watch | None, width: int) -> int:
    """A watch as the compiled code keeps it: cell * 16 + bit, or -1 for none."""
    return -1 if watch is None else (watch.y * width + watch.x) * 16 + watch.bit


def watch_of(code: int, width: int) -> Watch:
    """The watch of a ``watch_code`` (not -1)."""
    cell, bit = divmod(code, 16)
    return Watch(cell % width, cell // width, bit)


class Rows:
    """The live contingencies (``_all_contingencies``) as the rows of a plain run's arrays,
    and what follows from that list alone (contingencies keep their index, parent and
    rejecting reading): the readings they reject, the contingencies that may take over from
    each stack of running policies (``_fireable``, asked at every step), and the features'
    matrix (dropped one by one, so their counts tell a change, but for a merge
    or a moved trigger: ``PlainCache.features_changed``)."""

    def __init__(self, conts: list[Contingency]) -> None:
        self.conts = list(conts)  # (held: their ids stay theirs while the entry lives)
        self.ids = list(map(id, conts))
        self.row = {id(k): i for i, k in enumerate(conts)}
        self.reject = np.array([k.reject_value for k in conts], dtype=np.int64)
        self.fireable: dict[tuple[int, ...], list[Contingency]] = {}  # stack keys -> them
        self.features: tuple[list[int], np.ndarray] | None = None
        # (stack keys, held back, bypassed) -> (row 0's contingencies, the ``fires`` table)
        self.fires: dict[tuple, tuple[list[Contingency], np.ndarray]] = {}
        self.qs: tuple[list[np.ndarray], object] | None = None  # (the tables, typed List)

    def __getstate__(self) -> dict:
        # (a copy makes its own typed List, of its own tables: numba's cannot be copied)
        return {**self.__dict__, 'qs': None}


class PlainCache:
    """The arrays ``plain_run`` hands over that change only at rare decisions, kept while what
    they show is the same: a set of cells as a uint8 mask (while that frozenset lives), the
    live contingencies' rows (``Rows``), the fireable contingencies' zones (one stack per set
    of zones: the policy on top changes which fire), and the slot arrays and logs (made
    once)."""

    def __init__(self, n_cells: int) -> None:
        self.n_cells = n_cells
        self._sets: dict[int, tuple[frozenset, np.ndarray]] = {}
        self._rows: Rows | None = None
        self._xy: list[tuple[int, int]] | None = None
        self._zones: dict[tuple[int, ...], tuple[list, np.ndarray]] = {}
        self._paths: dict[tuple[int, int, int], tuple[frozenset, frozenset, frozenset,
                                                       np.ndarray]] = {}
        self._fresh: dict[int, tuple[Contingency, _Frame]] = {}
        self._interned: dict[frozenset, frozenset] = {}
        self.logs = (np.empty(PLAIN_LOG, dtype=np.int64), np.empty((PLAIN_LOG, 2), np.int64),
                     np.empty(PLAIN_LOG), np.empty((PLAIN_LOG, 4), np.int64))
        self.ist = np.full(N_SLOTS, -1, dtype=np.int64)  # PlainRun.ist and .fst (made once)
        self.fst = np.zeros(N_FSLOTS)
        self.sav_i, self.sav_f = self.ist.copy(), self.fst.copy()
        self.events = np.zeros((EVENTS, 5), dtype=np.int64)
        self._knows: dict[int, tuple[Policy, np.ndarray]] = {}
        # The moves chosen at each cell in the acting policy's current segment, which is
        # ``epoch``, under two readings of the cell (``rules.looped``): a new segment
        # starts a new epoch, so the record is never cleared.
        self.tried = np.zeros(n_cells, dtype=np.int64)
        self.epoch = 0

    def new_segment(self) -> None:
        """A policy takes control (an episode starts, a child takes over or hands back): the
        moves chosen so far no longer close a loop."""
        self.epoch += 1

    def rows(self, conts: list[Contingency]) -> Rows:
        """``conts`` as rows (``Rows``), kept while the list holds the same contingencies."""
        hit = self._rows
        if hit is None or hit.ids != list(map(id, conts)):
            hit = self._rows = Rows(conts)
        return hit

    def xy(self, width: int) -> list[tuple[int, int]]:
        """cell -> (x, y), in a world ``width`` wide."""
        if self._xy is None:
            self._xy = [(cell % width, cell // width) for cell in range(self.n_cells)]
        return self._xy

    def mask(self, cells: frozenset) -> np.ndarray:
        """uint8[cell], 1 in ``cells``."""
        hit = self._sets.get(id(cells))
        if hit is not None and hit[0] is cells:
            return hit[1]
        mask = np.zeros(self.n_cells, dtype=np.uint8)
        if cells:
            mask[np.fromiter(cells, dtype=np.int64, count=len(cells))] = 1
        if len(self._sets) > 256:
            self._sets.clear()
        self._sets[id(cells)] = (cells, mask)
        return mask

    def interned(self, cells: frozenset) -> frozenset:
        """One object for equal sets of cells (``mask`` and ``path`` are kept per object)."""
        if not cells:
            return _NONE
        hit = self._interned.setdefault(cells, cells)
        if len(self._interned) > 256:
            self._interned.clear()
        return hit

    def path(self, path: frozenset, rejoin: frozenset, buttons: frozenset) -> np.ndarray:
        """A row of ``PlainRun.paths``: 1 in ``path``, 2 added in ``rejoin``, ``BUTTON_CELL``
        in ``buttons``."""
        if not rejoin and not buttons:
            return self.mask(path)
        key = (id(path), id(rejoin), id(buttons))
        hit = self._paths.get(key)
        if hit is not None:
            return hit[3]
        out = self.mask(path) + 2 * self.mask(rejoin) + BUTTON_CELL * self.mask(buttons)
        if len(self._paths) > 64:
            self._paths.clear()
        self._paths[key] = (path, rejoin, buttons, out)
        return out

    def qs(self, rows: Rows, pi: np.ndarray) -> object:
        """pi's Q table, then each of ``rows``' contingencies', as a numba typed List (kept
        while they are the same arrays: making one costs a few hundred microseconds)."""
        tables = [pi] + [k.q for k in rows.conts]
        hit = rows.qs
        if hit is None or len(hit[0]) != len(tables) or any(
                a is not b for a, b in zip(hit[0], tables)):
            hit = rows.qs = (tables, List(tables))
        return hit[1]

    def zones(self, zones: list[frozenset]) -> np.ndarray:
        """uint8[k, cell]: the masks of ``zones`` stacked."""
        key = tuple(map(id, zones))  # (the entry holds the sets, so their ids stay theirs)
        hit = self._zones.get(key)
        if hit is not None:
            return hit[1]
        out = (np.stack([self.mask(z) for z in zones]) if zones
               else np.zeros((0, self.n_cells), dtype=np.uint8))
        if len(self._zones) > 64:
            self._zones.clear()
        self._zones[key] = (list(zones), out)
        return out

    def knows(self, policy: Policy) -> np.ndarray:
        """uint8[cell], 1 where ``policy`` knows its way (``Policy.knows``), kept up to date by
        ``passed``."""
        hit = self._knows.get(id(policy))
        if hit is None or hit[0] is not policy:
            mask = np.array([policy.knows(cell) for cell in range(self.n_cells)],
                            dtype=np.uint8)
            hit = self._knows[id(policy)] = (policy, mask)
        return hit[1]

    def passed(self, policy: Policy, cells: Iterable[int]) -> None:
        """``policy`` passed ``cells`` once more (``Policy.passed``): where it knows its way
        may have grown there."""
        hit = self._knows.get(id(policy))
        if hit is not None and hit[0] is policy:
            mask = hit[1]
            for cell in cells:
                mask[cell] = policy.knows(cell)

    def fresh(self, c: Contingency) -> _Frame:
        """An activation of ``c`` that has just taken over (read, never run: what its
        exploration and budget would be)."""
        hit = self._fresh.get(id(c))
        if hit is None or hit[0] is not c:
            hit = self._fresh[id(c)] = (c, _Frame(c, None, 0))
        return hit[1]

    def features_changed(self) -> None:
        if self._rows is not None:
            self._rows.features = None

    def features(self, conts: list[Contingency]) -> np.ndarray:
        """int64[contingency, cell]: the bit that arms it there, or -1."""
        rows = self.rows(conts)
        lens = [len(k.features) for k in conts]
        hit = rows.features
        if hit is not None and hit[0] == lens:
            return hit[1]
        out = np.full((len(conts), self.n_cells), -1, dtype=np.int64)
        for i, k in enumerate(conts):
            for cell, bit in k.features.items():
                out[i, cell] = bit
        rows.features = (lens, out)
        return out


class PlainRuns:
    """The plain-step interface of the learner (``learner.ProspectiveLearner``), on the state
    of its hybrid policy (``hybrid.HybridPolicy``)."""

    # -- plain runs, for the compiled executor -----------------------------------------------
    def plain_run(self) -> PlainRun | None:
        """The state for the compiled executor's plain steps from here (``PlainRun``), or None
        when the next step cannot be one (no episode under way, or pi_g on its way back).
        Hand it back with ``plain_run_done`` before anything else steps the learner: its slot
        arrays (``ist``, ``fst``) and logs are the learner's own, reused by the next run."""
        ep = self._ep
        if ep is None or ep.s < 0 or ep.stack[-1].phase != 0:
            return None
        top = ep.stack[-1]
        c = top.contingency
        policy = self._policy(top)
        cache = self._plain
        # The slots, set in a list and copied into the arrays at once (a numpy item set costs
        # as much as the whole copy); whole numbers only (a bool makes numpy's copy slower).
        v = [-1] * N_SLOTS
        v[I_S], v[I_A], v[I_OWN], v[I_SEG] = ep.s, ep.a, top.own, top.segment
        v[I_AVOID] = ep.avoid
        v[I_EPOCH] = cache.epoch
        v[I_ACTING_G] = 0 if c is None else 1
        if c is not None:
            v[I_TOP_REJECT] = c.reject_value
        v[I_LEARN] = 1 if self._learns(c) else 0
        held = self.learning and ep.held_back is not None
        check_budget = not top.failed and (self.judging or held)
        v[I_CHECK_BUDGET] = 1 if check_budget else 0
        budget = self._budget(top) if check_budget else math.inf
        epsilon, limit = self._exploration(top)
        v[I_LIMITED] = 1 if limit < math.inf else 0
        if c is None and top.monitor is not None and ep.held_back is None:
            v[I_MON_REJECT] = top.monitor[0].reject_value
        if c is None and ep.held_back is not None:
            v[I_HELD_REJECT] = ep.held_back.reject_value
        v[I_HELD_REJECTING] = 1 if ep.held_rejecting else 0
        v[I_ARMED_REPAIR] = 1 if ep.armed_repair else 0
        v[I_N] = v[I_NV] = 0
        conts = self._all_contingencies()
        rows = cache.rows(conts)
        rs = self._repair
        if rs is not None:
            v[I_REPAIR] = rows.row[id(rs.contingency)]
        ist, fst = cache.ist, cache.fst
        fv = [0.0] * N_FSLOTS
        fv[F_ALPHA], fv[F_GAMMA] = self.qc.alpha, self.qc.gamma
        fv[F_EPSILON], fv[F_BUDGET], fv[F_LIMIT] = epsilon, budget, limit
        fv[F_SUBGOAL], fv[F_BUTTON] = self.rc.subgoal_reward, self.rc.button_cost
        fst[:] = fv
        v[I_ROW] = 0
        v[I_Q] = 0 if c is None else 1 + rows.row[id(c)]
        v[I_DEPTH] = len(ep.stack)
        v[I_PUSH_OK] = 1
        v[I_PUSH_J] = v[I_WANTS] = -1
        v[I_RECORD] = 1 if self.learning else 0
        v[I_NE] = v[I_ENDED] = 0
        ist[:] = v
        w = self.width
        armed = ep.armed
        watches = [armed.get(k.index) for k in conts]
        armed_at = [watch_code(x, w) for x in watches]
        keys = tuple([frame.key for frame in ep.stack])
        fire, fires = self._fires(ep, top, rows, keys)
        paths = np.empty((1 + len(fire), self.n_cells), dtype=np.uint8)
        paths[0] = cache.path(policy.path, self._rejoin(c), self._buttons(c))
        logs = cache.logs
        return PlainRun(
            q=policy.q, qs=cache.qs(rows, self.pi), paths=paths, tried=cache.tried,
            features=cache.features(conts), reject=rows.reject,
            armed=np.array(armed_at, dtype=np.int64), fires=fires,
            zones=cache.zones([self._zone(k) for k in conts]),
            child_i=np.zeros((len(fire), C_RESTORE + 1), dtype=np.int64),
            child_f=np.zeros((len(fire), C_AFTER + 1)),
            seen=self._mirror(ep), start=np.array([f.start for f in ep.stack] + [0],
                                                  dtype=np.int64),
            ist=ist, fst=fst, cells=logs[0], prev=logs[1], rewards=logs[2], visits=logs[3],
            draws=self._draws, knows=cache.knows(policy), sav_i=cache.sav_i,
            sav_f=cache.sav_f, events=cache.events, contingencies=conts, fire=fire)

    def plain_take_over(self, run: PlainRun, j: int) -> bool:
        """May contingency ``j`` of ``run``'s row 0 take over in the run where it fires
        (``_takes_over_plainly``)? Asked once per run, when the executor first declines a step
        for it (``I_WANTS``); if so, what it needs to act (its row of ``child_i``,
        ``child_f`` and ``paths``) is filled in, and the executor can go on from that step."""
        ep = self._ep
        top = ep.stack[-1]
        k = run.fire[j]
        run.child_i[j, C_ASKED] = 1
        if not self._takes_over_plainly(top, k):
            return False
        cache = self._plain
        fresh = cache.fresh(k)
        # (as for the acting policy in ``plain_run``; a fresh activation has not failed)
        check = self.judging or (self.learning and ep.held_back is not None)
        eps, lim = self._exploration(fresh)
        at = k.restore_cell
        run.child_i[j] = (1, 1, 1 if self._learns(k) else 0, 1 if check else 0,
                          1 if lim < math.inf else 0, 1 + cache.rows(run.contingencies).row[id(k)],
                          -1 if at is None else at[1] * self.width + at[0])
        run.child_f[j] = (eps, lim, self._budget(fresh) if check else math.inf,
                          self._return_budget(k))
        run.paths[1 + j] = cache.path(k.policy.path, self._rejoin(k, top.key), self._buttons(k))
        return True

    def _fires(self, ep: _EpisodeState, top: _Frame, rows: Rows, keys: tuple[int, ...]
               ) -> tuple[list[Contingency], np.ndarray]:
        """The contingencies that may take over from the acting policy now (``_maybe_fire``:
        the fireable ones but the one held back and those gone round their doors in this
        activation), and ``PlainRun.fires`` (kept per stack while the live contingencies are
        the same)."""
        key = (keys, None if ep.held_back is None else ep.held_back.index,
               tuple(sorted(top.bypassed)))
        hit = rows.fires.get(key)
        if hit is None:
            fire = [k for k in self._fireable(ep.stack, rows, keys)
                    if k is not ep.held_back and k.index not in top.bypassed]
            lists = [fire] + [[k2 for k2 in self._fireable(ep.stack, rows, keys + (k.index,))
                               if k2 is not ep.held_back] for k in fire]
            table = np.zeros((len(lists), 1 + max(map(len, lists))), dtype=np.int64)
            for r, ks in enumerate(lists):
                table[r, 0] = len(ks)
                table[r, 1:1 + len(ks)] = [rows.row[id(k)] for k in ks]
            hit = rows.fires[key] = (fire, table)
        return hit

    def just_took_control(self) -> int | None:
        """The policy on top (its key: PI or a contingency's index) if it has made no step of
        its own yet, else None: the executor's back-off asks (``prospective.FIRST_SKIPS``)."""
        ep = self._ep
        if ep is None or not ep.stack:
            return None
        top = ep.stack[-1]
        return top.key if top.own == 0 else None

    def plain_run_done(self, run: PlainRun) -> Watch | None:
        """Take back what the executor did in ``run``: the steps it made, in order, with the
        takeovers and hand-backs among them. Returns the indicator the acting policy keeps in
        view if that changed in the run, else None (the one kept in view before stays)."""
        ep = self._ep
        ist = run.ist.tolist()  # (one call for every slot)
        n, nv, ne = ist[I_N], ist[I_NV], ist[I_NE]
        chose = n - ist[I_ENDED]  # (pi chooses nowhere on its episode's last step)
        top = ep.stack[-1]
        ep.s, ep.a, ep.avoid = ist[I_S], ist[I_A], ist[I_AVOID]
        ep.held_rejecting = bool(ist[I_HELD_REJECTING])
        ep.armed_repair = bool(ist[I_ARMED_REPAIR])
        if ne == 0:
            self._armed_back(run)
        if n == 0:
            return None
        cells = run.cells[:n].tolist()
        if ne == 0:
            top.own, top.segment = ist[I_OWN], ist[I_SEG]
            self._steps_made(ep, run, cells, 0, n, chose)
            if nv and len(ep.stack) == 1:  # (pi alone: its visits at once)
                _, where, steps, bits = run.visits[:nv].T.tolist()
                top.first_step.update(zip(where, steps))
                top.first_bits.update(zip(where, bits))
                top.mirrored += nv
            elif nv:
                self._visits_made(ep, run.visits[:nv].tolist())
            return None
        # The run's takeovers and hand-backs, in order: the acting policy made the steps up to
        # each (choosing at every cell but the last, where the policy acting next chose), and
        # the first visits noted before each (at a takeover's step, before it; at a
        # hand-back's, after it: ``_record`` follows the step's restore).
        depth = len(ep.stack)
        visits = run.visits[:nv].tolist()
        starts = [f.start for f in ep.stack] + [0]  # (the spare row: the last takeover's)
        vi = 0
        w = self.width
        lo = 0
        for kind, at, j, watch_or_nv, step in run.events[:ne].tolist():
            if kind == EV_PUSH:
                vi = self._visits_until(ep, visits, vi, starts, step)
            else:
                # The visits logged before it, by count: by their steps those of the next
                # activation in the same row (which starts later) would pass for its own.
                self._visits_made(ep, visits[vi:watch_or_nv])
                vi = watch_or_nv
            acting = ep.stack[-1]
            acting.own += at + 1 - lo
            self._steps_made(ep, run, cells, lo, at + 1, at)
            here = cells[at]
            if kind == EV_PUSH:
                c = run.fire[j]
                if self._notes_takeover(c):
                    self._note_takeover(c, step)
                frame = self._stack(c, watch_of(watch_or_nv, w), step, here)
                ep.owners.append(frame)  # (the spare row of ``seen`` is its now)
                frame.mirrored = 1
                starts[depth] = step
            else:
                self._handed_back()
                ep.owners.pop()
            if self.learning:
                ep.stack[-1].own_cells.add(here)  # (it chose there)
            lo = at + 1
        top = ep.stack[-1]
        top.own, top.segment = ist[I_OWN], ist[I_SEG]
        self._plain.epoch = ist[I_EPOCH]
        self._steps_made(ep, run, cells, lo, n, chose)
        self._visits_made(ep, visits[vi:])
        self._armed_back(run)  # (after the replay: ``_returned`` disarms in Python too)
        return top.watch if top.contingency is not None else top.monitor[1]

    def _visits_until(self, ep: _EpisodeState, visits: list[list[int]], vi: int,
                      starts: list[int], last: int) -> int:
        """Note the logged first visits from ``visits[vi]`` on that were made up to episode
        step ``last`` (a visit's step counts from its frame's start, ``starts``; one of a frame
        not yet on the stack is later); returns the index of the first one left."""
        hi = vi
        depth = len(ep.stack)
        while (hi < len(visits) and visits[hi][0] < depth
               and visits[hi][2] + starts[visits[hi][0]] <= last):
            hi += 1
        self._visits_made(ep, visits[vi:hi])
        return hi

    def _armed_back(self, run: PlainRun) -> None:
        """The run's arming and disarming, from what it handed over to what it left."""
        ep = self._ep
        w = self.width
        for k, v in zip(run.contingencies, run.armed.tolist()):
            was = ep.armed.get(k.index)
            if v < 0:
                if was is not None:
                    del ep.armed[k.index]
            else:
                if watch_code(was, w) != v:
                    ep.armed[k.index] = watch_of(v, w)

    def _steps_made(self, ep: _EpisodeState, run: PlainRun, cells: list[int], lo: int,
                    hi: int, chose: int) -> None:
        """The acting policy (on top) made logged steps ``lo`` to ``hi`` - 1 into ``cells`` and
        chose the next move at the cells of steps ``lo`` to ``chose`` - 1."""
        if hi <= lo:
            return
        top = ep.stack[-1]
        part = cells[lo:hi]
        for frame in ep.stack:
            if frame.contingency is not None and frame.phase == 0:
                frame.cells.extend(part)  # the way there, a nested child's steps included
        if not self.learning:
            return  # (what an activation is judged by: nothing reads it)
        top.own_cells.update(cells[lo:chose])
        if top.contingency is not None:
            top.path.extend(map(self._plain.xy(self.width).__getitem__, part))
            prev = run.prev[lo:hi]
            top.transitions.extend(zip(prev[:, 0].tolist(), prev[:, 1].tolist(),
                                       run.rewards[lo:hi].tolist(), part))

    @staticmethod
    def _visits_made(ep: _EpisodeState, visits: list[list[int]]) -> None:
        """First visits the run logged, (frame, cell, step, bits), in the order made."""
        stack = ep.stack
        for f, cell, step, bits in visits:
            frame = stack[f]
            frame.first_step[cell] = step
            frame.first_bits[cell] = bits
            frame.mirrored += 1

    def _mirror(self, ep: _EpisodeState) -> np.ndarray:
        """The running activations' first visits as rows of ``ep.seen`` (brought up to date),
        and a spare row for one that takes over."""
        depth = len(ep.stack)
        if ep.seen is None or ep.seen.shape[0] <= depth:
            rows = max(depth + 1, 4 if ep.seen is None else 2 * ep.seen.shape[0])
            ep.seen = np.full((rows, self.n_cells), -1, dtype=np.int64)
            ep.owners = []
        del ep.owners[depth:]
        if not self.learning:
            return ep.seen[:depth + 1]  # (first visits are not noted: nothing reads them)
        for i, frame in enumerate(ep.stack):
            row = ep.seen[i]
            if i >= len(ep.owners) or ep.owners[i] is not frame:
                row.fill(-1)
                frame.mirrored = 0
                if i < len(ep.owners):
                    del ep.owners[i:]
                ep.owners.append(frame)
            if frame.mirrored < len(frame.first_step):
                for cell in islice(frame.first_step, frame.mirrored, None):
                    row[cell] = frame.first_step[cell]
                frame.mirrored = len(frame.first_step)
        return ep.seen[:depth + 1]
