"""The grid world: dynamics, indicators, rewards, and the split between percepts and hidden state.

``GridWorld.step`` moves with ``rules.world_move``, the one compiled move rule that the flat
kernel, the schema executor and the simulator node's lane also use; ``reference_step`` is the same
rule in plain Python, the tests' oracle.

What a learner may see is a ``Percept`` (SPEC section 2): its (x, y), the indicator bits of its
cell, the reward, episode start and end, whether the move was blocked, and the reading of the one
indicator it asked to watch. Everything else (door states, which door an indicator shows, where
doors and buttons are) lives in ``HiddenState`` and is never handed to a learner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import WorldConfig
from .gridmap import GridMap, N_ACTIONS
from .rules import move_reward_py, world_move_py


@dataclass(frozen=True, slots=True)
class Watch:
    """An indicator the learner keeps in view: cell (x, y) and bit index 0..k-1 (SPEC P1)."""

    x: int
    y: int
    bit: int


@dataclass(frozen=True, slots=True)
class Percept:
    """Everything a learner may observe after a reset or a step. Nothing hidden is in here."""

    x: int
    y: int
    indicators: tuple[int, ...]  # the current cell's indicator bits, 1 = that door is closed
    reward: float  # reward of the last step (0.0 after a reset)
    episode_start: bool  # True right after a reset
    episode_end: bool  # True when the goal was reached or the step cap was hit
    reached_goal: bool  # True when the episode ended at the goal
    bumped: bool  # True when the last move was blocked by a wall or a closed door
    watched: int  # reading of the watched indicator, -1 when nothing is watched
    episode: int  # episode counter, from 0
    step: int  # steps taken in this episode


@dataclass(slots=True)
class HiddenState:
    """The simulator's private state. Only the simulator, the oracle and flat-full read it."""

    cell: int
    closed_mask: int  # bit k set = door index k is closed
    buttons_live: bool
    step: int = 0
    episode: int = -1
    done: bool = True


def draw_indicators(gmap: GridMap, rng: np.random.Generator, per_cell: int) -> np.ndarray:
    """Each cell's indicator doors: ``per_cell`` of the map's doors, without replacement, in
    random order, drawn once per trial. Returns int8[n_cells, k], k = min(per_cell, n_doors)."""
    k = min(per_cell, gmap.n_doors)
    if k == 0:
        return np.zeros((gmap.n_cells, 0), dtype=np.int8)
    keys = rng.random((gmap.n_cells, gmap.n_doors))
    return np.argsort(keys, axis=1, kind='stable')[:, :k].astype(np.int8)


def indicator_bits(indicator_doors: np.ndarray, cell: int, closed_mask: int) -> tuple[int, ...]:
    """The indicator bits a cell shows under a door configuration."""
    return tuple((closed_mask >> int(d)) & 1 for d in indicator_doors[cell])


_BITS_CACHE_MAX = 100_000  # (cell, door mask) -> indicator bits entries kept by a GridWorld


