"""The schema executor: the hybrid policy pi''s plain steps, compiled (the learner's side).

Most steps of the prospective learner after the first context are plain: the acting policy (pi,
or a compensatory pi_g on its way to restore its percept) backs up its last transition (raise-only
on its own path, P10), notes the cell's first visit for every running activation, arms or disarms
the contingencies that read a feature there, and chooses its next action epsilon-greedily.
``plain_step`` does exactly that, with the step rules of ``rules.py``, on the arrays of a
``repair.PlainRun``. A contingency armed in its zone fires there too (``hybrid._push``), when the
firing is a push and nothing else (the learner says so when first asked, ``plain_take_over``), the
parent makes the step, the contingency goes on top of the stack and its pi_g chooses and acts from
there, with its percept kept in view. That pi_g also hands back where it restores its percept, if
its parent knows its way there (``_hand_back``), and the parent goes on: not learning, always;
learning, at its button's cell only (where that is known), where it backs up R' and the learner
judges the activation after the run (``hybrid._handed_back``). pi's last step of an episode is
plain too (``_ends``: the backup and the first visit; the learner's episode end follows in Python,
``ProspectiveLearner.episode_ended``). Whatever else a step would do (a restore while learning away
from the button's cell, any other firing, a monitor that sees its percept lost, a budget overrun, a
pi_g's last step, a change of exploration) it declines before changing anything, and the learner's
Python step (``ProspectiveLearner.step``) makes that step and every decision in it.

Two callers run it: the batch runner (``prospective.run_plain``, which fuses it with
``rules.world_move``: the world steps, the learner sees the percepts, cell, indicator bits,
reward and the watched reading, and nothing else of it), and the learner node's compiled lane
(``nodes.learner_lane``, from an observation's bytes). Like the learner, this module sees
percepts only.
"""

from __future__ import annotations

import numba

from .repair.plain import (C_AFTER, C_ASKED, C_BUDGET, C_CHECK_BUDGET, C_EPSILON, C_LEARN, C_LIMIT,
                           C_LIMITED, C_PUSHABLE, C_Q, C_RESTORE, EV_PUSH, EV_RETURN, F_ALPHA,
                           F_BUDGET, F_BUTTON, F_EPSILON, F_GAMMA, F_LIMIT, F_SUBGOAL, I_A,
                           I_ACTING_G, I_ARMED_REPAIR, I_AVOID, I_CHECK_BUDGET, I_DEPTH, I_ENDED,
                           I_EPOCH, I_HELD_REJECT, I_HELD_REJECTING, I_LEARN, I_LIMITED,
                           I_MON_REJECT, I_N, I_NE, I_NV, I_OWN, I_PUSH_J, I_PUSH_OK, I_Q,
                           I_RECORD, I_REPAIR, I_ROW, I_S, I_SEG, I_TOP_REJECT, I_WANTS, I_WATCH)
from .rules import (backup, bumped, choose, greedy_lead, looped, note_choice, stale,
                    subgoal_reward)

DECLINED = -1
ENDED = -2  # the step ended the episode (pi's last step, ``_ends``)


