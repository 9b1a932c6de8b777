"""Evaluation-only oracle: the optimal episode length for every door configuration.

Breadth-first search over (position, door states) with buttons live, done backwards from the goal
over the whole (mask, cell) space at once, vectorised level by level. No learner ever sees it.
"""

from __future__ import annotations

import numpy as np

from .gridmap import GridMap, N_ACTIONS

UNREACHABLE = -1


def transitions(gmap: GridMap, buttons_live: bool = True) -> np.ndarray:
    """int64[n_masks * n_cells, 4]: the (mask, cell) state each action leads to."""
    n_masks, n_cells = 1 << gmap.n_doors, gmap.n_cells
    mask = np.repeat(np.arange(n_masks), n_cells)
    cell = np.tile(np.arange(n_cells), n_masks)
    out = np.empty((n_masks * n_cells, N_ACTIONS), dtype=np.int64)
    door_of = gmap.door_of.astype(np.int64)
    button_of = gmap.button_of.astype(np.int64)
    for a in range(N_ACTIONS):
        nxt = gmap.move[cell, a].astype(np.int64)
        d = door_of[nxt]
        blocked = (d >= 0) & (((mask >> np.maximum(d, 0)) & 1) == 1)
        nxt = np.where(blocked, cell, nxt)
        b = button_of[nxt]
        toggles = buttons_live & (nxt != cell) & (b >= 0)
        nmask = np.where(toggles, mask ^ (1 << np.maximum(b, 0)), mask)
        out[:, a] = nmask * n_cells + nxt
    return out


def distances_to_goal(gmap: GridMap, buttons_live: bool = True) -> np.ndarray:
    """int64[n_masks, n_cells]: fewest steps to the goal from each state, -1 if impossible.

    A breadth-first search backwards from the goal states (the goal cell under every mask), one
    level a step: the predecessors of the current frontier, found in the transitions sorted by
    the state they lead to, that have no distance yet get the next one. Each transition is looked
    at once, so a 9-door map (512 masks) takes a fraction of a second.
    """
    n_masks, n_cells = 1 << gmap.n_doors, gmap.n_cells
    n_states = n_masks * n_cells
    to = transitions(gmap, buttons_live).ravel()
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
    return dist.reshape(n_masks, n_cells)


def optimal_steps(gmap: GridMap, buttons_live: bool = True) -> np.ndarray:
    """int64[n_masks]: the optimal episode length from the start for each start door mask."""
    return distances_to_goal(gmap, buttons_live)[:, gmap.start]


def mask_label(gmap: GridMap, mask: int) -> str:
    """Closed doors as in ``paper_30x30.optimal.json``: '1,3' or 'none'."""
    closed = [gmap.door_labels[k] for k in range(gmap.n_doors) if (mask >> k) & 1]
    return ','.join(closed) if closed else 'none'
