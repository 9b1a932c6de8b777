"""The step rules, written once and compiled: the world's move, epsilon-greedy choice, the Q
backup, and the indicator bits a cell shows.

Every caller uses these functions: the flat kernel (``kernel.py``), the schema executor
(``executor.py``), ``world.GridWorld.step``, the learner's Python steps (``repair/``) and the
nodes' compiled lanes. Inside compiled code they are inlined; from Python each is one call.

Random numbers come from a *source*: a ``numpy.random.Generator`` (batch loops, one call per
loop), or a block drawn ahead, ``(draws, pos)`` with ``pos`` a one-slot int64 array (a node's
lane, which answers one message per call and cannot afford to unbox a Generator, about 7 us, each
time). ``Generator.random(n)`` gives the same numbers as ``n`` calls of ``random()``, so both
sources give the same stream (``draws.DrawBlock`` puts the generator back where single draws
would have left it). The order of draws is fixed:

1. ``u = uniform()``; if ``u < epsilon`` the action is ``int(uniform() * 4)``;
2. otherwise the greedy action (where their values cannot fall, ``stale``, the hybrid policy
   leaves out the moves that just left the robot in place, ``bumped``, and, where it chooses
   with epsilon 0, those it already chose at this cell in the acting policy's current segment
   while the cell read as now, ``looped``; flat learners and pi's first context leave out
   none); when several actions tie for the maximum, the tie is broken by the
   ``int(uniform() * n_ties)``-th of them, in action order.

The readable reference of these rules, used by the tests only, is ``qlearning.py`` (the learner)
and ``world.reference_step`` (the world).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import types
from numba.extending import overload

from .gridmap import N_ACTIONS

NAN_ROW = -2  # choose(): the greedy choice read a NaN
ALL_ACTIONS = (1 << N_ACTIONS) - 1  # a bit mask of every action
CELL_BITS = 9  # the most indicator bits a cell shows (``WorldConfig.indicators_per_cell``)
# ``looped``'s record of a cell: an epoch above two slots of (bits, moves)
TRIED_SLOT = CELL_BITS + N_ACTIONS
TRIED_SLOT_MASK = (1 << TRIED_SLOT) - 1
TRIED_EPOCH = 2 * TRIED_SLOT
NO_AVOID = -1  # ``avoid`` off: the plain argmax (flat learners, pi's first context)


def uniform(src):  # pragma: no cover - replaced by the overload in compiled code
    raise NotImplementedError('rules.uniform is compiled only')


@overload(uniform, inline='always')
def _uniform(src):
    if isinstance(src, types.NumPyRandomGeneratorType):
        return lambda src: src.random()

    def block(src):
        draws, pos = src
        v = draws[pos[0]]
        pos[0] += 1
        return v
    return block


@numba.njit(cache=True, nogil=True, inline='always')
def world_move(move, door_of, button_of, cell, mask, buttons_live, action):
    """The world's move: ``move`` is the flat (cell * 4 + action) -> cell table. A closed door
    blocks; entering a button's cell (while buttons are live) toggles its door. Returns
    (next cell, door mask, bumped)."""
    nxt = move[cell * N_ACTIONS + action]
    door = door_of[nxt]
    if door >= 0 and (mask >> door) & 1:
        nxt = cell
    bumped = nxt == cell
    if not bumped and buttons_live:
        button = button_of[nxt]
        if button >= 0:
            mask ^= np.int64(1) << button
    return nxt, mask, bumped


@numba.njit(cache=True, nogil=True, inline='always')
def move_reward(at_goal, step_reward, goal_reward):
    """The world's reward for a move: the step's, plus the goal's on entering the goal."""
    return step_reward + goal_reward if at_goal else step_reward


# A bit of a pi_g's row of ``PlainRun.paths``: the cell is another contingency's button.
BUTTON_CELL = 4


@numba.njit(cache=True, nogil=True, inline='always')
def subgoal_reward(reward, restored, bonus, flags, cost):
    """Step 5's R' for a pi_g: the world's reward, plus ``bonus`` on the step that restores
    the watched indicator, less ``cost`` on a step into another contingency's button (``flags``,
    the cell's entry of the pi_g's path row, has ``BUTTON_CELL``): a step there toggles that
    contingency's door, which it may have opened."""
    r = reward + bonus if restored else reward
    return r - cost if flags & BUTTON_CELL else r


@numba.njit(cache=True, nogil=True, inline='always')
def indicator_bits(ind_doors, cell, mask):
    """The cell's indicator bits packed (bit i = its indicator i: 1 = that door is closed);
    ``ind_doors`` is the (cell, i) -> door table."""
    bits = 0
    for i in range(ind_doors.shape[1]):
        bits |= ((mask >> ind_doors[cell, i]) & 1) << i
    return bits


