"""``cli/bench.py``: the bench's measurement functions with a tiny budget: the report's keys and
positive numbers (no timing assertions), the open grid map, the C loop's tables."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from prospective_repair.cli import bench
from prospective_repair.core import oracle
from prospective_repair.core.config import LearningConfig


def positive(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and x > 0


@pytest.fixture(scope='module')
def report():
    r = bench.run_bench(min_seconds=0.05, episodes=40, experiment_trials=2,
                        experiment_episodes=20, progress=False)
    json.dumps(r, allow_nan=False)  # what main prints must be plain JSON
    return r


def test_report_has_every_measurement(report):
    assert {'machine', 'single_core', 'c_loop', 'open_grid', 'paper_flat_full', 'experiment',
            'targets', 'meets_targets'} <= report.keys()
    assert report['open_grid']['states'] == 900
    assert report['paper_flat_full']['states'] == 57600
    have_gcc = shutil.which('gcc') is not None
    for name in ('open_grid', 'paper_flat_full'):
        r = report[name]
        for key in ('kernel_steps_per_s', 'textbook_steps_per_s', 'kernel_over_textbook'):
            assert positive(r[key]), (name, key, r[key])
        for part in ('kernel', 'textbook', 'kernel_same_episodes_as_textbook'):
            assert positive(r[part]['steps']) and positive(r[part]['seconds'])
        assert r['kernel']['episodes_per_rep'] == 40 and r['kernel']['reps'] >= 1
        assert r['kernel_same_episodes_as_textbook']['episodes_per_rep'] == \
            r['textbook']['episodes']
        if have_gcc:
            for key in ('c_steps_per_s', 'kernel_over_c', 'c_pcg64_steps_per_s'):
                assert positive(r[key]), (name, key, r[key])
            assert r['c']['reps'] >= 1 and r['c']['rng'] == 'xorshift64*'
        else:
            assert r['c_steps_per_s'] is None and r['kernel_over_c'] is None


def test_experiment_part(report):
    ex = report['experiment']
    assert ex['trials'] == 2 and ex['episodes'] == 20
    for key in ('wall_s', 'compute_wall_s', 'agent_steps', 'steps_per_s'):
        assert positive(ex[key]), key
    assert ex['extrapolated'] is True and positive(ex['wall_s_100_trials_extrapolated'])
    assert report['meets_targets']['experiment_wall_s'] is None  # 2 trials say nothing


def test_open_grid_map():
    g = bench.open_grid_map()
    assert (g.width, g.height, g.n_doors) == (30, 30, 0)
    assert g.xy(g.start) == (1, 1) and g.xy(g.goal) == (28, 28)
    assert g.passable.sum() == 28 * 28
    assert oracle.optimal_steps(g).tolist() == [54]


def test_c_loop_tables_round_trip(tmp_path, paper_map):
    cfg = LearningConfig()
    wl = bench.make_workloads(paper_map, cfg, 7, 0)[1]
    path = tmp_path / 't.bin'
    bench.write_tables(path, wl, cfg)
    raw = path.read_bytes()
    header = np.frombuffer(raw[:64], dtype='<i8')
    assert header.tolist() == [900, 64, 64, paper_map.start, paper_map.goal, 2000, 7, 1]
    n = 64 + 48 + 900 * 4 * 4 + 900 * 8 * 2 + 900 * 64 * 4 + 7 * 8
    assert len(raw) == n
