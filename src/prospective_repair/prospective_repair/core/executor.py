"""The schema executor: the hybrid policy pi''s plain steps, compiled.

Most steps of the prospective learner after the first context are plain: the acting policy (pi,
or a compensatory pi_g on its way to restore its percept) backs up its last transition (raise-only
on its own path, P10), notes the cell's first visit for every running activation, arms or disarms
the contingencies that read a feature there, and chooses its next action epsilon-greedily.
``plain_step`` does exactly that, with the step rules of ``rules.py``, on the arrays of a
``repair.PlainRun``; whatever else a step would do (a restore, a contingency that may fire, a
monitor that sees its percept lost, a budget overrun, the episode's end, a change of
exploration) it declines before changing anything, and the learner's Python step
(``ProspectiveLearner.step``) makes that step and every decision in it.

``run_plain`` fuses ``rules.world_move`` with ``plain_step`` for the batch runner: the world
steps, the learner sees the percepts (cell, indicator bits, reward, the watched reading) and
nothing else of it. ``Executor`` is the Python side: it takes a ``PlainRun`` from the learner,
runs it, and hands both back.
"""

from __future__ import annotations

import numba
import numpy as np

from .repair import (F_ALPHA, F_BUDGET, F_EPSILON, F_GAMMA, F_LIMIT, I_A, I_ACTING_G,
                     I_ARMED_REPAIR, I_CHECK_BUDGET, I_HELD_REJECT, I_HELD_REJECTING,
                     I_LEARN, I_LIMITED, I_MON_REJECT, I_N, I_NV, I_OWN, I_REPAIR, I_S, I_SEG,
                     I_TOP_REJECT, Decision, ProspectiveLearner)
from .rules import NAN_ROW, backup, choose, indicator_bits, world_move
from .world import GridWorld

DECLINED = -1
# run_plain's world state slots
W_CELL, W_MASK, W_LIVE, W_STEP = range(4)


@numba.njit(cache=True, nogil=True)
def plain_step(cell, bits, reward, watched, step, q, path, features, reject, armed, fire,
               zones, seen, start, ist, fst, cells, prev, rewards, visits, src
               ):  # pragma: no cover - compiled; tested against the Python step
    """One plain step of the learner from the percepts after a move: the next action, or
    DECLINED (nothing changed), or NAN_ROW (the greedy choice read a NaN; the step is made)."""
    # Is it plain? (the order of the Python step's checks)
    if ist[I_ACTING_G] and watched >= 0 and watched != ist[I_TOP_REJECT]:
        return DECLINED  # pi_g restored its percept
    own = ist[I_OWN] + 1
    seg = ist[I_SEG] + 1
    if ist[I_CHECK_BUDGET] and seg > fst[F_BUDGET]:
        return DECLINED  # over its budget: a failure
    if ist[I_LIMITED] and own > fst[F_LIMIT]:
        return DECLINED  # a repair's greedy run got long: it explores from here
    if ist[I_MON_REJECT] >= 0 and watched == ist[I_MON_REJECT]:
        return DECLINED  # the percept a contingency restored is lost again
    for j in range(fire.shape[0]):
        if zones[j, cell]:
            k = fire[j]
            bit = features[k, cell]
            if (((bits >> bit) & 1) == reject[k]) if bit >= 0 else armed[k] >= 0:
                return DECLINED  # armed in its zone: it may take over
    n = ist[I_N]
    if n >= cells.shape[0] or ist[I_NV] + seen.shape[0] > visits.shape[0]:
        return DECLINED  # the logs are full: hand back first
    # The step.
    s, a = ist[I_S], ist[I_A]
    cells[n] = cell
    prev[n, 0], prev[n, 1] = s, a
    rewards[n] = reward
    ist[I_N] = n + 1
    ist[I_OWN], ist[I_SEG] = own, seg
    if ist[I_HELD_REJECT] >= 0 and watched != ist[I_HELD_REJECT]:
        ist[I_HELD_REJECTING] = 0  # the held-back percept was restored without it
    if ist[I_LEARN]:
        backup(q, s, a, reward, cell, False, fst[F_ALPHA], fst[F_GAMMA], path[s] != 0)
    for f in range(seen.shape[0]):
        if seen[f, cell] < 0:
            seen[f, cell] = step - start[f]
            v = ist[I_NV]
            visits[v, 0], visits[v, 1], visits[v, 2], visits[v, 3] = f, cell, seen[f, cell], bits
            ist[I_NV] = v + 1
    for k in range(features.shape[0]):
        bit = features[k, cell]
        if bit >= 0:
            armed[k] = cell * 16 + bit if ((bits >> bit) & 1) == reject[k] else -1
    if ist[I_REPAIR] >= 0 and armed[ist[I_REPAIR]] >= 0:
        ist[I_ARMED_REPAIR] = 1
    if ist[I_ACTING_G]:
        ist[I_HELD_REJECTING] = 0  # the held-back percept is out of view
    action = choose(q, cell, fst[F_EPSILON], src)
    ist[I_S] = cell
    ist[I_A] = action
    return action