@numba.njit(cache=True, nogil=True)
def plain_step(cell, bits, reward, watched, step, ends, at_goal, qs, paths, tried, features,
               reject, armed, fires, zones, seen, start, ist, fst, cells, prev, rewards, visits,
               src, child_i, child_f, knows, sav_i, sav_f, events
               ):  # pragma: no cover - compiled; tested against the Python step
    """One plain step of the learner from the percepts after a move: the next action, or
    DECLINED (nothing changed). ``src`` is a block of random numbers, ``(draws, pos)``, with
    room for one choice. A move that ``ends`` the episode (``at_goal`` or not) is pi's last
    step (``_ends``): ENDED, and the learner's episode end follows in Python.

    The acting policy is row ``ist[I_ROW]`` of ``paths`` and ``fires`` (its Q table
    ``qs[ist[I_Q]]``). A contingency of row 0's list may take over (a firing, ``_take_over``):
    its parent makes the step, the contingency goes on top of the stack and chooses, and row
    ``1 + j`` is then the acting one (``child_i``/``child_f`` row ``j``: its exploration and
    budget; the parent's slots are kept in ``sav_i``/``sav_f``); its frame's start and first
    visit are written to the spare last rows of ``start`` and ``seen``. Its pi_g hands back
    where it restores its percept, if its parent knows its way there (``knows``, ``_hand_back``;
    learning, only at its button's cell). Both are logged in ``events``."""
    if ends:
        return _ends(cell, bits, reward, watched, step, at_goal, qs, paths, seen, start, ist,
                     fst, cells, prev, rewards, visits)
    r = ist[I_ROW]
    # Is it plain? (the order of the Python step's checks)
    if ist[I_ACTING_G] and watched >= 0 and watched != ist[I_TOP_REJECT]:
        # pi_g restored its percept: a pi_g that took over in the run hands back where its
        # parent knows its way; learning, only at its button's cell (elsewhere the restore
        # was another door's, ``_restored``'s ``foreign``, which a learner judges)
        if r == 0 or not knows[cell]:
            return DECLINED
        restore = child_i[ist[I_PUSH_J], C_RESTORE]
        if ist[I_RECORD] and restore >= 0 and restore != cell:
            return DECLINED
        return _hand_back(cell, bits, reward, step, qs, paths, tried, features, reject, armed,
                          fires, zones, seen, start, ist, fst, cells, prev, rewards, visits, src,
                          child_i, child_f, sav_i, sav_f, events)
    path = paths[r]
    if path[cell] & 2:
        return DECLINED  # pi_g went round its door to its parent's path (a rejoin cell)
    own = ist[I_OWN] + 1
    seg = ist[I_SEG] + 1
    if ist[I_CHECK_BUDGET] and seg > fst[F_BUDGET]:
        return DECLINED  # over its budget: a failure
    if ist[I_LIMITED] and own > fst[F_LIMIT]:
        return DECLINED  # a repair's greedy run got long: it explores from here
    if ist[I_MON_REJECT] >= 0 and watched == ist[I_MON_REJECT]:
        return DECLINED  # the percept a contingency restored is lost again
    j = _firing(fires, r, zones, features, reject, armed, cell, bits)
    if j >= 0:
        # Armed in its zone: it takes over, if the Python step would do nothing else there
        # (from the stack the run began with, and none of its own fires next).
        if r != 0 or not ist[I_PUSH_OK] or ist[I_NE] >= events.shape[0]:
            return DECLINED
        if not child_i[j, C_ASKED]:
            ist[I_WANTS] = j  # may it? (the caller asks the learner, then tries again)
            return DECLINED
        if (not child_i[j, C_PUSHABLE]
                or _firing(fires, 1 + j, zones, features, reject, armed, cell, bits) >= 0):
            return DECLINED
    n = ist[I_N]
    depth = ist[I_DEPTH]
    if n >= cells.shape[0] or ist[I_NV] + depth + 1 > visits.shape[0]:
        return DECLINED  # the logs are full: hand back first
    q = qs[ist[I_Q]]
    s, a = ist[I_S], ist[I_A]
    old = q[s, a]
    if ist[I_ACTING_G]:  # R' (a step that restores nothing)
        reward = subgoal_reward(reward, False, fst[F_SUBGOAL], path[cell], fst[F_BUTTON])
    if ist[I_LEARN]:
        backup(q, s, a, reward, cell, False, fst[F_ALPHA], fst[F_GAMMA], (path[s] & 1) != 0)
    avoid = bumped(ist[I_AVOID], s, a, cell)
    # The policy that chooses: the acting one, or the contingency that takes over (a new
    # segment: the moves chosen so far no longer close a loop).
    epoch, epsilon, learn, qc, pc = ist[I_EPOCH], fst[F_EPSILON], ist[I_LEARN], q, path
    if j >= 0:
        epoch, epsilon, learn = epoch + 1, child_f[j, C_EPSILON], child_i[j, C_LEARN]
        qc, pc = qs[child_i[j, C_Q]], paths[1 + j]
    left_out = stale(looped(avoid, tried, cell, epoch, bits, epsilon == 0.0), learn != 0,
                     (pc[cell] & 1) != 0)
    draws, pos = src
    lead = greedy_lead(left_out)
    if draws[pos[0]] >= epsilon and qc[cell, lead] != qc[cell, lead]:
        q[s, a] = old  # the greedy choice would read a NaN: the Python step raises there
        return DECLINED
    # The step.
    _log_step(cell, s, a, reward, cells, prev, rewards, ist)
    ist[I_OWN], ist[I_SEG] = own, seg
    _held(watched, ist)
    _note_visits(cell, bits, step, depth, seen, start, ist, visits)
    _arm(features, reject, armed, cell, bits, ist)
    if j >= 0:
        _take_over(j, cell, step, n, depth, fires, reject, armed, seen, start, ist, fst,
                   child_i, child_f, sav_i, sav_f, events)
    return _chooses(qc, cell, bits, epsilon, src, left_out, tried, epoch, avoid, ist)


