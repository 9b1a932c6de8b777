"""The schema executor: the hybrid policy pi''s plain steps, compiled (the learner's side).

Most steps of the prospective learner after the first context are plain: the acting policy (pi,
or a compensatory pi_g on its way to restore its percept) backs up its last transition (raise-only
on its own path, P10), notes the cell's first visit for every running activation, arms or disarms
the contingencies that read a feature there, and chooses its next action epsilon-greedily.
``plain_step`` does exactly that, with the step rules of ``rules.py``, on the arrays of a
``repair.PlainRun``; whatever else a step would do (a restore, a contingency that may fire, a
monitor that sees its percept lost, a budget overrun, the episode's end, a change of
exploration) it declines before changing anything, and the learner's Python step
(``ProspectiveLearner.step``) makes that step and every decision in it.

Two callers run it: the batch runner (``prospective.run_plain``, which fuses it with
``rules.world_move``: the world steps, the learner sees the percepts, cell, indicator bits,
reward and the watched reading, and nothing else of it), and the learner node's compiled lane
(``nodes.learner_lane``, from an observation's bytes). Like the learner, this module sees
percepts only.
"""

from __future__ import annotations

import numba

from .repair import (F_ALPHA, F_BUDGET, F_EPSILON, F_GAMMA, F_LIMIT, I_A, I_ACTING_G,
                     I_ARMED_REPAIR, I_AVOID, I_CHECK_BUDGET, I_EPOCH, I_HELD_REJECT,
                     I_HELD_REJECTING, I_LEARN, I_LIMITED, I_MON_REJECT, I_N, I_NV, I_OWN,
                     I_REPAIR, I_S, I_SEG, I_TOP_REJECT)
from .rules import backup, bumped, choose, greedy_lead, looped, note_choice, stale

DECLINED = -1


@numba.njit(cache=True, nogil=True)
def plain_step(cell, bits, reward, watched, step, q, path, tried, features, reject, armed,
               fire, zones, seen, start, ist, fst, cells, prev, rewards, visits, src
               ):  # pragma: no cover - compiled; tested against the Python step
    """One plain step of the learner from the percepts after a move: the next action, or
    DECLINED (nothing changed). ``src`` is a block of random numbers, ``(draws, pos)``, with
    room for one choice."""
    # Is it plain? (the order of the Python step's checks)
    if ist[I_ACTING_G] and watched >= 0 and watched != ist[I_TOP_REJECT]:
        return DECLINED  # pi_g restored its percept
    if path[cell] >= 2:
        return DECLINED  # pi_g went round its door to its parent's path (a rejoin cell)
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
    s, a = ist[I_S], ist[I_A]
    old = q[s, a]
    if ist[I_LEARN]:
        backup(q, s, a, reward, cell, False, fst[F_ALPHA], fst[F_GAMMA], (path[s] & 1) != 0)
    avoid = bumped(ist[I_AVOID], s, a, cell)
    epoch = ist[I_EPOCH]
    greedy = fst[F_EPSILON] == 0.0
    left_out = stale(looped(avoid, tried, cell, epoch, greedy), ist[I_LEARN] != 0,
                     (path[cell] & 1) != 0)
    draws, pos = src
    lead = greedy_lead(left_out)
    if draws[pos[0]] >= fst[F_EPSILON] and q[cell, lead] != q[cell, lead]:
        q[s, a] = old  # the greedy choice would read a NaN: the Python step raises there
        return DECLINED
    # The step.
    cells[n] = cell
    prev[n, 0], prev[n, 1] = s, a
    rewards[n] = reward
    ist[I_N] = n + 1
    ist[I_OWN], ist[I_SEG] = own, seg
    if ist[I_HELD_REJECT] >= 0 and watched != ist[I_HELD_REJECT]:
        ist[I_HELD_REJECTING] = 0  # the held-back percept was restored without it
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
    action = choose(q, cell, fst[F_EPSILON], src, left_out)
    note_choice(tried, cell, epoch, action)
    ist[I_S] = cell
    ist[I_A] = action
    ist[I_AVOID] = avoid
    return action
