"""Figures, drawn from saved results only (one function per figure)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .measures import band95  # noqa: E402
from .results import atomic_write  # noqa: E402


def _save(fig: Figure, png: Path) -> None:
    fig.tight_layout()
    atomic_write(Path(png), lambda p: fig.savefig(p, dpi=110, format='png'))
    plt.close(fig)


def plot_curve(ax: Axes, reward: np.ndarray, label: str, color: str | None = None) -> None:
    """Mean reward per episode over trials with its 95% band (trials on axis 0)."""
    mean, half = band95(np.asarray(reward, dtype=np.float64))
    x = np.arange(1, len(mean) + 1)
    line, = ax.plot(x, mean, lw=0.8, label=label, color=color)
    ax.fill_between(x, mean - half, mean + half, color=line.get_color(), alpha=0.25, lw=0)


def learning_curve(runs: Sequence[tuple[str, np.ndarray]], png: Path, title: str,
                   stage_starts: Sequence[tuple[int, str]] = (), ylim_low: float | None = -5.0,
                   xlog: bool = False) -> None:
    """The paper's Figures 3 and 4: average cumulative reward per episode, 95% band.

    ``stage_starts`` marks (episode, stage name) with vertical lines (Figure 4). A run of one
    trial (a recorded bag) is drawn as it is: its axis says "of the episode", not "mean over
    trials".
    """
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for label, reward in runs:
        plot_curve(ax, reward, label)
    for episode, name in stage_starts:
        ax.axvline(episode, color='grey', lw=0.6, ls='--')
        ax.text(episode, 0.98, f' {name}', rotation=90, va='top', ha='left', fontsize=7,
                transform=ax.get_xaxis_transform(), color='dimgrey')
    if ylim_low is not None:
        top = max(float(np.max(np.asarray(r).mean(axis=0))) for _, r in runs)
        ax.set_ylim(ylim_low, max(1.0, top + 0.05))
    if xlog:
        ax.set_xscale('log')
    ax.set_xlabel('episode')
    trials = {np.asarray(r).shape[0] if np.ndim(r) > 1 else 1 for _, r in runs}
    ax.set_ylabel('cumulative reward of the episode' if trials == {1}
                  else 'cumulative reward (mean over trials)')
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if len(runs) > 1 or runs[0][0]:
        ax.legend(loc='lower right')
    _save(fig, png)


def learning_curve_from_npz(npz: Path, png: Path, title: str) -> None:
    with np.load(npz) as data:
        reward = data['reward']
    learning_curve([(f'{reward.shape[0]} trials', reward)], png, title)
