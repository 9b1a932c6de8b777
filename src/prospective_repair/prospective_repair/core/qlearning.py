"""Tabular epsilon-greedy Q-learning, the plain reference step.

The random numbers are drawn in a fixed order that the compiled kernel repeats exactly:

1. ``u = rng.random()``; if ``u < epsilon`` the action is ``int(rng.random() * 4)``;
2. otherwise the greedy action; when several actions tie for the maximum, the tie is broken by
   ``ties[int(rng.random() * len(ties))]``.
"""

from __future__ import annotations

import numpy as np

from .config import QConfig
from .gridmap import N_ACTIONS


def init_q(n_states: int, cfg: QConfig, rng: np.random.Generator) -> np.ndarray:
    """Q initialised with small random values (the paper), drawn from the agent's stream."""
    return cfg.q_init_scale * rng.random((n_states, N_ACTIONS))


def greedy_action(q_row: np.ndarray, rng: np.random.Generator) -> int:
    """Argmax with random tie-breaks (draws a number only when there is a tie)."""
    values = q_row.tolist()
    best = max(values)
    if best != best:
        raise FloatingPointError(f'Q row {values} holds NaN')
    if values.count(best) == 1:
        return values.index(best)
    ties = [a for a, v in enumerate(values) if v == best]
    return ties[int(rng.random() * len(ties))]


def epsilon_greedy(q_row: np.ndarray, epsilon: float, rng: np.random.Generator) -> int:
    if rng.random() < epsilon:
        return int(rng.random() * N_ACTIONS)
    return greedy_action(q_row, rng)


def q_update(q: np.ndarray, s: int, a: int, r: float, s2: int, terminal: bool,
             cfg: QConfig) -> None:
    """One Q-learning backup; no bootstrap from a terminal state (a capped episode bootstraps)."""
    # Python floats on the row's values: the same IEEE arithmetic as numpy's scalars, without
    # numpy's per-call overhead (this runs once per step in the learner node).
    target = r if terminal else r + cfg.gamma * max(q[s2].tolist())
    old = q.item(s, a)
    q[s, a] = old + cfg.alpha * (target - old)


def q_raise(q: np.ndarray, s: int, a: int, r: float, s2: int, terminal: bool,
            cfg: QConfig) -> None:
    """The same backup, kept only where it raises the value: a policy that assumes every door
    open learns better ways (a way back from a button) but no closed door it knows nothing of
    lowers what it knows (SPEC P10)."""
    target = r if terminal else r + cfg.gamma * max(q[s2].tolist())
    old = q.item(s, a)
    new = old + cfg.alpha * (target - old)
    if new > old:
        q[s, a] = new


class QLearner:
    """A Q-table and its exploration stream; ``act`` then ``learn`` once per step."""

    def __init__(self, n_states: int, cfg: QConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.q = init_q(n_states, cfg, rng)

    def act(self, s: int, epsilon: float | None = None) -> int:
        return epsilon_greedy(self.q[s], self.cfg.epsilon if epsilon is None else epsilon,
                              self.rng)

    def learn(self, s: int, a: int, r: float, s2: int, terminal: bool) -> None:
        q_update(self.q, s, a, r, s2, terminal, self.cfg)
