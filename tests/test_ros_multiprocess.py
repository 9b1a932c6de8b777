"""The stack as separate processes through the launch scripts, on a small map with a reserved
ROS_DOMAIN_ID and localhost discovery: transport parity with the batch runner, sequence numbers,
a clean stop; a learner that vanishes and comes back; a command sent by hand with the CLI.
Every process a test starts is stopped by its pid, also when the test fails."""

from __future__ import annotations

import json
import os
from pathlib import Path
import signal
import subprocess
import time

import numpy as np
import pytest
import yaml

from prospective_repair.core.config import load_learning_config
from prospective_repair.core.curriculum import load_curriculum
from prospective_repair.core.gridmap import load_map
from prospective_repair.core.prospective import run_prospective_trial
from prospective_repair.cli.domains import reserve_domain_id

from conftest import LEARNING_YAML, PYTHON, REPO_ROOT, SHORT_CURRICULUM, TWO_DOOR_MAP

SCRIPTS = REPO_ROOT / 'launch_scripts'


@pytest.fixture
def small_inputs(tmp_path: Path) -> dict[str, Path]:
    (tmp_path / 'two_doors.txt').write_text(TWO_DOOR_MAP, encoding='utf-8')
    (tmp_path / 'short.yaml').write_text(yaml.safe_dump(SHORT_CURRICULUM), encoding='utf-8')
    learning = yaml.safe_load(LEARNING_YAML.read_text(encoding='utf-8'))
    learning['world']['step_cap'] = 300
    (tmp_path / 'learning.yaml').write_text(yaml.safe_dump(learning), encoding='utf-8')
    return {'map': tmp_path / 'two_doors.txt', 'curriculum': tmp_path / 'short.yaml',
            'learning': tmp_path / 'learning.yaml', 'out': tmp_path / 'out'}


class Processes:
    """Processes started by a test; ``stop_all`` ends each by its pid (TERM, then KILL)."""

    def __init__(self):
        self.procs: list[subprocess.Popen] = []
        self.extra_pids: list[int] = []

    def start(self, args: list[str], log: Path, env: dict | None = None) -> subprocess.Popen:
        fh = log.open('w')
        p = subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT, env=env,
                             cwd=REPO_ROOT, stdin=subprocess.DEVNULL)
        fh.close()
        self.procs.append(p)
        return p

    def stop(self, p: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 15.0) -> int:
        if p.poll() is None:
            p.send_signal(sig)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        return p.returncode

    def stop_all(self) -> None:
        for p in reversed(self.procs):
            self.stop(p)
        for pid in self.extra_pids:  # children of a script that was killed itself
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


@pytest.fixture
def procs():
    ps = Processes()
    try:
        yield ps
    finally:
        ps.stop_all()


@pytest.fixture
def domain():
    i, fd = reserve_domain_id()
    try:
        yield i
    finally:
        os.close(fd)


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (exited, not yet reaped by its parent) counts as gone.
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return False
    return state != 'Z'


