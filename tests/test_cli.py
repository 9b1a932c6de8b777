"""``cli/__init__.py``'s ``quiet_on_closed_stdout`` on ``prospective-analyze ... | head`` and the
other command lines: when the reader of stdout goes away, each stops quietly with exit code 141
(128 + SIGPIPE) instead of a traceback or "cannot write None: Broken pipe"; a BrokenPipeError
that is not stdout's is still raised."""

from __future__ import annotations

import os
import subprocess

import pytest

from prospective_repair.cli import EXIT_STDOUT_CLOSED, quiet_on_closed_stdout

from conftest import PYTHON, REPO_ROOT, TINY_MAP

SAMPLE = REPO_ROOT / 'bags' / 'sample_small.mcap'


def run_with_closed_stdout(args: list[str]) -> subprocess.CompletedProcess:
    """Run with stdout a pipe whose reader has gone (as after ``| head`` exited)."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        return subprocess.run(args, stdout=write_end, stderr=subprocess.PIPE, text=True,
                              timeout=120, cwd=REPO_ROOT)
    finally:
        os.close(write_end)


def test_prospective_analyze_into_a_closed_pipe(tmp_path):
    png = tmp_path / 'curve.png'
    r = run_with_closed_stdout([PYTHON, '-m', 'prospective_repair.bag.analyze', str(SAMPLE),
                                '--out', str(png)])
    assert r.returncode == EXIT_STDOUT_CLOSED == 141, r.stderr
    assert r.stderr == ''  # no "cannot write None: Broken pipe", no traceback
    # The same with a reader that takes the first line and leaves (head -1).
    p = subprocess.run(f'{PYTHON} -m prospective_repair.bag.analyze {SAMPLE} --out {png} '
                       '| head -n 1; echo "status ${PIPESTATUS[0]}" >&2', shell=True,
                       executable='/bin/bash', capture_output=True, text=True, timeout=120,
                       cwd=REPO_ROOT)
    assert p.stdout.startswith(f'{SAMPLE.relative_to(REPO_ROOT)}: finished bag') \
        or 'finished bag' in p.stdout
    assert 'Broken pipe' not in p.stderr and 'Traceback' not in p.stderr, p.stderr
    assert p.stderr.strip().splitlines()[-1] in ('status 141', 'status 0')


@pytest.mark.parametrize('module', [
    'prospective_repair.bag.analyze', 'prospective_repair.cli.experiment',
    'prospective_repair.cli.figures', 'prospective_repair.cli.bench',
    'prospective_repair.cli.bench_ros', 'prospective_repair.cli.bench_foxglove',
    'prospective_repair.cli.send_command', 'prospective_repair.cli.foxglove_layout',
    'prospective_repair.cli.foxglove_probe'])
def test_every_command_line_stops_quietly(module):
    """(argparse itself ignores a failed write of --help: exit 0, also quiet.)"""
    r = run_with_closed_stdout([PYTHON, '-m', module, '--help'])
    assert r.returncode in (0, 141) and r.stderr == '', (module, r.returncode, r.stderr[-500:])


def test_output_into_a_closed_pipe(tmp_path, write_file):
    r = run_with_closed_stdout([PYTHON, '-m', 'prospective_repair.cli.foxglove_layout'])
    assert r.returncode == 141 and r.stderr == ''
    tiny = write_file('tiny.txt', TINY_MAP)
    r = run_with_closed_stdout([PYTHON, '-m', 'prospective_repair.cli.experiment', '--method',
                                'flat-paper', '--trials', '1', '--episodes', '5', '--map',
                                str(tiny), '--out', str(tmp_path / 'out'), '--quiet'])
    assert r.returncode == 141 and 'Traceback' not in r.stderr, r.stderr[-1000:]
    assert (tmp_path / 'out' / 'summary.json').is_file()  # what it wrote stays


def test_a_broken_pipe_that_is_not_stdouts_is_raised():
    @quiet_on_closed_stdout
    def main() -> int:
        raise BrokenPipeError('a worker went away')

    with pytest.raises(BrokenPipeError, match='worker'):
        main()
