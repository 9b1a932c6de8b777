"""Smoke runs of ``prospective-experiment`` with a tiny budget, as a user runs it (a subprocess of
the venv's Python): what it writes, reproducibility, and how it refuses bad inputs."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
import signal
import subprocess
import time

import numpy as np
import psutil
import pytest

from prospective_repair.cli import experiment as cli

from conftest import as_from_a_terminal, DOOR_MAP, PAPER_MAP, PYTHON, REPO_ROOT

SUMMARY_KEYS = {'method', 'map', 'trials', 'episodes', 'seed', 'episode_cap',
                'episodes_to_convergence', 'final_mean_reward', 'final_evaluation',
                'agent_steps', 'wall_s', 'steps_per_s', 'convergence'}


def cli_command(*args: str | Path) -> list[str]:
    return [PYTHON, '-m', 'prospective_repair.cli.experiment', *map(str, args)]


def run_cli(*args: str | Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(cli_command(*args), capture_output=True, text=True, timeout=timeout,
                          cwd=REPO_ROOT)


SMALL = ('--method', 'flat-full', '--trials', '2', '--episodes', '50', '--quiet')


@pytest.fixture(scope='module')
def runs(tmp_path_factory) -> dict[str, Path]:
    """Three runs of the same tiny experiment: two on 2 workers, one on 1."""
    base = tmp_path_factory.mktemp('cli')
    out, procs = {}, {}
    # Started together: most of each run is interpreter start-up, which overlaps well.
    for name, workers in (('a', '2'), ('b', '2'), ('w1', '1')):
        out[name] = base / name
        procs[name] = subprocess.Popen(cli_command(*SMALL, '--workers', workers, '--out',
                                                   out[name]),
                                       stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                       text=True, cwd=REPO_ROOT)
    for name, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 0, stderr
        out[name + '_stdout'] = stdout
    return out


def test_writes_curves_summary_and_plot(runs, cfg):
    out = runs['a']
    assert sorted(p.name for p in out.iterdir()) == ['curves.npz', 'learning_curve.png',
                                                      'summary.json']
    with np.load(out / 'curves.npz') as data:
        assert sorted(data.files) == ['buttons_live', 'mask', 'reward', 'steps', 'success']
        reward, steps, success = data['reward'], data['steps'], data['success']
        mask, live = data['mask'], data['buttons_live']
    # The random stage: every door configuration of the paper map's 6 doors, buttons live.
    assert live.all() and mask.min() >= 0 and mask.max() < 64 and len(np.unique(mask)) > 20
    assert reward.shape == steps.shape == success.shape == (2, 50)
    assert reward.dtype == np.float64 and success.dtype == np.bool_
    assert np.issubdtype(steps.dtype, np.integer)
    # Each episode either reached the goal or hit the step cap, and its reward says so.
    assert ((steps == cfg.world.step_cap) | success).all()
    assert (steps >= 54).all()
    np.testing.assert_allclose(
        reward, cfg.world.step_reward * steps + cfg.world.goal_reward * success, atol=1e-9)
    assert (out / 'learning_curve.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert 'results in' in runs['a_stdout']


def test_summary_keys_and_values(runs, cfg):
    s = json.loads((runs['a'] / 'summary.json').read_text())
    assert SUMMARY_KEYS <= s.keys()
    assert s['method'] == 'flat-full'
    assert Path(s['map']).resolve() == PAPER_MAP.resolve()
    assert (s['trials'], s['episodes'], s['seed']) == (2, 50, 0)
    assert s['episode_cap'] == cfg.world.step_cap
    with np.load(runs['a'] / 'curves.npz') as data:
        steps, reward = data['steps'], data['reward']
    assert s['agent_steps'] == int(steps.sum())
    assert 1 <= s['episodes_to_convergence'] <= 50 or s['episodes_to_convergence'] == 0
    assert s['final_mean_reward'] == pytest.approx(reward.mean(axis=0)[-5:].mean())
    assert s['wall_s'] > 0 and s['steps_per_s'] > 0
    assert s['steps_per_s'] == pytest.approx(s['agent_steps'] / s['wall_s'], rel=0.01)
    ev = s['final_evaluation']
    assert ev['door_configurations'] == 64 and ev['mean_optimal_steps'] == 71.0
    for mode in ('greedy', 'epsilon'):
        assert {'success_rate', 'mean_steps_over_optimum'} <= ev[mode].keys()
        assert 0.0 <= ev[mode]['success_rate'] <= 1.0
        ratio = ev[mode]['mean_steps_over_optimum']
        assert ratio is None or ratio >= 1.0
    assert ev['greedy']['episodes'] == 2 * 64
    assert ev['epsilon']['episodes'] == 2 * 64 * cfg.evaluation.episodes_per_config
    assert ev['epsilon']['epsilon'] == cfg.evaluation.epsilon


def test_same_seed_byte_identical_curves(runs):
    assert (runs['a'] / 'curves.npz').read_bytes() == (runs['b'] / 'curves.npz').read_bytes()


def test_worker_count_does_not_change_results(runs):
    assert (runs['a'] / 'curves.npz').read_bytes() == (runs['w1'] / 'curves.npz').read_bytes()
    sa = json.loads((runs['a'] / 'summary.json').read_text())
    s1 = json.loads((runs['w1'] / 'summary.json').read_text())
    for k in ('episodes_to_convergence', 'final_mean_reward', 'final_evaluation',
              'agent_steps'):
        assert sa[k] == s1[k], k


def test_other_seed_differs(tmp_path, capsys):
    """--seed and --map reach the run (in-process, one worker: no interpreter start-up)."""
    args = ['--method', 'flat-paper', '--trials', '1', '--episodes', '30', '--quiet',
            '--workers', '1', '--map', str(_door_map(tmp_path))]
    assert cli.main(args + ['--seed', '1', '--out', str(tmp_path / 's1')]) == 0
    assert cli.main(args + ['--seed', '2', '--out', str(tmp_path / 's2')]) == 0
    with np.load(tmp_path / 's1' / 'curves.npz') as a:
        with np.load(tmp_path / 's2' / 'curves.npz') as b:
            assert a['steps'].shape == (1, 30)
            assert not np.array_equal(a['steps'], b['steps'])
    s = json.loads((tmp_path / 's1' / 'summary.json').read_text())
    assert s['final_evaluation']['door_configurations'] == 2
    assert s['seed'] == 1 and Path(s['map']).name == 'door.txt'
    assert 'results in' in capsys.readouterr().out


def _door_map(tmp_path: Path) -> Path:
    path = tmp_path / 'door.txt'
    if not path.exists():
        path.write_text(DOOR_MAP, encoding='utf-8')
    return path


BAD_MAP = '#####\n#S..#\n#...#\n#####\n'  # no goal
BAD_CONFIG = 'q_learning:\n  alpha: 0.1\n  lambda: 0.9\n'


def bad_case(tmp_path: Path, case: str) -> tuple[list[str], str]:
    """Arguments for one kind of bad input, and what its error line must contain."""
    args = ['--method', 'flat-full', '--trials', '2', '--episodes', '5', '--quiet']
    if case == 'bad_map':
        bad = tmp_path / 'bad.txt'
        bad.write_text(BAD_MAP, encoding='utf-8')
        return args + ['--map', str(bad)], f'{bad}:1:1: missing goal G'
    if case == 'missing_map':
        bad = tmp_path / 'absent.txt'
        return args + ['--map', str(bad)], f'{bad}: cannot read map'
    bad = tmp_path / 'learning.yaml'
    if case == 'bad_config':
        bad.write_text(BAD_CONFIG, encoding='utf-8')
        return args + ['--config', str(bad)], f"{bad}.q_learning: unknown key 'lambda'"
    bad.write_text('world: {step_cap: 10\n', encoding='utf-8')
    return args + ['--config', str(bad)], f'{bad}:'


def check_nothing_written(out: Path, out_state: str) -> None:
    if out_state == 'absent':
        assert not out.exists()
    else:
        assert list(out.iterdir()) == []


@pytest.mark.parametrize('case, out_state', [('bad_map', 'absent'), ('bad_config', 'empty')])
def test_bad_input_subprocess(tmp_path, case, out_state):
    """As a user sees it: non-zero exit, one line on stderr, nothing in --out."""
    args, expected = bad_case(tmp_path, case)
    out = tmp_path / 'out'
    if out_state == 'empty':
        out.mkdir()
    proc = run_cli(*args, '--out', out)
    assert proc.returncode != 0
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith('prospective-experiment: error: ') and expected in lines[0]
    assert proc.stdout == ''
    check_nothing_written(out, out_state)


@pytest.mark.parametrize('case', ['bad_map', 'missing_map', 'bad_config', 'invalid_yaml'])
@pytest.mark.parametrize('out_state', ['absent', 'empty'])
def test_bad_input_in_process(tmp_path, capfd, case, out_state):
    """Every kind of bad input, through ``main`` (the same code, without start-up cost)."""
    args, expected = bad_case(tmp_path, case)
    out = tmp_path / 'out'
    if out_state == 'empty':
        out.mkdir()
    assert cli.main(args + ['--out', str(out)]) != 0
    captured = capfd.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert expected in lines[0], lines[0]
    assert captured.out == ''
    check_nothing_written(out, out_state)


def started_workers(proc: subprocess.Popen, count: int, timeout: float = 120
                    ) -> list[psutil.Process]:
    """The worker processes of a running ``prospective-experiment``, once ``count`` are up."""
    parent = psutil.Process(proc.pid)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        workers = parent.children()
        if len(workers) >= count:
            return workers
        time.sleep(0.05)
    raise AssertionError(f'no {count} workers within {timeout} s (exit {proc.poll()})')



LONG_RUN = ('--method', 'prospective', '--trials', '20', '--workers', '2', '--quiet')


@pytest.mark.parametrize('sig, status, said', [(signal.SIGTERM, 143, 'stopped (SIGTERM)'),
                                               (signal.SIGINT, 130, 'interrupted')])
def test_a_stopped_experiment_ends_its_workers_and_writes_nothing(tmp_path, sig, status, said):
    out = tmp_path / 'out'
    proc = subprocess.Popen(cli_command(*LONG_RUN, '--map', PAPER_MAP, '--out', out),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            cwd=REPO_ROOT,
                            preexec_fn=as_from_a_terminal)
    workers: list[psutil.Process] = []
    try:
        workers = started_workers(proc, 2)
        proc.send_signal(sig)  # to the parent alone (a kill, or a wrapper passing it on)
        _, err = proc.communicate(timeout=60)  # (a worker left running would hold stderr)
        assert proc.returncode == status
        assert f'prospective-experiment: {said}; nothing written' in err
        _, alive = psutil.wait_procs(workers, timeout=10)
        assert alive == []  # no trial runs on that no one will collect
        assert not out.exists()
    finally:
        for p in [proc, *workers]:
            with contextlib.suppress(psutil.NoSuchProcess, ProcessLookupError):
                p.kill()
        proc.wait(timeout=30)


def test_the_workers_of_a_killed_experiment_end_with_it(tmp_path):
    proc = subprocess.Popen(cli_command(*LONG_RUN, '--map', PAPER_MAP, '--out', tmp_path / 'o'),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=REPO_ROOT)
    workers: list[psutil.Process] = []
    try:
        workers = started_workers(proc, 2)
        proc.kill()  # SIGKILL: no handler runs; the kernel tells the workers (PR_SET_PDEATHSIG)
        proc.wait(timeout=30)
        _, alive = psutil.wait_procs(workers, timeout=10)
        assert alive == []
    finally:
        for p in workers:
            with contextlib.suppress(psutil.NoSuchProcess):
                p.kill()