@numba.njit(cache=True, nogil=True)
def run_plain(move, door_of, button_of, ind_doors, goal, step_cap, step_reward, ret, wst,
              watch_cell, watch_bit, q, path, features, reject, armed, fire, zones, seen, start,
              ist, fst, cells, prev, rewards, visits, src):  # pragma: no cover - compiled
    """World steps and the learner's plain steps until one is declined (or the random block
    runs low); returns ``ret`` plus their rewards, added one by one. The world's state is
    ``wst`` (W_* slots)."""
    draws, pos = src
    while pos[0] + 2 <= draws.shape[0]:
        nxt, mask, _ = world_move(move, door_of, button_of, wst[W_CELL], wst[W_MASK],
                                  wst[W_LIVE], ist[I_A])
        step = wst[W_STEP] + 1
        if nxt == goal or step >= step_cap:
            break  # the episode ends: the Python step's
        watched = -1 if watch_cell < 0 else (mask >> ind_doors[watch_cell, watch_bit]) & 1
        bits = indicator_bits(ind_doors, nxt, mask)
        action = plain_step(nxt, bits, step_reward, watched, step, q, path, features, reject,
                            armed, fire, zones, seen, start, ist, fst, cells, prev, rewards,
                            visits, src)
        if action == DECLINED:
            break
        wst[W_CELL], wst[W_MASK], wst[W_STEP] = nxt, mask, step
        ret += step_reward
        if action == NAN_ROW:
            break
    return ret


class Executor:
    """Runs a learner's plain steps in one world (batch runs): ``run(decision)`` makes as many
    as it can, from the decision the learner last returned, and returns the decision to act on
    next and the rewards' sum; the step after that is the learner's Python step."""

    def __init__(self, world: GridWorld):
        gmap = world.map
        self.world = world
        self.move = np.ascontiguousarray(gmap.move, dtype=np.int64).ravel()
        self.door_of = np.asarray(gmap.door_of, dtype=np.int64)
        self.button_of = np.asarray(gmap.button_of, dtype=np.int64)
        self.ind_doors = np.ascontiguousarray(world.indicator_doors, dtype=np.int64)
        self.goal, self.step_cap = gmap.goal, world.cfg.step_cap
        self.step_reward = float(world.cfg.step_reward)
        self.wst = np.zeros(4, dtype=np.int64)
        self.width = gmap.width

    def run(self, learner: ProspectiveLearner, decision: Decision, ret: float
            ) -> tuple[Decision, float]:
        run = learner.plain_run()
        if run is None:
            return decision, ret
        h = self.world.hidden_state()
        wst = self.wst
        wst[W_CELL], wst[W_MASK], wst[W_LIVE], wst[W_STEP] = (h.cell, h.closed_mask,
                                                              h.buttons_live, h.step)
        w = decision.watch
        watch_cell = -1 if w is None else w.y * self.width + w.x
        watch_bit = 0 if w is None else w.bit
        while True:
            learner._draws.ready(2)
            ret = run_plain(self.move, self.door_of, self.button_of, self.ind_doors, self.goal,
                            self.step_cap, self.step_reward, ret, wst, watch_cell, watch_bit,
                            run.q, run.path, run.features, run.reject, run.armed, run.fire,
                            run.zones, run.seen, run.start, run.ist, run.fst, run.cells,
                            run.prev, run.rewards, run.visits, run.source)
            draws, pos = run.source
            if pos[0] + 2 <= draws.shape[0] or run.ist[I_A] == NAN_ROW:
                break  # declined (not the random block running low)
        h.cell, h.closed_mask, h.step = int(wst[W_CELL]), int(wst[W_MASK]), int(wst[W_STEP])
        learner.plain_run_done(run)
        if run.ist[I_A] == NAN_ROW:
            raise FloatingPointError(f'Q row of cell {int(run.ist[I_S])} holds NaN')
        return Decision(int(run.ist[I_A]), w), ret