@numba.njit(cache=True, nogil=True, inline='always')
def choose(q, s, epsilon, src, avoid):
    """Epsilon-greedy action of row ``s``, or NAN_ROW when the greedy choice reads a NaN. The
    greedy choice leaves out the actions in the bit mask ``avoid`` (``bumped``; none if it
    holds every action or is NO_AVOID)."""
    if uniform(src) < epsilon:
        return int(uniform(src) * N_ACTIONS)
    allowed = allowed_moves(avoid)
    lead = greedy_lead(avoid)
    best = q[s, lead]
    for b in range(lead + 1, N_ACTIONS):
        if (allowed >> b) & 1 and q[s, b] > best:
            best = q[s, b]
    if best != best:
        return NAN_ROW
    n_ties = 0
    a = -1
    for b in range(N_ACTIONS):
        if (allowed >> b) & 1 and q[s, b] == best:
            n_ties += 1
            if a < 0:
                a = b
    if n_ties > 1:
        pick = int(uniform(src) * n_ties)
        for b in range(N_ACTIONS):
            if (allowed >> b) & 1 and q[s, b] == best:
                if pick == 0:
                    return b
                pick -= 1
    return a


@numba.njit(cache=True, nogil=True, inline='always')
def allowed_moves(avoid):
    """The bit mask of the actions ``choose`` may pick greedily: all but ``avoid``'s, or every
    action where that leaves none (``avoid`` holds them all, or is NO_AVOID)."""
    allowed = ALL_ACTIONS & ~avoid
    return ALL_ACTIONS if allowed == 0 else allowed


@numba.njit(cache=True, nogil=True, inline='always')
def greedy_lead(avoid):
    """The first action ``choose`` reads greedily with this ``avoid`` (a NaN there is
    NAN_ROW)."""
    allowed = allowed_moves(avoid)
    b = 0
    while not (allowed >> b) & 1:
        b += 1
    return b


@numba.njit(cache=True, nogil=True, inline='always')
def bumped(avoid, s, a, cell):
    """The hybrid policy's ``avoid`` mask at ``cell`` after the move ``a`` from ``s``: the moves
    that left the robot where it is since it came there (a wall, a shut door). The world is
    deterministic, so each would only waste a step again; a greedy policy whose values favour
    one (values learned while a better way looked better, then not tried again) and cannot
    lower it (``stale``) would repeat it for ever. None once the robot has moved; NO_AVOID
    stays off."""
    if avoid < 0:
        return avoid
    if cell != s or a < 0:
        return 0
    return avoid | (1 << a)


@numba.njit(cache=True, nogil=True, inline='always')
def looped(avoid, tried, cell, epoch, bits, greedy):
    """``avoid`` and, where the acting policy chooses ``greedy``-ly (epsilon 0), the moves it
    chose at ``cell`` earlier in its current segment (``epoch``: since it took control, or since
    a child handed control back) while the cell's indicator bits read ``bits`` as now. The world
    is deterministic and changes only where the robot walks over a button, so a greedy policy
    that comes back to a cell in one segment and cannot lower its values (``stale``) would
    mostly choose the same move again and go round the same loop for ever (values learned under
    door states it cannot see). A cell that reads otherwise than when those moves were chosen
    shows that a door changed since (the robot walked over its button, say one in front of that
    door): the moves chosen under the other reading say nothing of this one, and are not left
    out. The moves of two readings of the cell are kept (``note_choice``; a third replaces the
    one that came first), so a loop that toggles a door on its way, and comes back to a cell
    under each of its two readings in turn, is still left. Where it explores, coming back proves
    no loop (an exploring move led it back), and its values may be right. Once every move of
    the cell was tried, ``choose`` takes the plain argmax again (``allowed_moves``), a bump's
    move included: a loop over a larger region then ends at a bump, as before the rule (kept so
    because it measured better than keeping the bumps out there, README *Fidelity*). NO_AVOID
    stays off."""
    if avoid < 0 or not greedy:
        return avoid
    t = tried[cell]
    if t >> TRIED_EPOCH != epoch:
        return avoid
    for k in range(2):
        slot = (t >> (k * TRIED_SLOT)) & TRIED_SLOT_MASK
        if slot & ALL_ACTIONS and slot >> N_ACTIONS == bits:
            return avoid | (slot & ALL_ACTIONS)
    return avoid


@numba.njit(cache=True, nogil=True, inline='always')
def note_choice(tried, cell, epoch, bits, a):
    """Record in ``tried`` (``looped``) that move ``a`` was chosen at ``cell`` in ``epoch``
    while the cell read ``bits``. ``tried[cell]`` is ``epoch`` above two slots of
    ``bits * 16 + moves``: the reading that came last, and the one before it (an empty slot has
    no moves); a third reading replaces the one that came first, a new epoch both. No move
    (``a`` < 0: ``choose`` found a NaN) records nothing."""
    if a < 0:
        return
    t = tried[cell]
    if t >> TRIED_EPOCH != epoch:
        t = 0
    newest = t & TRIED_SLOT_MASK
    older = (t >> TRIED_SLOT) & TRIED_SLOT_MASK
    if newest & ALL_ACTIONS and newest >> N_ACTIONS == bits:
        newest |= 1 << a
    elif older & ALL_ACTIONS and older >> N_ACTIONS == bits:
        older |= 1 << a
    else:
        older, newest = newest, (bits << N_ACTIONS) | (1 << a)
    tried[cell] = (epoch << TRIED_EPOCH) | (older << TRIED_SLOT) | newest


