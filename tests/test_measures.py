"""``core/measures.py``: the common convergence measure, efficiency and per-trial convergence, and
its summary (median, never)."""

from __future__ import annotations

import numpy as np
import pytest

from prospective_repair.core import measures


def test_efficiency_and_per_trial_convergence():
    ref = np.full(300, 10.0)
    steps = np.concatenate([np.full(100, 40), np.full(200, 11)])
    success = np.ones(300, bool)
    eff = measures.efficiency(steps, success, ref)
    assert eff[0] == pytest.approx(0.25) and eff[-1] == pytest.approx(10 / 11)
    # The 100-episode moving average passes 0.8 part of the way into the second part.
    e = measures.trial_convergence(eff)
    assert 150 < e < 200
    assert (measures.moving_average(eff, 100)[e:] >= 0.8).all()
    # A failure scores 0 but moves the average by at most 1/100; one that ends a run below the
    # level means never.
    eff2 = eff.copy()
    eff2[250] = 0.0
    assert measures.trial_convergence(eff2) == e
    assert measures.trial_convergence(np.full(50, 0.5)) is None
    # Unsolvable configurations are left out of the average.
    assert np.isnan(measures.efficiency([5], [False], [np.inf]))[0]
    # A greedy episode shorter than the exploring optimum scores 1, not more: it cannot make up
    # for the episodes that missed the level.
    assert measures.efficiency([8], [True], [10.0])[0] == 1.0


def test_convergence_summary_median_and_never():
    eff = np.stack([np.concatenate([np.zeros(10), np.ones(200)]),
                    np.concatenate([np.zeros(30), np.ones(180)]),
                    np.zeros(210)])
    steps = np.full((3, 210), 7)
    cv = measures.convergence_summary(eff, steps)
    assert cv['episodes_per_trial'][2] is None and cv['converged_trials'] == 2
    assert cv['episodes']['median'] == cv['episodes_per_trial'][1]
    assert cv['agent_steps_per_trial'][0] == 7 * cv['episodes_per_trial'][0]