def wait_for(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f'timed out after {timeout} s waiting for {what}'
        time.sleep(0.1)


def script_env() -> dict:
    env = dict(os.environ)
    env['PROSPECTIVE_REPAIR_SETUP_DONE'] = '1'  # the suite runs after setup.sh
    return env


# Several processes on 2 shared cores: a run starved by other load may time out; retry once.
@pytest.mark.flaky(reruns=1)
def test_run_stack_matches_the_batch_run(small_inputs, procs, domain):
    """run_stack.sh: three processes, the whole short curriculum, per-episode rewards equal to
    the in-process run_prospective_trial(trial=0) with the same seed; no sequence gap; every
    node stopped at the end."""
    out = small_inputs['out']
    seed = 3
    stack = procs.start([str(SCRIPTS / 'run_stack.sh'), '--map', str(small_inputs['map']),
                         '--curriculum', str(small_inputs['curriculum']),
                         '--learning', str(small_inputs['learning']), '--seed', str(seed),
                         '--out', str(out), '--domain-id', str(domain),
                         '--bag', str(out.parent / 'run.mcap')],
                        out.parent / 'run_stack.log', env=script_env())
    try:
        stack.wait(150)
    except subprocess.TimeoutExpired:
        pass
    pids_file = out / 'pids'
    if pids_file.exists():
        words = pids_file.read_text().split()
        procs.extra_pids = [int(w) for w in words[1::2]]
    log = (out.parent / 'run_stack.log').read_text()
    assert stack.returncode == 0, log[-3000:]
    for pid in procs.extra_pids:
        assert not alive(pid), f'pid {pid} still running after run_stack.sh ended'

    res = json.loads((out / 'teacher.json').read_text())
    gmap = load_map(small_inputs['map'])
    cfg = load_learning_config(small_inputs['learning'])
    cur = load_curriculum(small_inputs['curriculum'], gmap)
    ref = run_prospective_trial('prospective', gmap, cfg, seed, 0, cur.episodes,
                                curriculum=cur, evaluate=False)
    assert res['episodes'] == cur.episodes
    assert np.array_equal(np.array(res['reward']), ref['reward'])  # exactly, float for float
    assert np.array_equal(np.array(res['steps']), ref['steps'])
    assert res['stage_starts'] == ref['details']['stage_starts']
    learner = json.loads((out / 'learner.json').read_text())
    sim = json.loads((out / 'sim.json').read_text())
    assert learner['gaps'] == 0 and learner['missing_observations'] == 0
    assert learner['observations'] - learner['duplicates'] == sim['steps'] + cur.episodes
    assert sim['steps'] == int(ref['steps'].sum())
    assert learner['events'] == json.loads(json.dumps(ref['details']['events']))
    for stage in cur.stages:
        assert stage.name in log  # the per-stage summary
    assert 'sequence gaps 0' in log and 'wall time' in log


# Several processes on 2 shared cores: a run starved by other load may time out; retry once.
@pytest.mark.flaky(reruns=1)
def test_nodes_wait_for_a_vanished_peer_and_take_a_hand_command(small_inputs, procs, domain,
                                                                tmp_path):
    """run_sim.sh and run_learner.sh alone (no teacher): a command by hand with send_command
    applies at the next episode; the learner is killed and the simulator waits and logs; a new
    learner joins and the run goes on; SIGTERM stops the simulator cleanly."""
    env = script_env()
    common = ['--domain-id', str(domain)]
    sim_log, out = tmp_path / 'sim.log', tmp_path / 'sim_out'
    sim = procs.start([str(SCRIPTS / 'run_sim.sh'), '--map', str(small_inputs['map']),
                       '--out', str(out), *common, '--', '-p', 'wait_for_command:=false',
                       '-p', 'resend_timeout:=0.2', '-p', 'log_period:=0.5'], sim_log, env)
    learner = procs.start([str(SCRIPTS / 'run_learner.sh'), *common],
                          tmp_path / 'learner1.log', env)
    wait_for(lambda: 'learner connected' in sim_log.read_text(), 60, 'the learner')
    sent = subprocess.run([PYTHON, '-m', 'prospective_repair.cli.send_command', '--closed', '2',
                           '--stage', '1', '--domain-id', str(domain), '--timeout', '20'],
                          capture_output=True, text=True, timeout=60, env=env)
    assert sent.returncode == 0, sent.stderr
    wait_for(lambda: 'command by hand: stage 1, closed doors [2]' in sim_log.read_text(), 20,
             'the hand command')
    bad = subprocess.run([PYTHON, '-m', 'prospective_repair.cli.send_command', '--closed', '7',
                          '--map', str(small_inputs['map'])], capture_output=True, text=True,
                         timeout=60, env=env)
    assert bad.returncode == 2 and 'door 7 is not on map' in bad.stderr

    procs.stop(learner, signal.SIGKILL)
    wait_for(lambda: 'waiting, re-sending it' in sim_log.read_text(), 20, 'the sim to wait')
    time.sleep(1.0)
    assert sim.poll() is None, sim_log.read_text()[-2000:]
    n_logged = sim_log.read_text().count('steps/s')
    procs.start([str(SCRIPTS / 'run_learner.sh'), *common], tmp_path / 'learner2.log', env)

    def progressed() -> bool:
        lines = [ln for ln in sim_log.read_text().splitlines() if 'steps/s' in ln]
        return len(lines) > n_logged + 2 and not lines[-1].endswith(' 0 steps/s')

    wait_for(progressed, 60, 'the new learner to step')
    assert procs.stop(sim) == 0
    report = json.loads((out / 'sim.json').read_text())
    assert report['resent_observations'] >= 1 and report['steps'] > 0
