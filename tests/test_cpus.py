"""``nodes/cpus.py``: the ``cpus`` parameter is parsed, pins every thread of a real node process
and is refused where it cannot be honoured."""

from __future__ import annotations

import os
from pathlib import Path
import select
import subprocess
import time

import pytest

from prospective_repair.core.config import ConfigError
from prospective_repair.nodes.cpus import parse_cpus

from conftest import PYTHON
from ros_support import PROFILE, ros_env


# -- the cpus parameter ---------------------------------------------------------------------------
@pytest.mark.parametrize('spec, cpus', [('', set()), ('0', {0}), (' 0 , 1 ', {0, 1}),
                                        ('1-3', {1, 2, 3}), ('0,2-3', {0, 2, 3})])
def test_parse_cpus(spec, cpus):
    assert parse_cpus(spec) == cpus


@pytest.mark.parametrize('spec, words', [('a', "'a'"), ('0,,1', "''"), ('3-1', "'3-1'"),
                                         ('-1', "'-1'"), ('0-x', "'0-x'"), ('1_0', "'1_0'"),
                                         ('+1', "'+1'"), ('\u0663', "'\u0663'"),
                                         ('0-1000000000000', 'CPU 1000000000000'),
                                         ('8192', 'CPU 8192')])
def test_parse_cpus_names_the_bad_part(spec, words):
    with pytest.raises(ConfigError, match='parameter cpus') as info:
        parse_cpus(spec)
    assert words in str(info.value)


def _wait_for_line(p: subprocess.Popen, text: str, timeout: float) -> None:
    """Read ``p``'s output until a line holds ``text``; fail after ``timeout`` seconds or if it
    exits first."""
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        ready, _, _ = select.select([p.stdout], [], [], max(0.0, deadline - time.monotonic()))
        if not ready:
            break
        line = p.stdout.readline()
        if not line:
            pytest.fail(f'exited ({p.wait()}) before {text!r}: {"".join(seen)[-2000:]}')
        seen.append(line)
        if text in line:
            return
    pytest.fail(f'no {text!r} within {timeout} s: {"".join(seen)[-2000:]}')


def _cpus_allowed(pid: int) -> dict[str, str]:
    out = {}
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            status = Path(f'/proc/{pid}/task/{tid}/status').read_text()
            comm = Path(f'/proc/{pid}/task/{tid}/comm').read_text().strip()
        except FileNotFoundError:
            continue
        line = next(ln for ln in status.splitlines() if ln.startswith('Cpus_allowed_list'))
        out[f'{comm}/{tid}'] = line.split(':', 1)[1].strip()
    return out


def test_cpus_parameter_pins_every_thread_of_a_node(domain, tmp_path):
    """A real gridworld_sim process with cpus:=<one CPU>: all its threads, the middleware's
    included, may run on that CPU only; the default leaves them alone."""
    cpu = max(os.sched_getaffinity(0))
    procs = []
    try:
        for spec in (str(cpu), ''):
            procs.append(subprocess.Popen(
                [PYTHON, '-m', 'prospective_repair.nodes.gridworld_sim', '--ros-args',
                 '-p', f'cpus:={spec}' if spec else 'log_period:=0.0'],
                env=ros_env(domain, PROFILE), stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, text=True))
        pinned, free = procs
        for p in procs:  # started: it logs its map line after pinning
            _wait_for_line(p, 'waiting for a learner', timeout=60)
        threads = _cpus_allowed(pinned.pid)
        assert len(threads) >= 4 and any(t.startswith('dds.') for t in threads)
        assert set(threads.values()) == {str(cpu)}, threads
        everything = parse_cpus(','.join(sorted(set(_cpus_allowed(free.pid).values()))))
        assert everything == os.sched_getaffinity(0) or len(os.sched_getaffinity(0)) == 1
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.mark.parametrize('spec, words', [('4096', 'CPU 4096'), ("'0-a'", "'0-a'")])
def test_a_node_refuses_cpus_it_cannot_use(domain, spec, words):
    r = subprocess.run([PYTHON, '-m', 'prospective_repair.nodes.learner', '--ros-args',
                        '-p', f'cpus:={spec}'], env=ros_env(domain, PROFILE),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert 'refusing to start' in r.stderr and 'parameter cpus' in r.stderr
    assert words in r.stderr
