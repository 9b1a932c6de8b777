"""The measures of SPEC section 5: learning curves, episodes to convergence, final performance."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

CONVERGENCE_WINDOW = 100
CONVERGENCE_TOLERANCE = 0.05
FINAL_FRACTION = 0.1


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