@numba.njit(cache=True, nogil=True, inline='always')
def _ends(cell, bits, reward, watched, step, at_goal, qs, paths, seen, start, ist, fst, cells,
          prev, rewards, visits):
    """pi's last step of an episode (``ProspectiveLearner.step`` at ``episode_end``): it backs
    up the transition, terminal at the goal, and the cell's first visit is noted; nothing is
    armed or chosen. ENDED, or DECLINED when a pi_g acts (its last step is judged in Python)."""
    n, depth = ist[I_N], ist[I_DEPTH]
    if ist[I_ACTING_G] or n >= cells.shape[0] or ist[I_NV] + depth > visits.shape[0]:
        return DECLINED
    q = qs[ist[I_Q]]
    s, a = ist[I_S], ist[I_A]
    if ist[I_LEARN]:
        backup(q, s, a, reward, cell, at_goal, fst[F_ALPHA], fst[F_GAMMA],
               (paths[ist[I_ROW]][s] & 1) != 0)
    _log_step(cell, s, a, reward, cells, prev, rewards, ist)
    ist[I_OWN] += 1
    ist[I_SEG] += 1
    _held(watched, ist)
    _note_visits(cell, bits, step, depth, seen, start, ist, visits)
    ist[I_ENDED] = 1
    return ENDED


@numba.njit(cache=True, nogil=True, inline='always')
def _log_step(cell, s, a, reward, cells, prev, rewards, ist):
    """A step made: its cell, the (state, action) backed up and its reward, for the learner
    to take back (``plain_run_done``)."""
    n = ist[I_N]
    cells[n] = cell
    prev[n, 0], prev[n, 1] = s, a
    rewards[n] = reward
    ist[I_N] = n + 1


@numba.njit(cache=True, nogil=True, inline='always')
def _held(watched, ist):
    """A held-back percept seen restored without its contingency: no verdict on it."""
    if ist[I_HELD_REJECT] >= 0 and watched != ist[I_HELD_REJECT]:
        ist[I_HELD_REJECTING] = 0


@numba.njit(cache=True, nogil=True, inline='always')
def _note_visits(cell, bits, step, depth, seen, start, ist, visits):
    """The cell's first visit for each of the ``depth`` running activations that has not been
    here (learning: ``hybrid._record``), logged in ``visits``."""
    if ist[I_RECORD]:
        for f in range(depth):
            if seen[f, cell] < 0:
                seen[f, cell] = step - start[f]
                v = ist[I_NV]
                visits[v, 0], visits[v, 1], visits[v, 2], visits[v, 3] = (f, cell,
                                                                          seen[f, cell], bits)
                ist[I_NV] = v + 1


