"""Two figure fixes of issue 14: Figure 6's legend sits beside the map, covering no cell of it;
the learning curve of one run (a recorded bag) says "of the episode", not "mean over trials"."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from prospective_repair.bag import analyze
from prospective_repair.core import plots, prospective_figures

from conftest import PYTHON, REPO_ROOT
from test_prospective import CURRICULUM_YAML, SERIES_MAP

SAMPLE = REPO_ROOT / 'bags' / 'sample_small.mcap'


@pytest.fixture
def captured(monkeypatch) -> list:
    """The figures the plotting code would save, kept open for inspection."""
    figs = []

    def keep(fig, png):
        fig.canvas.draw()
        figs.append(fig)

    monkeypatch.setattr(plots, '_save', keep)
    monkeypatch.setattr(prospective_figures, '_save', keep)
    return figs


def test_figure6_legend_covers_no_part_of_the_map(tmp_path, captured):
    (tmp_path / 'series.txt').write_text(SERIES_MAP, encoding='utf-8')
    (tmp_path / 'small.yaml').write_text(CURRICULUM_YAML, encoding='utf-8')
    out = tmp_path / 'out'
    run = subprocess.run([PYTHON, '-m', 'prospective_repair.cli.experiment', '--method',
                          'prospective', '--map', str(tmp_path / 'series.txt'), '--curriculum',
                          str(tmp_path / 'small.yaml'), '--trials', '1', '--out', str(out),
                          '--quiet'], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    prospective_figures.figure6(out, tmp_path / 'series.txt', tmp_path / 'f6.png')
    fig = captured[-1]
    map_ax = fig.axes[0]
    legends = [leg for ax in fig.axes for leg in [ax.get_legend()] if leg is not None]
    assert len(legends) == 1 and map_ax.get_legend() is None
    renderer = fig.canvas.get_renderer()
    box, area = legends[0].get_window_extent(renderer), map_ax.get_window_extent(renderer)
    assert not box.overlaps(area), (box, area)
    assert any('(chosen)' in t.get_text() for t in legends[0].get_texts())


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


def test_the_regenerated_figure6_in_docs_is_wider_than_the_map():
    """docs/figures/figure6_compensatory_paths.png was redrawn with the legend column."""
    from PIL import Image
    with Image.open(REPO_ROOT / 'docs' / 'figures' / 'figure6_compensatory_paths.png') as im:
        w, h = im.size
    assert w > 1.2 * h
