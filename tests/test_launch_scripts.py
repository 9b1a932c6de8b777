"""launch_scripts/lib/child.sh, as the long-running launch scripts use it: a kill of a script
(SIGTERM, or SIGINT passed on) stops the job it runs, and the script exits naming the signal.
(scaling_study.sh, whose job is a Ray sweep, is killed in tests/test_sweep_ray.py.)"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time

import psutil
import pytest

from conftest import as_from_a_terminal, PAPER_MAP, REPO_ROOT

SCRIPTS = REPO_ROOT / 'launch_scripts'


def running_experiment(script: psutil.Process, timeout: float = 120) -> list[psutil.Process]:
    """The script's descendants once a prospective-experiment under it runs its two workers."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        below = script.children(recursive=True)
        for p in below:
            with contextlib.suppress(psutil.NoSuchProcess):
                if ('prospective-experiment' in ' '.join(p.cmdline())
                        and len(p.children()) >= 2):
                    return script.children(recursive=True)
        time.sleep(0.05)
    raise AssertionError(f'no experiment with its workers under the script within {timeout} s')



@pytest.mark.skipif((os.cpu_count() or 1) < 2,
                    reason='the experiments run trials on workers only with two cores or more')
@pytest.mark.parametrize('script, sig, status, group', [
    ('any_world.sh', signal.SIGTERM, 143, False),
    ('unseen_worlds.sh', signal.SIGINT, 130, False),  # nested: it runs any_world.sh
    ('any_world.sh', signal.SIGINT, 130, True),  # Ctrl-C in a terminal: the whole group
])
def test_a_killed_script_stops_its_job_and_exits_naming_the_signal(tmp_path, script, sig,
                                                                   status, group):
    out = tmp_path / 'out'
    args = {'any_world.sh': ['--maps', str(PAPER_MAP), '--trials', '20', '--no-flat',
                             '--no-long'],
            'unseen_worlds.sh': ['--count', '1', '--seed', '7', '--max-doors', '6',
                                 '--trials', '20']}[script]
    env = {**os.environ, 'OMP_NUM_THREADS': '1'}
    proc = subprocess.Popen([str(SCRIPTS / script), *args, '--out', str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            cwd=REPO_ROOT, env=env, start_new_session=True,
                            preexec_fn=as_from_a_terminal)
    below: list[psutil.Process] = []
    try:
        below = running_experiment(psutil.Process(proc.pid))
        if group:
            os.killpg(proc.pid, sig)  # (its own session: nothing else is in the group)
        else:
            proc.send_signal(sig)  # to the script alone, as `kill PID` does
        _, err = proc.communicate(timeout=60)  # (a job left running would hold stderr)
        assert proc.returncode == status
        assert f'{script}: stopped by {sig.name}' in err
        assert 'prospective-experiment: stopped (SIGTERM); nothing written' in err
        _, alive = psutil.wait_procs(below, timeout=10)
        assert alive == []  # the experiment and its workers ended with the script
        assert not list(out.rglob('summary.json'))
    finally:
        for p in [proc, *below]:
            with contextlib.suppress(psutil.NoSuchProcess, ProcessLookupError):
                p.kill()
        proc.wait(timeout=30)
