"""Evaluation-only oracle: the optimal episode length for every door configuration.

Breadth-first search over (position, door states) with buttons live, done backwards from the goal
as a vectorised shortest-path sweep over the whole (mask, cell) space. No learner ever sees it.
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
    """int64[n_masks, n_cells]: fewest steps to the goal from each state, -1 if impossible."""
    n_masks, n_cells = 1 << gmap.n_doors, gmap.n_cells
    trans = transitions(gmap, buttons_live)
    inf = np.iinfo(np.int64).max // 2
    dist = np.full(n_masks * n_cells, inf, dtype=np.int64)
    is_goal = (np.arange(n_masks * n_cells) % n_cells) == gmap.goal
    dist[is_goal] = 0
    while True:
        new = np.minimum(dist, 1 + dist[trans].min(axis=1))
        new[is_goal] = 0
        if np.array_equal(new, dist):
            break
        dist = new
    dist[dist >= inf] = UNREACHABLE
    return dist.reshape(n_masks, n_cells)


def optimal_steps(gmap: GridMap, buttons_live: bool = True) -> np.ndarray:
    """int64[n_masks]: the optimal episode length from the start for each start door mask."""
    return distances_to_goal(gmap, buttons_live)[:, gmap.start]


def mask_label(gmap: GridMap, mask: int) -> str:
    """Closed doors as in ``paper_30x30.optimal.json``: '1,3' or 'none'."""
    closed = [gmap.door_labels[k] for k in range(gmap.n_doors) if (mask >> k) & 1]
    return ','.join(closed) if closed else 'none'