@numba.njit(cache=True, nogil=True, inline='always')
def stale(avoid, learns, raise_only):
    """The moves of ``avoid`` that ``choose`` leaves out: all of them where the backup cannot
    lower a bump's value (a policy that does not learn, or one on its own path, where it keeps
    only what raises its values), none where it can (Q-learning then lowers it with each bump
    until another move leads)."""
    if learns and not raise_only:
        return 0
    return avoid


@numba.njit(cache=True, nogil=True, inline='always')
def backup(q, s, a, r, s2, terminal, alpha, gamma, raise_only):
    """One Q-learning backup; no bootstrap from a terminal state (a capped episode bootstraps).
    With ``raise_only`` the new value is kept only where it raises the old one: a policy that
    assumes every door open learns better ways (a way back from a button) but no closed door it
    knows nothing of lowers what it knows (SPEC P10)."""
    if terminal:
        target = r
    else:
        m = q[s2, 0]
        for b in range(1, N_ACTIONS):
            if q[s2, b] > m:
                m = q[s2, b]
        target = r + gamma * m
    old = q[s, a]
    new = old + alpha * (target - old)
    if not raise_only or new > old:
        q[s, a] = new


@numba.njit(cache=True, nogil=True)
def replay_py(q, path, s, a, r, s2, sweeps, alpha, gamma):  # pragma: no cover - compiled
    """Replay transitions (s, a, r, s2) backwards ``sweeps`` times, the last one terminal, each a
    ``backup`` (raise-only where ``path`` is set), so the value of reaching their end reaches
    their start."""
    n = r.shape[0]
    for _ in range(sweeps):
        for i in range(n - 1, -1, -1):
            backup(q, s[i], a[i], r[i], s2[i], i == n - 1, alpha, gamma, path[s[i]] != 0)


@numba.njit(cache=True, nogil=True)
def choose_py(q, s, epsilon, avoid, draws, pos):  # pragma: no cover - compiled
    """``choose`` for a Python caller, from a block of draws."""
    return choose(q, s, epsilon, (draws, pos), avoid)


def pack_bits(bits: tuple[int, ...]) -> int:
    """Indicator bits as one integer, bit i = indicator i (the packing the compiled rules read)."""
    out = 0
    for i, b in enumerate(bits):
        out |= b << i
    return out


@numba.njit(cache=True, nogil=True)
def bumped_py(avoid, s, a, cell):  # pragma: no cover - compiled
    """``bumped`` for a Python caller."""
    return bumped(avoid, s, a, cell)


@numba.njit(cache=True, nogil=True)
def looped_py(avoid, tried, cell, epoch, bits, greedy):  # pragma: no cover - compiled
    """``looped`` for a Python caller."""
    return looped(avoid, tried, cell, epoch, bits, greedy)


@numba.njit(cache=True, nogil=True)
def note_choice_py(tried, cell, epoch, bits, a):  # pragma: no cover - compiled
    """``note_choice`` for a Python caller."""
    note_choice(tried, cell, epoch, bits, a)


@numba.njit(cache=True, nogil=True)
def stale_py(avoid, learns, raise_only):  # pragma: no cover - compiled
    """``stale`` for a Python caller."""
    return stale(avoid, learns, raise_only)


@numba.njit(cache=True, nogil=True)
def backup_py(q, s, a, r, s2, terminal, alpha, gamma, raise_only):  # pragma: no cover
    """``backup`` for a Python caller."""
    backup(q, s, a, r, s2, terminal, alpha, gamma, raise_only)


@numba.njit(cache=True, nogil=True)
def move_reward_py(at_goal, step_reward, goal_reward):  # pragma: no cover - compiled
    """``move_reward`` for a Python caller."""
    return move_reward(at_goal, step_reward, goal_reward)


@numba.njit(cache=True, nogil=True)
def subgoal_reward_py(reward, restored, bonus, flags, cost):  # pragma: no cover - compiled
    """``subgoal_reward`` for a Python caller."""
    return subgoal_reward(reward, restored, bonus, flags, cost)


@numba.njit(cache=True, nogil=True)
def world_move_py(move, door_of, button_of, cell, mask, buttons_live, action):  # pragma: no cover
    """``world_move`` for a Python caller."""
    return world_move(move, door_of, button_of, cell, mask, buttons_live, action)
