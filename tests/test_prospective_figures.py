"""``core/prospective_figures.py``: Figure 6's legend sits beside the map, covering no cell of it
(issue 14), also in the figure regenerated in docs/."""

from __future__ import annotations

import subprocess

from prospective_repair.core import prospective_figures

from conftest import CURRICULUM_YAML, PYTHON, REPO_ROOT, SERIES_MAP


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


def test_the_regenerated_figure6_in_docs_is_wider_than_the_map():
    """docs/figures/figure6_compensatory_paths.png was redrawn with the legend column."""
    from PIL import Image
    with Image.open(REPO_ROOT / 'docs' / 'figures' / 'figure6_compensatory_paths.png') as im:
        w, h = im.size
    assert w > 1.2 * h
