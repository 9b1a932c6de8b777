"""prospective-sweep on real Ray: a local run and its rerun, a two-node cluster on this machine,
a worker killed mid-sweep, Ctrl-C, a killed scaling_study.sh, a failing cell. Every row is
checked against the same cell run in this process without Ray (the determinism the sweep
promises)."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import as_from_a_terminal, REPO_ROOT
from prospective_repair.cli.sweep import run_sweep
from prospective_repair.core.sweep import load_sweep, run_cell
from prospective_repair.core.sweep_store import read_table, row, SweepStore
from sweep_support import alive, cmdline, descendants, kill_all, without_wall, write_sweep

# One Ray cluster at a time: under pytest-xdist these tests all run in one worker.
pytestmark = pytest.mark.xdist_group('ray')


@pytest.fixture(scope='module')
def reference(tmp_path_factory):
    """The small sweep's rows, each cell run here in order, without Ray."""
    folder = tmp_path_factory.mktemp('reference')
    sweep = load_sweep(write_sweep(folder))
    rows = {c.key: row(c, run_cell(c)) for c in sweep.cells()}
    return folder / 'sweep.yaml', without_wall(list(rows.values()))


def sweep_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k != 'RAY_ADDRESS'}
    env['PYTHONUNBUFFERED'] = '1'
    return env


def _background_sigint() -> None:
    # What a shell's `nohup sweep &` gives: SIGINT ignored.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


SWEEP = [sys.executable, '-m', 'prospective_repair.cli.sweep']


def start(args: list[str], log_path, background: bool = False,
          command: list[str] = SWEEP) -> subprocess.Popen:
    """``command`` (prospective-sweep) with ``args``, its output to ``log_path``; SIGINT as a
    terminal leaves it, or ignored (``background``)."""
    with open(log_path, 'w', encoding='utf-8') as log:
        return subprocess.Popen([*command, *args],
                                stdout=log, stderr=subprocess.STDOUT, env=sweep_env(),
                                preexec_fn=(_background_sigint if background
                                            else as_from_a_terminal))


def wait_and_watch(p: subprocess.Popen, seen: set[int], timeout: float) -> int:
    """Wait for the sweep to end, noting every process it starts on the way."""
    deadline = time.monotonic() + timeout
    while p.poll() is None:
        seen.update(descendants(p.pid))
        if time.monotonic() > deadline:
            raise AssertionError('the sweep did not end in time')
        time.sleep(0.2)
    return p.returncode


def stop(p: subprocess.Popen, seen: set[int]) -> None:
    """End the sweep and every process it started that is still there (by pid)."""
    seen.update(descendants(p.pid))
    if p.poll() is None:
        p.kill()
        p.wait(10)
    kill_all([q for q in seen if alive(q)])


def wait_for(cond, timeout: float, what: str, p: subprocess.Popen | None = None,
             seen: set[int] | None = None) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if p is not None and seen is not None:
            seen.update(descendants(p.pid))
        if p is not None and p.poll() is not None:
            raise AssertionError(f'the sweep ended (rc {p.returncode}) before {what}')
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out waiting for {what}')
        time.sleep(0.1)


def test_a_local_sweep_writes_each_row_once_and_a_rerun_runs_nothing(tmp_path, reference):
    path, expected = reference
    out = tmp_path / 'out'
    for run in (1, 2):
        p = start([str(path), '--out', str(out), '--workers', '2', '--quiet'],
                  tmp_path / f'log{run}')
        seen: set[int] = set()
        try:
            rc = wait_and_watch(p, seen, 240)
            time.sleep(1.0)
            left = [q for q in seen if alive(q)]
        finally:
            stop(p, seen)
        text = (tmp_path / f'log{run}').read_text()
        assert rc == 0, text
        assert not left, [cmdline(q) for q in left]  # the sweep ended Ray's processes
        rows = read_table(out)
        assert without_wall(rows) == expected
        if run == 1:
            first = rows
            assert '12 cells: 0 finished before, 12 run now, 0 failed' in text
        else:
            assert rows == first  # nothing rerun: even the wall times are the first run's
            assert '12 finished before, 0 run now' in text
    doc = json.loads((out / 'cells' / 'series' / 'prospective' / 'trial_0001.json').read_text())
    assert doc['row'] == first[[(r['map'], r['method'], r['trial']) for r in first].index(
        ('series', 'prospective', 1))]
    assert doc['summary']['convergence']['trials'] == 1 and doc['pid'] > 0


def test_a_two_node_cluster_gives_the_same_rows(tmp_path, reference):
    import ray
    from ray.cluster_utils import Cluster
    path, expected = reference
    cluster = Cluster(initialize_head=True, head_node_args={
        'num_cpus': 1, 'include_dashboard': False, 'object_store_memory': 100 * 1024 ** 2})
    try:
        cluster.add_node(num_cpus=1, object_store_memory=100 * 1024 ** 2)
        cluster.wait_for_nodes()
        store = SweepStore(tmp_path / 'out', load_sweep(path))
        report = run_sweep(store, address=cluster.address, show_progress=False)
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert (report.done, report.failed, report.interrupted) == (12, 0, False)
    assert without_wall(read_table(tmp_path / 'out')) == expected
    nodes = {json.loads(f.read_text())['node'] for f in (tmp_path / 'out').rglob('trial_*.json')}
    assert len(nodes) == 2, nodes  # both nodes ran cells


