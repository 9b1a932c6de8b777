"""The measures of SPEC section 5: learning curves, episodes to convergence, final performance.

Two readings of convergence:

- ``episodes_to_convergence`` (the first reading): when the trial-averaged reward curve settles
  near its own final value. Each method is measured against itself, and a mean curve of a few
  trials is too noisy for its tolerance.
- ``efficiency`` and ``trial_convergence`` (the headline): every episode is scored against the
  best any learner exploring the same way could do in that episode's door configuration (the
  optimal policy with the same epsilon, ``oracle.exploring_optimal_steps``): efficiency =
  that expectation / the episode's steps, 0 for a failed episode. A trial has converged at the
  first episode after which the moving average of its efficiency stays at or above one level,
  the same for every method and map (``EFFICIENCY_LEVEL``). Measured per trial, it is reported
  as a median with its spread, so it holds at small trial counts.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

CONVERGENCE_WINDOW = 100
CONVERGENCE_TOLERANCE = 0.05
FINAL_FRACTION = 0.1
# A trial has converged once its moving-average efficiency stays at or above this: on average at
# most 25% more steps than the optimal policy would need with the same exploration.
EFFICIENCY_LEVEL = 0.8
EFFICIENCY_WINDOW = 100


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average; entry i averages x[i - window + 1 .. i] (shorter at the start)."""
    c = np.cumsum(np.insert(np.asarray(x, dtype=np.float64), 0, 0.0))
    i = np.arange(1, len(x) + 1)
    lo = np.maximum(0, i - window)
    return (c[i] - c[lo]) / (i - lo)


def episodes_to_convergence(mean_reward: np.ndarray, window: int = CONVERGENCE_WINDOW,
                            tolerance: float = CONVERGENCE_TOLERANCE) -> int:
    """The first episode (1-based count) after which the moving average of the trial-averaged
    reward stays within ``tolerance`` of its final value (the mean of the last 10% of episodes)
    for the rest of the run. Returns the run's length if it never settles before the end."""
    n = len(mean_reward)
    if n == 0:
        return 0
    final = final_value(mean_reward)
    ma = moving_average(mean_reward, window)
    outside = np.nonzero(np.abs(ma - final) > tolerance)[0]
    return 0 if len(outside) == 0 else int(outside[-1]) + 1


def final_value(curve: np.ndarray) -> float:
    """The mean over the last 10% of a curve's episodes (its "final value", SPEC section 5)."""
    n = len(curve)
    return float(np.mean(curve[-max(1, int(round(n * FINAL_FRACTION))):])) if n else 0.0


def band95(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean over trials (axis 0) and the half-width of its 95% confidence band."""
    mean = x.mean(axis=0)
    if x.shape[0] < 2:
        return mean, np.zeros_like(mean)
    return mean, 1.96 * x.std(axis=0, ddof=1) / np.sqrt(x.shape[0])


@dataclass(frozen=True)
class Performance:
    """Final performance of a policy over a set of evaluation episodes."""

    episodes: int
    success_rate: float
    # The rest are over successful episodes only, None when there is none.
    mean_steps: float | None
    mean_optimal_steps: float | None
    mean_steps_over_optimum: float | None  # mean_steps / mean_optimal_steps
    mean_excess_steps: float | None  # mean of (steps - optimum)

    def to_dict(self) -> dict:
        return asdict(self)


def performance(steps: np.ndarray, success: np.ndarray, optimum: np.ndarray) -> Performance:
    steps, success, optimum = (np.asarray(a).ravel() for a in (steps, success, optimum))
    ok = success.astype(bool)
    if not ok.any():
        return Performance(len(steps), 0.0, None, None, None, None)
    s, o = steps[ok].astype(np.float64), optimum[ok].astype(np.float64)
    return Performance(episodes=int(len(steps)), success_rate=float(ok.mean()),
                       mean_steps=float(s.mean()), mean_optimal_steps=float(o.mean()),
                       mean_steps_over_optimum=float(s.mean() / o.mean()),
                       mean_excess_steps=float((s - o).mean()))


def efficiency(steps: np.ndarray, success: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per episode: the reference steps (the exploring optimum of its configuration) over the
    steps taken, at most 1; 0 for a failed episode, NaN where the configuration has no solution."""
    steps = np.asarray(steps, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    # Capped at 1: a greedy episode (a check, a probe) may beat the exploring optimum, and must
    # not make up for the episodes that missed it.
    out = np.where(np.asarray(success, dtype=bool),
                   np.minimum(ref / np.maximum(steps, 1.0), 1.0), 0.0)
    return np.where(np.isfinite(ref), out, np.nan)


def trial_convergence(eff: np.ndarray, level: float = EFFICIENCY_LEVEL,
                      window: int = EFFICIENCY_WINDOW) -> int | None:
    """The first episode (1-based count) after which the trailing moving average of one
    trial's efficiency stays at or above ``level`` to the end of the run (episodes without a
    solution are left out of the average); None if it ends below."""
    eff = np.asarray(eff, dtype=np.float64)
    n = len(eff)
    if n == 0:
        return None
    ok = ~np.isnan(eff)
    c = np.cumsum(np.insert(np.where(ok, eff, 0.0), 0, 0.0))
    k = np.cumsum(np.insert(ok.astype(np.float64), 0, 0.0))
    i = np.arange(1, n + 1)
    lo = np.maximum(0, i - window)
    count = k[i] - k[lo]
    ma = np.where(count > 0, (c[i] - c[lo]) / np.maximum(count, 1), np.inf)
    below = np.nonzero(ma < level)[0]
    if len(below) == 0:
        return 0
    if below[-1] == n - 1:
        return None
    return int(below[-1]) + 1


def quantiles(values: list[int | None]) -> dict:
    """The quartiles and median of per-trial convergence values, None counting as later than
    any number (a trial that never converged); a quantile that falls on one is None: never."""
    x = np.array([np.inf if v is None else v for v in values], dtype=np.float64)
    q = np.quantile(x, [0.25, 0.5, 0.75], method='lower') if len(x) else [np.inf] * 3
    return {name: (None if not np.isfinite(v) else int(v))
            for name, v in zip(('q25', 'median', 'q75'), q)}


def convergence_summary(eff: np.ndarray, steps: np.ndarray, level: float = EFFICIENCY_LEVEL,
                        window: int = EFFICIENCY_WINDOW) -> dict:
    """Per-trial convergence (arrays trials x episodes): the episodes and agent steps to it in
    every trial, and their median and quartiles over the trials (a trial that never converged
    counts as later than any that did; a median that falls on one is None: never)."""
    per = [trial_convergence(e, level, window) for e in eff]
    agent = [None if e is None else int(np.asarray(s[:e], dtype=np.int64).sum())
             for e, s in zip(per, steps)]
    return {'measure': 'efficiency against the exploring optimum', 'level': level,
            'window': window, 'trials': len(per),
            'converged_trials': int(sum(e is not None for e in per)),
            'episodes': quantiles(per), 'agent_steps': quantiles(agent),
            'episodes_per_trial': per, 'agent_steps_per_trial': agent}
