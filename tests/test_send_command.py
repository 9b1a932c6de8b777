"""``cli/send_command.py`` with the simulator and the learner as separate processes (run_sim.sh and
run_learner.sh, no teacher; a reserved ROS_DOMAIN_ID, localhost discovery): a command sent by
hand applies at the next episode, a bad one is refused; the nodes wait for a vanished peer.
Every process a test starts is stopped by its pid, also when the test fails."""

from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest

from conftest import PYTHON
from ros_support import script_env, SCRIPTS, wait_for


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