def test_a_worker_killed_mid_sweep_is_retried_and_its_row_is_there_once(tmp_path, reference):
    path, expected = reference
    out = tmp_path / 'out'
    p = start([str(path), '--out', str(out), '--workers', '2', '--quiet'], tmp_path / 'log')
    seen: set[int] = set()
    try:
        def running() -> list[int]:
            return [q for q in descendants(p.pid) if cmdline(q).startswith('ray::run_cell')]
        wait_for(lambda: running(), 120, 'a cell running', p, seen)
        victim = running()[0]
        os.kill(victim, signal.SIGKILL)
        rc = wait_and_watch(p, seen, 240)
    finally:
        stop(p, seen)
    text = (tmp_path / 'log').read_text()
    assert rc == 0, text
    assert not alive(victim)
    rows = read_table(out)
    assert without_wall(rows) == expected  # each cell once, the retried one with its result


@pytest.mark.parametrize('sig, code', [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_ctrl_c_or_kill_keeps_every_finished_cell_and_ends_ray(tmp_path, reference, sig, code):
    """Ctrl-C, or ``kill PID`` of a sweep started in the background (SIGINT ignored, as
    ``nohup ... &`` leaves it), stops the sweep cleanly."""
    path, expected = reference
    by_key = {(r['map'], r['method'], r['trial']): r for r in expected}
    out = tmp_path / 'out'
    p = start([str(path), '--out', str(out), '--workers', '1'], tmp_path / 'log',
              background=sig == signal.SIGTERM)
    seen: set[int] = set()
    try:
        wait_for(lambda: (out / 'results.parquet').exists() and len(read_table(out)) >= 1,
                 120, 'a finished cell', p, seen)
        seen.update(descendants(p.pid))
        ray_pids = set(seen)
        p.send_signal(sig)
        rc = p.wait(60)
        left = [q for q in ray_pids if alive(q)]  # the sweep waits for them before it ends
    finally:
        stop(p, seen)
    text = (tmp_path / 'log').read_text()
    assert rc == code, text
    assert not left, [cmdline(q) for q in left]
    assert f'interrupted ({sig.name})' in text
    rows = read_table(out)
    assert 1 <= len(rows) < len(expected)
    for r in without_wall(rows):
        assert r == by_key[r['map'], r['method'], r['trial']]
    # the rerun finishes the rest and keeps what was there
    p = start([str(path), '--out', str(out), '--workers', '2', '--quiet'], tmp_path / 'log2')
    try:
        assert wait_and_watch(p, seen, 240) == 0
    finally:
        stop(p, seen)
    assert without_wall(read_table(out)) == expected
    assert f'{len(rows)} finished before' in (tmp_path / 'log2').read_text()


def test_a_killed_scaling_study_stops_its_sweep_and_draws_no_report(tmp_path, reference):
    """``kill PID`` of launch_scripts/scaling_study.sh reaches the sweep it runs
    (launch_scripts/lib/child.sh): the sweep stops as on Ctrl-C, keeping its finished cells,
    Ray ends with it, and the script exits 143 saying how to go on, without a report."""
    path, _ = reference
    out = tmp_path / 'out'
    p = start(['--sweep', str(path), '--out', str(out), '--workers', '1'], tmp_path / 'log',
              command=[str(REPO_ROOT / 'launch_scripts' / 'scaling_study.sh')])
    seen: set[int] = set()
    try:
        wait_for(lambda: (out / 'results.parquet').exists() and len(read_table(out)) >= 1,
                 120, 'a finished cell', p, seen)
        seen.update(descendants(p.pid))
        below = set(seen)
        p.send_signal(signal.SIGTERM)
        rc = p.wait(60)
        left = [q for q in below if alive(q)]
    finally:
        stop(p, seen)
    text = (tmp_path / 'log').read_text()
    assert rc == 143, text
    assert not left, [cmdline(q) for q in left]
    assert ('scaling_study.sh: stopped by SIGTERM; prospective-sweep ended with exit 143; '
            'rerun to resume') in text
    assert 'interrupted (SIGTERM)' in text  # the sweep's own summary line
    assert 1 <= len(read_table(out)) < 12 and not (out / 'scaling.md').exists()


def test_an_address_nothing_answers_at_is_refused_at_once(tmp_path, reference):
    path, _ = reference
    p = start([str(path), '--out', str(tmp_path / 'out'), '--address', '127.0.0.1:1'],
              tmp_path / 'log')
    seen: set[int] = set()
    try:
        rc = wait_and_watch(p, seen, 60)
    finally:
        stop(p, seen)
    text = (tmp_path / 'log').read_text()
    assert rc == 2, text
    assert '--address 127.0.0.1:1' in text and 'no Ray head answers' in text


def test_a_failing_cell_is_recorded_with_its_error_and_the_sweep_goes_on(tmp_path, reference):
    path, expected = reference
    store = SweepStore(tmp_path / 'out', load_sweep(path))
    bad = 4
    store.cells[bad] = dataclasses.replace(store.cells[bad], map=dataclasses.replace(
        store.cells[bad].map, curriculum_text='episodes: 100\nstages: 3\n'))
    report = run_sweep(store, workers=2, show_progress=False)
    assert (report.done, report.failed) == (11, 1)
    rows = read_table(tmp_path / 'out')
    assert len(rows) == 12
    failed = [r for r in rows if r['status'] != 'ok']
    assert [(r['map'], r['method'], r['trial']) for r in failed] == [store.cells[bad].key]
    assert 'ConfigError' in failed[0]['error'] and 'stages' in failed[0]['error']
    ok = [r for i, r in enumerate(without_wall(rows)) if i != bad]
    assert ok == [r for i, r in enumerate(expected) if i != bad]