@numba.njit(cache=True, nogil=True, inline='always')
def _chooses(q, cell, bits, epsilon, src, left_out, tried, epoch, avoid, ist):
    """The acting policy chooses its next action at ``cell`` (``hybrid._decide``)."""
    if ist[I_ACTING_G]:
        ist[I_HELD_REJECTING] = 0  # the held-back percept is out of view
    action = choose(q, cell, epsilon, src, left_out)
    note_choice(tried, cell, epoch, bits, action)
    ist[I_S] = cell
    ist[I_A] = action
    ist[I_AVOID] = avoid
    return action


@numba.njit(cache=True, nogil=True, inline='always')
def _arm(features, reject, armed, cell, bits, ist):
    """Arm every contingency whose feature here reads the rejecting value; disarm it on an
    accepting one (``hybrid._arm``)."""
    for k in range(features.shape[0]):
        bit = features[k, cell]
        if bit >= 0:
            armed[k] = cell * 16 + bit if ((bits >> bit) & 1) == reject[k] else -1
    if ist[I_REPAIR] >= 0 and armed[ist[I_REPAIR]] >= 0:
        ist[I_ARMED_REPAIR] = 1


@numba.njit(cache=True, nogil=True, inline='always')
def _firing(fires, r, zones, features, reject, armed, cell, bits):
    """The first contingency of row ``r`` of ``fires`` armed in its zone at ``cell`` (its index
    in the row), or -1. Armed: its feature here reads the rejecting value, or, with no feature
    here, it was armed before."""
    for j in range(fires[r, 0]):
        k = fires[r, 1 + j]
        if zones[k, cell]:
            bit = features[k, cell]
            if (((bits >> bit) & 1) == reject[k]) if bit >= 0 else armed[k] >= 0:
                return j
    return -1


@numba.njit(cache=True, nogil=True, inline='always')
def _take_over(j, cell, step, n, depth, fires, reject, armed, seen, start, ist, fst, child_i,
               child_f, sav_i, sav_f, events):
    """Contingency ``j`` of row 0 goes on top of the stack at ``cell`` (``hybrid._stack``): its
    frame starts here, its percept's watch is where it was armed, and it acts from now on (its
    parent's slots kept for ``_hand_back``)."""
    k = fires[0, 1 + j]
    sav_i[:] = ist
    sav_f[:] = fst
    ne = ist[I_NE]
    events[ne, 0], events[ne, 1], events[ne, 2] = EV_PUSH, n, j
    events[ne, 3], events[ne, 4] = armed[k], step
    ist[I_NE] = ne + 1
    seen[depth, :] = -1
    seen[depth, cell] = 0
    start[depth] = step
    ist[I_DEPTH] = depth + 1
    ist[I_PUSH_J], ist[I_WATCH] = j, armed[k]
    ist[I_ROW], ist[I_Q] = 1 + j, child_i[j, C_Q]
    ist[I_OWN] = ist[I_SEG] = 0
    ist[I_EPOCH] += 1
    ist[I_ACTING_G], ist[I_TOP_REJECT] = 1, reject[k]
    ist[I_MON_REJECT] = ist[I_HELD_REJECT] = -1
    ist[I_LEARN] = child_i[j, C_LEARN]
    ist[I_CHECK_BUDGET], ist[I_LIMITED] = child_i[j, C_CHECK_BUDGET], child_i[j, C_LIMITED]
    fst[F_EPSILON], fst[F_LIMIT], fst[F_BUDGET] = (child_f[j, C_EPSILON], child_f[j, C_LIMIT],
                                                   child_f[j, C_BUDGET])


