"""A plain textbook Q-learner: the speed baseline of ``prospective_repair.cli.bench``.

Written the way a course or a tutorial writes tabular Q-learning: an environment object whose
``step()`` returns ``(state, reward, done)``, a numpy Q table, ``np.argmax`` on every step with
random tie-breaks, epsilon-greedy exploration, and a training loop that caps the episode length.
It follows the same world rules and the same learner as ``world.GridWorld`` with ``qlearning``
(and so ``kernel._episodes``), but draws its own random numbers; no experiment uses it.
"""

from __future__ import annotations

import time

import numpy as np

from .config import QConfig, WorldConfig
from .gridmap import ACTION_DELTAS, BUTTON_CHARS, DOOR_CHARS, GridMap, N_ACTIONS, WALL


class TextbookGridEnv:
    """The grid world as an environment object. ``encoding`` is ``'xy'`` (the state is the cell)
    or ``'doors'`` (the cell and every door bit, the ``flat-full`` state)."""

    def __init__(self, gmap: GridMap, world: WorldConfig, encoding: str = 'doors',
                 buttons_live: bool = True) -> None:
        if encoding not in ('xy', 'doors'):
            raise ValueError(f'textbook encoding must be xy or doors, not {encoding!r}')
        self.grid = [list(row) for row in gmap.rows]
        self.width, self.height = gmap.width, gmap.height
        self.start = gmap.xy(gmap.start)
        self.goal = gmap.xy(gmap.goal)
        self.doors = {}  # (x, y) -> door index
        self.buttons = {}  # (x, y) -> index of the door it toggles
        for y, row in enumerate(gmap.rows):
            for x, ch in enumerate(row):
                if ch in DOOR_CHARS:
                    self.doors[(x, y)] = gmap.door_labels.index(ch)
                elif ch in BUTTON_CHARS:
                    self.buttons[(x, y)] = gmap.door_labels.index(
                        DOOR_CHARS[BUTTON_CHARS.index(ch)])
        self.n_doors = gmap.n_doors
        self.n_masks = 2 ** self.n_doors if encoding == 'doors' else 1
        self.n_states = self.width * self.height * self.n_masks
        self.encoding = encoding
        self.buttons_live = buttons_live
        self.step_reward = world.step_reward
        self.goal_reward = world.goal_reward
        self.pos = self.start
        self.closed = 0

    def state(self) -> int:
        x, y = self.pos
        s = y * self.width + x
        if self.encoding == 'doors':
            s = s * self.n_masks + self.closed
        return s

    def reset(self, closed_mask: int = 0) -> int:
        self.pos = self.start
        self.closed = closed_mask
        return self.state()

    def step(self, action: int) -> tuple[int, float, bool]:
        x, y = self.pos
        dx, dy = ACTION_DELTAS[action]
        nx, ny = x + dx, y + dy
        blocked = not (0 <= nx < self.width and 0 <= ny < self.height) \
            or self.grid[ny][nx] == WALL
        if not blocked and (nx, ny) in self.doors:
            blocked = (self.closed >> self.doors[(nx, ny)]) & 1 == 1
        if not blocked:
            self.pos = (nx, ny)
            if self.buttons_live and self.pos in self.buttons:
                self.closed ^= 1 << self.buttons[self.pos]
        reward = self.step_reward
        done = self.pos == self.goal
        if done:
            reward += self.goal_reward
        return self.state(), reward, done


class TextbookQLearner:
    """Epsilon-greedy tabular Q-learning on a numpy table."""

    def __init__(self, n_states: int, cfg: QConfig, rng: np.random.Generator) -> None:
        self.q = cfg.q_init_scale * rng.random((n_states, N_ACTIONS))
        self.alpha, self.gamma, self.epsilon = cfg.alpha, cfg.gamma, cfg.epsilon
        self.rng = rng

    def act(self, s: int) -> int:
        if self.rng.random() < self.epsilon:
            return int(self.rng.integers(N_ACTIONS))
        row = self.q[s]
        a = int(np.argmax(row))
        ties = np.flatnonzero(row == row[a])
        if len(ties) > 1:
            a = int(self.rng.choice(ties))
        return a

    def learn(self, s: int, a: int, r: float, s2: int, done: bool) -> None:
        target = r if done else r + self.gamma * np.max(self.q[s2])
        self.q[s, a] += self.alpha * (target - self.q[s, a])


def run_episode(env: TextbookGridEnv, agent: TextbookQLearner, closed_mask: int,
                max_steps: int) -> tuple[float, int, bool]:
    """One learning episode; returns (return, steps, reached the goal)."""
    s = env.reset(closed_mask)
    total = 0.0
    for t in range(max_steps):
        a = agent.act(s)
        s2, r, done = env.step(a)
        agent.learn(s, a, r, s2, done)
        total += r
        s = s2
        if done:
            return total, t + 1, True
    return total, max_steps, False


def train(gmap: GridMap, world: WorldConfig, qc: QConfig, encoding: str, buttons_live: bool,
          start_masks: np.ndarray, seed: int, min_seconds: float | None = None) -> dict:
    """Fresh Q, then one episode per start mask (or until ``min_seconds`` have passed)."""
    rng = np.random.default_rng(seed)
    env = TextbookGridEnv(gmap, world, encoding, buttons_live)
    agent = TextbookQLearner(env.n_states, qc, rng)
    steps = episodes = 0
    t0 = time.perf_counter()
    for mask in start_masks:
        _, n, _ = run_episode(env, agent, int(mask), world.step_cap)
        steps += n
        episodes += 1
        if min_seconds is not None and time.perf_counter() - t0 >= min_seconds:
            break
    seconds = time.perf_counter() - t0
    return {'steps': steps, 'episodes': episodes, 'seconds': seconds, 'q': agent.q}
