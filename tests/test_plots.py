"""``core/plots.py``: the learning curve of one run (a recorded bag) says "of the episode", not
"mean over trials" (issue 14)."""

from __future__ import annotations

import numpy as np

from prospective_repair.bag import analyze
from prospective_repair.core import plots

from conftest import REPO_ROOT


SAMPLE = REPO_ROOT / 'bags' / 'sample_small.mcap'


def test_one_run_is_not_labelled_a_mean_over_trials(tmp_path, captured):
    rng = np.random.default_rng(0)
    plots.learning_curve([('one run', rng.random((1, 50)))], tmp_path / 'a.png', 'one')
    assert captured[-1].axes[0].get_ylabel() == 'cumulative reward of the episode'
    plots.learning_curve([('a', rng.random((1, 50))), ('b', rng.random((1, 50)))],
                         tmp_path / 'b.png', 'two bags')
    assert captured[-1].axes[0].get_ylabel() == 'cumulative reward of the episode'
    plots.learning_curve([('5 trials', rng.random((5, 50)))], tmp_path / 'c.png', 'batch')
    assert captured[-1].axes[0].get_ylabel() == 'cumulative reward (mean over trials)'
    # The bag's curve, as prospective-analyze draws it.
    analyze.write_curve([analyze.read_run(SAMPLE)], tmp_path / 'bag.png')
    assert captured[-1].axes[0].get_ylabel() == 'cumulative reward of the episode'