@numba.njit(cache=True, nogil=True, inline='always')
def _hand_back(cell, bits, reward, step, qs, paths, tried, features, reject, armed, fires,
               zones, seen, start, ist, fst, cells, prev, rewards, visits, src, child_i,
               child_f, sav_i, sav_f, events):
    """The pi_g acting restored its percept at its button's cell, where its parent knows its
    way (``hybrid._restored`` and ``_returned``): it backs up with R' (learning), is disarmed
    and hands back, the cell's first visit is noted for the activations left, and its parent
    (row 0) chooses here, unless a contingency fires on it here (then DECLINED). Its judging
    is the learner's, in Python, after the run (``hybrid._handed_back``); while learning, no
    contingency takes over after it in the run."""
    n, ne = ist[I_N], ist[I_NE]
    if (n >= cells.shape[0] or ne >= events.shape[0]
            or ist[I_NV] + ist[I_DEPTH] > visits.shape[0]):
        return DECLINED
    if sav_i[I_HELD_REJECT] >= 0:
        return DECLINED  # a check holds a percept back: pi keeps it in view (``_decide``)
    j = ist[I_PUSH_J]
    k = fires[0, 1 + j]
    was = armed[k]
    armed[k] = -1
    if _firing(fires, 0, zones, features, reject, armed, cell, bits) >= 0:
        armed[k] = was
        return DECLINED
    s, a = ist[I_S], ist[I_A]
    avoid = bumped(ist[I_AVOID], s, a, cell)
    epoch, epsilon, q, path = ist[I_EPOCH] + 1, sav_f[F_EPSILON], qs[sav_i[I_Q]], paths[0]
    left_out = stale(looped(avoid, tried, cell, epoch, bits, epsilon == 0.0), sav_i[I_LEARN] != 0,
                     (path[cell] & 1) != 0)
    draws, pos = src
    lead = greedy_lead(left_out)
    if draws[pos[0]] >= epsilon and q[cell, lead] != q[cell, lead]:
        armed[k] = was
        return DECLINED
    # The step: pi_g's last (R' paid, a terminal backup), then its parent's choice.
    r = subgoal_reward(reward, True, fst[F_SUBGOAL], paths[ist[I_ROW]][cell], fst[F_BUTTON])
    if ist[I_LEARN]:
        backup(qs[ist[I_Q]], s, a, r, cell, True, fst[F_ALPHA], fst[F_GAMMA],
               (paths[ist[I_ROW]][s] & 1) != 0)
    _log_step(cell, s, a, r, cells, prev, rewards, ist)
    events[ne, 0], events[ne, 1], events[ne, 2] = EV_RETURN, n, j
    events[ne, 3], events[ne, 4] = ist[I_NV], step  # (the first visits made before it)
    ist[I_NE] = ne + 1
    if ist[I_RECORD]:
        # No takeover follows in the run: whether the next one counts as a hand-off between
        # two contingencies that undo each other (``hybrid._counts_handoff``) depends on this
        # hand-back, which the learner takes back only after the run.
        ist[I_PUSH_OK] = 0
    watch = ist[I_WATCH]
    for slot in (I_Q, I_ACTING_G, I_TOP_REJECT, I_LEARN, I_CHECK_BUDGET, I_LIMITED,
                 I_MON_REJECT, I_HELD_REJECT, I_OWN, I_WATCH):
        ist[slot] = sav_i[slot]
    # (its budget from here: what the returns from this contingency cost, ``_budget``)
    fst[F_EPSILON], fst[F_LIMIT], fst[F_BUDGET] = (sav_f[F_EPSILON], sav_f[F_LIMIT],
                                                   child_f[j, C_AFTER])
    if not ist[I_ACTING_G]:
        # pi keeps the restored indicator in view (``_returned``'s monitor)
        ist[I_MON_REJECT], ist[I_WATCH] = reject[k], watch
    ist[I_ROW], ist[I_PUSH_J], ist[I_SEG], ist[I_EPOCH] = 0, -1, 0, epoch
    depth = ist[I_DEPTH] - 1
    ist[I_DEPTH] = depth
    _note_visits(cell, bits, step, depth, seen, start, ist, visits)
    _arm(features, reject, armed, cell, bits, ist)
    return _chooses(q, cell, bits, epsilon, src, left_out, tried, epoch, avoid, ist)
