"""``cli/bench_ros.py``: both sides measured in one configuration; an unknown configuration
refused (speed itself is ``launch_scripts/bench_ros.sh``'s job)."""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from conftest import PYTHON, REPO_ROOT


# -- the bench itself -----------------------------------------------------------------------------
def test_bench_ros_measures_both_sides_in_one_configuration(tmp_path):
    """A short bench_ros run: one JSON object with both measurements, the like-for-like ratio,
    the CPU split per process and main thread, and the targets judged on the headline."""
    r = subprocess.run([PYTHON, '-m', 'prospective_repair.cli.bench_ros', '--steps', '1500',
                        '--repeats', '1', '--configs', 'pinned', '--timeout', '90'],
                       capture_output=True, text=True, timeout=300, cwd=REPO_ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    res = out['configs']['pinned']
    assert out['headline_config'] == 'pinned' and set(out['configs']) == {'pinned'}
    assert res['pinned_to_cpu'] == min(os.sched_getaffinity(0))
    assert res['fastdds_profile'].endswith('config/fastdds_profile.xml')
    assert res['compiled_steps'] is True
    steps, trips = res['sim_learner_steps_per_s'], res['pingpong_round_trips_per_s']
    assert steps > 0 and trips > 0
    assert res['ratio_to_pingpong'] == pytest.approx(steps / trips, rel=0.01)
    assert res['ratio_of_best_repeats'] == res['ratio_to_pingpong']  # one repeat: the same
    cpu = res['cpu_us_per_step']
    assert res['failed_repeats'] == {'pingpong': 0, 'sim_learner': 0, 'later_stage': 0}
    assert out['lanes_compile_s'] >= 0  # compiled before any measurement, outside its timeout
    # the later stage: the learner resumed with contingencies, its lane making most steps
    assert res['later_stage_steps_per_s'] > 0
    assert cpu['later_stage']['learner_compiled_share'] > 0.5
    for side, keys in (('pingpong', ('ping', 'pong')), ('sim_learner', ('sim', 'learner'))):
        for k in keys:
            whole, main = cpu[side][f'{k}_process'], cpu[side][f'{k}_main_thread']
            assert 0 < main <= whole * 1.05, (side, k, cpu)
    assert out['met']['steps_per_s'] == (steps >= 4999.5)  # judged before rounding


def test_bench_ros_refuses_an_unknown_configuration():
    r = subprocess.run([PYTHON, '-m', 'prospective_repair.cli.bench_ros', '--configs', 'fast'],
                       capture_output=True, text=True, timeout=60, cwd=REPO_ROOT)
    assert r.returncode == 2 and 'unknown fast' in r.stderr
