"""Evaluation-only oracle: the optimal episode length for every door configuration.

Breadth-first search over (position, door states) with buttons live, done backwards from the goal
over the whole (mask, cell) space at once, vectorised level by level. No learner ever sees it.

The answers are kept per map (its rows, which are all its dynamics depend on): a sweep's worker
runs many cells of one map, and a 9-door map's search takes a fraction of a second each time
the curriculum, the summary and the evaluation ask for it. Callers get copies.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .gridmap import GridMap, N_ACTIONS

UNREACHABLE = -1


def transitions(gmap: GridMap, buttons_live: bool | int = True) -> np.ndarray:
    """int64[n_masks * n_cells, 4]: the (mask, cell) state each action leads to.
    ``buttons_live``: all buttons work (True), none (False), or a mask of the doors whose
    buttons work."""
    n_masks, n_cells = 1 << gmap.n_doors, gmap.n_cells
    mask = np.repeat(np.arange(n_masks), n_cells)
    cell = np.tile(np.arange(n_cells), n_masks)
    out = np.empty((n_masks * n_cells, N_ACTIONS), dtype=np.int64)
    door_of = gmap.door_of.astype(np.int64)
    button_of = gmap.button_of.astype(np.int64)
    live = _live_mask(gmap, buttons_live)
    for a in range(N_ACTIONS):
        nxt = gmap.move[cell, a].astype(np.int64)
        d = door_of[nxt]
        blocked = (d >= 0) & (((mask >> np.maximum(d, 0)) & 1) == 1)
        nxt = np.where(blocked, cell, nxt)
        b = button_of[nxt]
        toggles = (nxt != cell) & (b >= 0) & ((live >> np.maximum(b, 0)) & 1 == 1)
        nmask = np.where(toggles, mask ^ (1 << np.maximum(b, 0)), mask)
        out[:, a] = nmask * n_cells + nxt
    return out


def distances_to_goal(gmap: GridMap, buttons_live: bool | int = True) -> np.ndarray:
    """int64[n_masks, n_cells]: fewest steps to the goal from each state, -1 if impossible.

    A breadth-first search backwards from the goal states (the goal cell under every mask), one
    level a step: the predecessors of the current frontier, found in the transitions sorted by
    the state they lead to, that have no distance yet get the next one. Each transition is looked
    at once, so a 9-door map (512 masks) takes a fraction of a second.
    """
    return _distances(_Dynamics(gmap), _live_mask(gmap, buttons_live)).copy()


def optimal_steps(gmap: GridMap, buttons_live: bool | int = True) -> np.ndarray:
    """int64[n_masks]: the optimal episode length from the start for each start door mask."""
    return _optimal(_Dynamics(gmap), _live_mask(gmap, buttons_live)).copy()


def _live_mask(gmap: GridMap, buttons_live: bool | int) -> int:
    """``buttons_live`` as the mask of the doors whose buttons work (True: all, False: none)."""
    if isinstance(buttons_live, (bool, np.bool_)):
        return (1 << gmap.n_doors) - 1 if buttons_live else 0
    return int(buttons_live)


class _Dynamics:
    """A map as a cache key: maps with the same rows have the same dynamics (names aside)."""

    __slots__ = ('gmap',)

    def __init__(self, gmap: GridMap) -> None:
        self.gmap = gmap

    def __hash__(self) -> int:
        return hash(self.gmap.rows)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Dynamics) and self.gmap.rows == other.gmap.rows


@lru_cache(maxsize=64)  # a vector per (map, live buttons): the curriculum asks one per door
def _optimal(key: _Dynamics, live: int) -> np.ndarray:
    return _frozen(_distances(key, live)[:, key.gmap.start].copy())


@lru_cache(maxsize=4)  # (a 9-door map's table is a few MB)
def _distances(key: _Dynamics, live: int) -> np.ndarray:
    gmap = key.gmap
    n_masks, n_cells = 1 << gmap.n_doors, gmap.n_cells
    n_states = n_masks * n_cells
    to = transitions(gmap, live).ravel()
    source = np.argsort(to, kind='stable') // N_ACTIONS  # transitions' sources, by target
    n_into = np.bincount(to, minlength=n_states)
    first_into = np.concatenate(([0], np.cumsum(n_into)[:-1]))
    dist = np.full(n_states, UNREACHABLE, dtype=np.int64)
    frontier = np.arange(n_masks) * n_cells + gmap.goal
    dist[frontier] = 0
    level = 0
    while frontier.size:
        level += 1
        counts = n_into[frontier]
        ends = np.cumsum(counts)
        into = np.repeat(first_into[frontier] - ends + counts, counts) + np.arange(ends[-1])
        pred = source[into]
        frontier = np.unique(pred[dist[pred] == UNREACHABLE])
        dist[frontier] = level
    return _frozen(dist.reshape(n_masks, n_cells))


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False  # a cached answer: callers get copies
    return a


def mask_label(gmap: GridMap, mask: int) -> str:
    """Closed doors as in ``paper_30x30.optimal.json``: '1,3' or 'none'."""
    closed = [gmap.door_labels[k] for k in range(gmap.n_doors) if (mask >> k) & 1]
    return ','.join(closed) if closed else 'none'


def exploring_optimal_steps(gmap: GridMap, epsilon: float, buttons_live: bool | int = True,
                            trapped: float | None = None) -> np.ndarray:
    """float64[n_masks]: the expected episode length, from the start of each door
    configuration, of the optimal policy when it explores as the learners do: with probability
    ``epsilon`` a random action, otherwise an optimal one (ties broken at random). The best any
    learner with that exploration can average (no step cap); inf where no solution exists.

    Exact policy evaluation over (door mask, cell): a sparse linear solve of
    ``V(s) = 1 + sum_a pi(a | s) V(s_a)`` with ``V = 0`` at the goal. If a random step can lead
    where the goal is out of reach for good (a button that locks the robot in), the expectation
    is infinite: such states cost ``trapped`` steps (say, the step cap) if given, else
    ValueError.
    """
    return _exploring(_Dynamics(gmap), float(epsilon), _live_mask(gmap, buttons_live),
                      None if trapped is None else float(trapped)).copy()


@lru_cache(maxsize=16)
def _exploring(key: _Dynamics, epsilon: float, live: int, trapped: float | None
               ) -> np.ndarray:
    from scipy.sparse import csr_matrix, identity
    from scipy.sparse.linalg import spsolve

    gmap = key.gmap
    n_cells = gmap.n_cells
    trans = transitions(gmap, live)
    dist = _distances(key, live).reshape(-1)
    n = trans.shape[0]
    solvable = dist >= 0
    nxt = dist[trans]  # distance after each action
    nxt = np.where(nxt >= 0, nxt, np.iinfo(np.int64).max)
    best = nxt.min(axis=1, keepdims=True)
    optimal = (nxt == best) & solvable[:, None]
    n_opt = np.maximum(optimal.sum(axis=1, keepdims=True), 1)
    prob = epsilon / N_ACTIONS + (1.0 - epsilon) * optimal / n_opt
    is_goal = (np.arange(n) % n_cells) == gmap.goal
    # Only the states the exploring policy reaches from the start of a solvable configuration.
    keep = np.zeros(n, dtype=bool)
    frontier = np.nonzero(solvable & (np.arange(n) % n_cells == gmap.start))[0]
    keep[frontier] = True
    while frontier.size:
        reach = trans[frontier][~is_goal[frontier]].ravel()
        reach = np.unique(reach[~keep[reach]])
        keep[reach] = True
        frontier = reach
    trap = keep & ~solvable
    if trap.any() and trapped is None:
        raise ValueError(f'{gmap.name}: exploring can reach a state without a way to the goal')
    inner = keep & ~is_goal & solvable
    idx = np.full(n, -1)
    idx[inner] = np.arange(int(inner.sum()))
    rows, cols, vals = [], [], []
    src = np.nonzero(inner)[0]
    for a in range(N_ACTIONS):
        dst = trans[src, a]
        ok = inner[dst]
        rows.append(idx[src[ok]])
        cols.append(idx[dst[ok]])
        vals.append(prob[src[ok], a])
    m = int(inner.sum())
    p = csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                   shape=(m, m))
    cost = np.ones(m)
    if trap.any():  # each step into a trap ends the expectation at ``trapped`` more steps
        for a in range(N_ACTIONS):
            dst = trans[src, a]
            cost += np.where(trap[dst], prob[src, a] * trapped, 0.0)
    v = spsolve((identity(m, format='csr') - p).tocsc(), cost)
    out = np.full(1 << gmap.n_doors, np.inf)
    starts = np.arange(1 << gmap.n_doors) * n_cells + gmap.start
    ok = inner[starts]
    out[ok] = v[idx[starts[ok]]]
    out[is_goal[starts]] = 0.0
    return _frozen(out)