class GridWorld:
    """One trial's world. ``reset`` starts an episode with a door configuration; ``step`` moves."""

    def __init__(self, gmap: GridMap, indicator_doors: np.ndarray, cfg: WorldConfig) -> None:
        self.map = gmap
        self.indicator_doors = indicator_doors
        self.cfg = cfg
        self._hidden = HiddenState(cell=gmap.start, closed_mask=0, buttons_live=False)
        # The map's tables as the move rule reads them, and each cell's indicator bits per door
        # mask as they are first needed (read without numpy's per-call overhead: the simulator
        # node steps once per message).
        self._move = np.ascontiguousarray(gmap.move, dtype=np.int64).ravel()
        self._door_of = np.asarray(gmap.door_of, dtype=np.int64)
        self._button_of = np.asarray(gmap.button_of, dtype=np.int64)
        self._xy = [gmap.xy(c) for c in range(gmap.n_cells)]
        self._cell_doors = [tuple(int(d) for d in row) for row in indicator_doors]
        self._bits: dict[tuple[int, int], tuple[int, ...]] = {}

    @property
    def n_indicators(self) -> int:
        return self.indicator_doors.shape[1]

    def hidden_state(self) -> HiddenState:
        """The hidden state, for the simulator's own use, the oracle and the flat-full baseline."""
        return self._hidden

    def reset(self, closed_mask: int, buttons_live: bool) -> Percept:
        if not 0 <= closed_mask < (1 << self.map.n_doors):
            raise ValueError(f'door mask {closed_mask} out of range for {self.map.n_doors} doors')
        h = self._hidden
        h.cell, h.closed_mask, h.buttons_live = self.map.start, closed_mask, buttons_live
        h.step, h.done = 0, False
        h.episode += 1
        return self._percept(0.0, bumped=False, watch=None, start=True)

    def step(self, action: int, watch: Watch | None = None) -> Percept:
        h = self._hidden
        if h.done:
            raise RuntimeError('step() called on a finished episode; call reset() first')
        if not 0 <= action < N_ACTIONS:
            raise ValueError(f'action {action} out of range 0..{N_ACTIONS - 1}')
        nxt, mask, bumped = world_move_py(self._move, self._door_of, self._button_of, h.cell,
                                          h.closed_mask, h.buttons_live, action)
        h.cell, h.closed_mask = nxt, mask
        h.step += 1
        return self.moved(bumped, watch)

    def moved(self, bumped: bool, watch: Watch | None) -> Percept:
        """The percept after a move (``step``'s, or the last of the moves the batch executor
        made on this world's hidden state, ``prospective.run_plain``), which ``bumped`` or
        not: its reward, and whether the episode ended."""
        h = self._hidden
        cfg = self.cfg
        at_goal = h.cell == self.map.goal
        h.done = at_goal or h.step >= cfg.step_cap
        return self._percept(move_reward_py(at_goal, cfg.step_reward, cfg.goal_reward), bumped,
                             watch, False)

    def read_indicator(self, watch: Watch) -> int:
        """The current reading of a watched indicator (SPEC P1: one bit the robot already saw)."""
        if not (0 <= watch.x < self.map.width and 0 <= watch.y < self.map.height
                and 0 <= watch.bit < self.n_indicators):
            raise ValueError(f'watch {watch} is outside the map or its indicator bits')
        door = self._cell_doors[self.map.cell(watch.x, watch.y)][watch.bit]
        return (self._hidden.closed_mask >> door) & 1

    def _percept(self, reward: float, bumped: bool, watch: Watch | None, start: bool) -> Percept:
        h = self._hidden
        cell, mask = h.cell, h.closed_mask
        x, y = self._xy[cell]
        bits = self._bits.get((cell, mask))
        if bits is None:
            if len(self._bits) >= _BITS_CACHE_MAX:  # many doors: keep the cache bounded
                self._bits.clear()
            bits = self._bits[cell, mask] = tuple((mask >> d) & 1 for d in self._cell_doors[cell])
        return Percept(x, y, bits, reward, start, h.done, h.done and cell == self.map.goal,
                       bumped, -1 if watch is None else self.read_indicator(watch), h.episode,
                       h.step)


def reference_step(gmap: GridMap, cell: int, mask: int, buttons_live: bool,
                   action: int) -> tuple[int, int, bool]:
    """``rules.world_move`` in plain Python, for the tests: (next cell, door mask, bumped). A
    closed door blocks; entering a button's cell (while buttons are live) toggles its door."""
    nxt = int(gmap.move[cell, action])
    door = int(gmap.door_of[nxt])
    if door >= 0 and (mask >> door) & 1:
        nxt = cell
    bumped = nxt == cell
    if not bumped and buttons_live and gmap.button_of[nxt] >= 0:
        mask ^= 1 << int(gmap.button_of[nxt])
    return nxt, mask, bumped
