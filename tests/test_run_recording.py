"""run_stack.sh records by default: the stack on the two-door map writes a finished rosbag2 MCAP
bag that prospective-analyze reads (its episodes and steps equal teacher.json), a SIGINT or
SIGTERM to the script stops every process and still leaves a finished bag, and --no-record
writes none.
Every process is stopped by its pid, also when a test fails."""

from __future__ import annotations

import json
from pathlib import Path
import signal
import subprocess

import pytest

from prospective_repair.bag.reader import open_bag
from test_ros_multiprocess import (SCRIPTS, alive, domain, procs, script_env,  # noqa: F401
                                   small_inputs, wait_for)

from conftest import PYTHON


def stack_args(inputs: dict, domain_id: int, *extra: str) -> list[str]:
    return [str(SCRIPTS / 'run_stack.sh'), '--map', str(inputs['map']),
            '--curriculum', str(inputs['curriculum']), '--learning', str(inputs['learning']),
            '--seed', '1', '--out', str(inputs['out']), '--domain-id', str(domain_id), *extra]


def node_pids(out: Path) -> dict[str, int]:
    path = out / 'pids'
    if not path.exists():
        return {}
    words = path.read_text().split()
    return {name: int(pid) for name, pid in zip(words[0::2], words[1::2])}


def finish(stack: subprocess.Popen, ps, out: Path, timeout: float) -> dict[str, int]:
    try:
        stack.wait(timeout)
    except subprocess.TimeoutExpired:
        pass
    pids = node_pids(out)
    ps.extra_pids = list(pids.values())  # SIGKILLed by the fixture if the script was not done
    return pids


def analyze(bag: Path, tmp: Path) -> dict:
    res = subprocess.run([PYTHON, '-m', 'prospective_repair.bag.analyze', str(bag), '--no-plot',
                          '--json', str(tmp / 'analysis.json')], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
    return json.loads((tmp / 'analysis.json').read_text())


def test_run_stack_records_a_bag_that_prospective_analyze_reads(small_inputs, procs, domain,
                                                                tmp_path):
    out, bag = small_inputs['out'], tmp_path / 'bags' / 'run.mcap'
    log = tmp_path / 'run_stack.log'
    stack = procs.start(stack_args(small_inputs, domain, '--bag', str(bag)), log, script_env())
    pids = finish(stack, procs, out, 150)
    text = log.read_text()
    assert stack.returncode == 0, text[-3000:]
    assert 'recorder' in pids
    for name, pid in pids.items():
        assert not alive(pid), f'{name} (pid {pid}) still running after run_stack.sh ended'
    assert bag.is_file()
    assert 'finished bag' in text and str(bag) in text  # run_stack.sh printed the bag summary
    assert (out / 'learning_curve_bag.png').is_file() and (out / 'bag_summary.txt').is_file()
    teacher = json.loads((out / 'teacher.json').read_text())
    summary = analyze(bag, tmp_path)
    assert summary['complete'] is True
    assert summary['episodes'] == teacher['episodes']
    assert (summary['first_episode'], summary['last_episode']) == (0, teacher['episodes'] - 1)
    assert summary['missing_episodes'] == 0
    assert summary['agent_steps'] == teacher['agent_steps']
    assert summary['curriculum_finished'] is True
    assert summary['completeness']['complete'], summary['completeness']
    assert 'bag complete: yes, every observation' in text and 'faults: 0' in text
    # The teacher started once the recorder had matched the lock-step publishers: the bag has
    # every action and observation from the first one on (no start-up race).
    rec_log = (out / 'recorder.log').read_text()
    assert '[recorder]: ready: publishers matched on /observation, /action' in rec_log
    learner = json.loads((out / 'learner.json').read_text())
    topics = open_bag(bag).topics
    assert topics['/action'].count == learner['actions']
    assert topics['/observation'].count == learner['observations']


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_a_signal_to_run_stack_stops_everything_and_finishes_the_bag(  # noqa: F811
        small_inputs, procs, domain, tmp_path, sig):
    out, bag = small_inputs['out'], tmp_path / 'sigint.mcap'
    log = tmp_path / 'run_stack.log'
    # A budget of 3,000 episodes: the short curriculum alone is over in about 2 s, and the
    # signal must come while the nodes run. SIGINT back to its default first: a shell ignores
    # it in what it starts in the background (pytest itself may be such), and bash cannot trap
    # a signal that was ignored when it started.
    unignore = ('import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); '
                'os.execv(sys.argv[1], sys.argv[1:])')
    stack = procs.start([PYTHON, '-c', unignore, *stack_args(
        small_inputs, domain, '--bag', str(bag), '--episodes', '3000')], log, script_env())
    wait_for(lambda: 'teacher' in node_pids(out), 30, 'the teacher to start')
    procs.extra_pids = list(node_pids(out).values())

    def decided() -> int:  # episodes the teacher has decided (its journal's lines)
        path = out / 'teacher.ckpt'
        return path.read_bytes().count(b'\n') - 1 if path.exists() else 0

    wait_for(lambda: decided() >= 20 or stack.poll() is not None, 60, 'some episodes')
    assert stack.poll() is None, log.read_text()[-3000:]
    stack.send_signal(sig)
    stack.wait(40)
    assert stack.returncode == 130, log.read_text()[-3000:]
    for name, pid in node_pids(out).items():
        assert not alive(pid), f'{name} (pid {pid}) still running after {sig.name} to run_stack.sh'
    summary = analyze(bag, tmp_path)
    assert summary['complete'] is True  # the recorder wrote the summary section
    assert summary['episodes'] >= 1


def test_no_record_writes_no_bag(small_inputs, procs, domain, tmp_path):
    out, log = small_inputs['out'], tmp_path / 'run_stack.log'
    stack = procs.start(stack_args(small_inputs, domain, '--no-record', '--episodes', '30'),
                        log, script_env())
    pids = finish(stack, procs, out, 120)
    assert stack.returncode == 0, log.read_text()[-3000:]
    assert 'recorder' not in pids and not (out / 'recorder.log').exists()
    assert not list(tmp_path.rglob('*.mcap'))
    assert 'recording to' not in log.read_text()
    assert json.loads((out / 'teacher.json').read_text())['episodes'] == 30
    bad = subprocess.run(stack_args(small_inputs, domain, '--no-record', '--bag', 'x.mcap'),
                         capture_output=True, text=True, timeout=30, env=script_env())
    assert bad.returncode == 2 and 'exclude each other' in bad.stderr
