"""Explicit randomness: one independent ``numpy.random.Generator`` per trial and per purpose.

A trial's streams depend only on (seed, trial index), never on how many trials or workers run,
so trial 7 of a 100-trial run equals trial 7 of a 10-trial run. The world, the door draws and the
agent get separate streams, so the simulator, the teacher and the learner can live in separate
processes (the ROS nodes) and still reproduce an in-process run exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LAYOUT, DOORS, AGENT, EVALUATION = range(4)


def stream(seed: int, trial: int, purpose: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(trial, purpose)))


@dataclass
class TrialStreams:
    """The random streams of one trial."""

    layout: np.random.Generator  # indicator layout (simulator)
    doors: np.random.Generator  # door configurations of random-stage episodes (teacher)
    agent: np.random.Generator  # Q initialisation and exploration (learner)
    evaluation: np.random.Generator  # final evaluation only

    @classmethod
    def make(cls, seed: int, trial: int) -> TrialStreams:
        return cls(*(stream(seed, trial, p) for p in (LAYOUT, DOORS, AGENT, EVALUATION)))


def random_door_masks(rng: np.random.Generator, n_episodes: int, n_doors: int,
                      p_closed: float = 0.5) -> np.ndarray:
    """Start configurations of random-stage episodes: each door closed with ``p_closed``.

    Row by row, this draws the same numbers as ``n_episodes`` calls of ``random_door_mask``.
    """
    closed = rng.random((n_episodes, n_doors)) < p_closed
    return (closed * (1 << np.arange(n_doors))).sum(axis=1).astype(np.int64)


def random_door_mask(rng: np.random.Generator, n_doors: int, p_closed: float = 0.5) -> int:
    return int(random_door_masks(rng, 1, n_doors, p_closed)[0])
