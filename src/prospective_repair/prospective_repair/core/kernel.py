"""The compiled batch kernel: many episodes of Q-learning in one numba loop.

It runs the step rules of ``rules.py`` (the world's move, epsilon-greedy choice, the backup) in
one loop, drawing from the trial's generator, so it reproduces the reference path bit for bit
(tested against ``qlearning`` and the reference world step). The
learner's state is ``cell * obs_stride + obs_table[cell, closed_mask]``, a lookup table that picks
what the learner is allowed to distinguish:

- ``xy``: nothing beyond the cell (the prospective learner's general policy pi);
- ``indicators``: the cell's indicator bits (``flat-paper``);
- ``doors``: every door bit (``flat-full``, the paper's "full state description").
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from .config import QConfig, WorldConfig
from .gridmap import GridMap
from .rules import backup, choose, move_reward, NO_AVOID, world_move

ENCODINGS = ('xy', 'indicators', 'doors')


def obs_table(gmap: GridMap, indicator_doors: np.ndarray, encoding: str) -> tuple[np.ndarray, int]:
    """The state table int32[n_cells, 2**n_doors] and its stride for one encoding."""
    n_masks = 1 << gmap.n_doors
    masks = np.arange(n_masks)
    if encoding == 'xy':
        return np.zeros((gmap.n_cells, n_masks), dtype=np.int32), 1
    if encoding == 'doors':
        return np.broadcast_to(masks, (gmap.n_cells, n_masks)).astype(np.int32), n_masks
    if encoding == 'indicators':
        k = indicator_doors.shape[1]
        bits = (masks[None, None, :] >> indicator_doors[:, :, None].astype(np.int64)) & 1
        weights = (1 << np.arange(k))[None, :, None]
        return (bits * weights).sum(axis=1).astype(np.int32), 1 << k
    raise ValueError(f'unknown state encoding {encoding!r} (known: {", ".join(ENCODINGS)})')


@dataclass(frozen=True)
class KernelWorld:
    """The arrays the kernel indexes into for one trial and one state encoding."""

    move: np.ndarray
    door_of: np.ndarray
    button_of: np.ndarray
    table: np.ndarray
    stride: int
    start: int
    goal: int

    @classmethod
    def build(cls, gmap: GridMap, indicator_doors: np.ndarray, encoding: str) -> KernelWorld:
        table, stride = obs_table(gmap, indicator_doors, encoding)
        return cls(move=np.ascontiguousarray(gmap.move, dtype=np.int64).ravel(),
                   door_of=gmap.door_of.astype(np.int64),
                   button_of=gmap.button_of.astype(np.int64), table=table, stride=stride,
                   start=gmap.start, goal=gmap.goal)

    @property
    def n_states(self) -> int:
        return self.table.shape[0] * self.stride


def run_episodes(kw: KernelWorld, q: np.ndarray, rng: np.random.Generator,
                 start_masks: np.ndarray, buttons_live: bool, world: WorldConfig, qc: QConfig,
                 epsilon: float | None = None, learn: bool = True,
                 record: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run one episode per entry of ``start_masks``; returns (reward, steps, reached_goal).

    With ``record`` (an indicator table from ``obs_table(..., 'indicators')``) it also returns,
    per episode and cell, the step of the first visit and the packed indicator bits seen then
    (-1 where not visited): what the prospective learner keeps for its data set D.
    """
    n = len(start_masks)
    reward = np.empty(n, dtype=np.float64)
    steps = np.empty(n, dtype=np.int32)
    success = np.empty(n, dtype=np.bool_)
    if record is None:
        ind_table = np.zeros((1, 1), dtype=np.int32)
        first_step = first_bits = np.zeros((1, 1), dtype=np.int32)
    else:
        ind_table = record
        first_step = np.full((n, kw.table.shape[0]), -1, dtype=np.int32)
        first_bits = np.full((n, kw.table.shape[0]), -1, dtype=np.int32)
    _episodes(q, rng, np.ascontiguousarray(start_masks, dtype=np.int64), buttons_live, kw.move,
              kw.door_of, kw.button_of, kw.table, kw.stride, kw.start, kw.goal, world.step_cap,
              qc.alpha, qc.gamma, qc.epsilon if epsilon is None else epsilon, world.step_reward,
              world.goal_reward, learn, reward, steps, success, record is not None, ind_table,
              first_step, first_bits)
    if record is None:
        return reward, steps, success
    return reward, steps, success, first_step, first_bits


@numba.njit(cache=True, nogil=True)
def _episodes(q, rng, start_masks, buttons_live, move, door_of, button_of, table, stride, start,
              goal, step_cap, alpha, gamma, epsilon, step_reward, goal_reward, learn,
              out_reward, out_steps, out_success, record, ind_table, out_first_step,
              out_first_bits):  # pragma: no cover - compiled
    for e in range(start_masks.shape[0]):
        mask = start_masks[e]
        cell = start
        if record:
            out_first_step[e, cell] = 0
            out_first_bits[e, cell] = ind_table[cell, mask]
        s = cell * stride + table[cell, mask]
        ret = 0.0
        steps = 0
        at_goal = False
        while True:
            a = choose(q, s, epsilon, rng, NO_AVOID)  # plain Q-learning
            if a < 0:
                raise FloatingPointError('a Q row holds NaN')
            cell, mask, _ = world_move(move, door_of, button_of, cell, mask, buttons_live, a)
            steps += 1
            if record and out_first_step[e, cell] < 0:
                out_first_step[e, cell] = steps
                out_first_bits[e, cell] = ind_table[cell, mask]
            at_goal = cell == goal
            r = move_reward(at_goal, step_reward, goal_reward)
            s2 = cell * stride + table[cell, mask]
            if learn:
                backup(q, s, a, r, s2, at_goal, alpha, gamma, False)
            ret += r
            s = s2
            if at_goal or steps >= step_cap:
                break
        out_reward[e] = ret
        out_steps[e] = steps
        out_success[e] = at_goal
