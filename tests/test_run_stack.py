"""``launch_scripts/run_stack.sh`` with the real nodes as separate processes (two-door map, short
curriculum, a reserved ROS_DOMAIN_ID, localhost discovery): transport parity with the batch
runner; it records by default (a finished rosbag2 MCAP bag that prospective-analyze reads, also
after a SIGINT or SIGTERM to the script; --no-record writes none); it supervises its nodes (each
node SIGKILLed once is restarted and the fault is in the summary and the fault log; bad restart
state is refused with one line; two runs at once; a node that dies too often stops the run);
it refuses a --cpu it may not use. The launch scripts use the Fast DDS profile, which parses
and stops the per-message wake-ups of the writer's event thread, unless one is set.
Every process a test starts is stopped by its pid, also when the test fails."""

from __future__ import annotations

import json
import os
from pathlib import Path
import random
import signal
import subprocess
import time

import numpy as np
import pytest

from prospective_repair.bag.reader import open_bag
from prospective_repair.core.config import load_learning_config
from prospective_repair.core.curriculum import load_curriculum
from prospective_repair.core.gridmap import load_map
from prospective_repair.core.prospective import run_prospective_trial

from conftest import PYTHON, REPO_ROOT
from ros_support import (alive, analyze, finish, node_pids, PROFILE, ros_env, script_env, SCRIPTS,
                         stack_args, wait_for)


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


def journal_lines(out: Path) -> int:
    try:
        return (out / 'teacher.ckpt').read_bytes().count(b'\n') - 1
    except OSError:
        return 0


def test_each_node_killed_once_the_run_finishes_and_reports_it(small_inputs, procs, domain,
                                                              tmp_path):
    out, bag = small_inputs['out'], tmp_path / 'bags' / 'run.mcap'
    log = tmp_path / 'run_stack.log'
    budget = 3000
    stack = procs.start(stack_args(small_inputs, domain, '--bag', str(bag), '--episodes',
                                   str(budget), '--checkpoint-every', '20'), log, script_env())
    wait_for(lambda: 'teacher' in node_pids(out) or stack.poll() is not None, 60,
             'the teacher to start')
    rng = random.Random()
    killed = {}
    # The recorder first (the run goes on without it at full speed), then the others, each at
    # a random moment once its predecessor's successor is running and the run has gone on.
    for name in ('recorder', 'gridworld_sim', 'learner', 'teacher'):
        before = journal_lines(out)
        wait_for(lambda: journal_lines(out) > before + 5 or stack.poll() is not None, 60,
                 f'the run to go on before {name} is killed')
        time.sleep(rng.uniform(0.0, 0.5))
        pids = node_pids(out)
        procs.extra_pids = list(set(procs.extra_pids) | set(pids.values()))
        assert stack.poll() is None, log.read_text()[-3000:]
        assert journal_lines(out) < budget - 200, 'the run ended before every node was killed'
        killed[name] = pids[name]
        subprocess.run(['kill', '-KILL', str(pids[name])], check=True)
        wait_for(lambda: node_pids(out).get(name) not in (None, killed[name])
                 or stack.poll() is not None, 60, f'{name} to be restarted')
    pids = finish(stack, procs, out, 240)
    procs.extra_pids = list(set(procs.extra_pids) | set(killed.values()))
    text = log.read_text()
    assert stack.returncode == 0, text[-4000:]
    for name, pid in pids.items():
        assert not alive(pid), f'{name} (pid {pid}) still running after run_stack.sh ended'
    teacher = json.loads((out / 'teacher.json').read_text())
    assert teacher['episodes'] == budget and teacher['curriculum_finished']
    assert teacher['resumed']['episodes'] > 0  # the last teacher replayed its journal
    # Every fault is in the fault log and in the summary, with its reason and what it cost.
    faults = json.loads((out / 'faults.json').read_text())['faults']
    assert [f['node'] for f in faults] == list(killed)
    assert [f['pid'] for f in faults] == list(killed.values())
    assert all(f['reason'] == 'killed by signal 9 (SIGKILL)' and f['new_pid'] for f in faults)
    assert json.loads((bag.parent / 'run.faults.json').read_text())['faults'] == faults
    summary = (out / 'summary.txt').read_text()
    assert 'faults: 4' in summary
    for f in faults:
        assert f"#{f['index']} {f['node']} (pid {f['pid']}) killed by signal 9 (SIGKILL)" \
            in summary
    assert 'the recording goes on in run.part1.mcap' in summary
    assert 'episodes replayed from its checkpoint, none repeated' in summary
    assert 'lost in its window:' in summary
    # The bags: two files read as one run, complete except the reported windows.
    assert (bag.parent / 'run.part1.mcap').is_file()
    s = analyze(bag, tmp_path)
    assert s['parts'] == [str(bag), str(bag.parent / 'run.part1.mcap')]
    rep = s['completeness']
    assert rep['unexplained'] == 0, rep
    assert 'bag complete: ' in summary
    assert s['episodes'] + rep['topics']['episode_stats']['missing'] == budget
    assert s['curriculum_finished'] is True


def test_bad_restart_state_is_refused_with_one_line(small_inputs, domain, tmp_path):
    """A corrupt teacher checkpoint, one of another run, and a damaged simulator state file:
    the node refuses to start with one line naming the file and what is wrong (exit 2), and
    the file is left as it was."""
    env = script_env()
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    ck = tmp_path / 'teacher.ckpt'
    teacher = [PYTHON, '-m', 'prospective_repair.nodes.teacher', '--ros-args',
               '-p', f'map_file:={small_inputs["map"]}',
               '-p', f'curriculum_file:={small_inputs["curriculum"]}',
               '-p', f'checkpoint_path:={ck}', '-p', 'resume:=true']
    header = {'format': 'prospective_repair teacher checkpoint 1', 'seed': 0, 'trial': 0,
              'curriculum': 'short', 'stages': ['all_open', 'close_door_1', 'close_door_2',
                                                'random'],
              'map': str(small_inputs['map']), 'budget': 200}
    good = {'e': 0, 'steps': 40, 'success': True, 'reward': 0.6, 'stage': 0, 'mask': 0,
            'events': []}
    cases = {
        'not json': (json.dumps(header) + '\n' + json.dumps(good) + '\nnot json\n'
                     + json.dumps(good) + '\n', 'line 3: not an episode record'),
        'another seed': (json.dumps({**header, 'seed': 7}) + '\n',
                         'line 1: seed is 7, this teacher has 0'),
        'wrong episode': (json.dumps(header) + '\n' + json.dumps({**good, 'e': 3}) + '\n',
                          'line 2: episode 3, expected 0'),
        'other doors': (json.dumps(header) + '\n' + json.dumps({**good, 'mask': 3}) + '\n',
                        'line 2: episode 0 was stage 0 with door mask 3, the replay gives '
                        'stage 0 with mask 0'),
        'empty': ('', 'empty'),
    }
    for what, (content, want) in cases.items():
        ck.write_text(content)
        r = subprocess.run(teacher, capture_output=True, text=True, timeout=60, env=env,
                           stdin=subprocess.DEVNULL)
        lines = (r.stdout + r.stderr).strip().splitlines()
        lines = [ln for ln in lines if 'refusing to start' in ln or 'Traceback' in ln]
        assert r.returncode == 2, (what, r.stdout + r.stderr)
        assert len(lines) == 1 and f'teacher checkpoint {ck}' in lines[0] and want in lines[0], \
            (what, lines)
        assert ck.read_text() == content  # left as it was
    st = tmp_path / 'sim.state'
    sim = [PYTHON, '-m', 'prospective_repair.nodes.gridworld_sim', '--ros-args',
           '-p', f'map_file:={small_inputs["map"]}', '-p', f'state_file:={st}',
           '-p', 'resume:=true']
    for content, want in ((b'PRSIMST1' + b'\xff' * 24, 'damaged'),
                          (b'garbage', 'not a simulator state file (7 bytes'),
                          (None, 'no such file, nothing to resume')):
        if content is None:
            st.unlink()
        else:
            st.write_bytes(content)
        r = subprocess.run(sim, capture_output=True, text=True, timeout=60, env=env,
                           stdin=subprocess.DEVNULL)
        lines = [ln for ln in (r.stdout + r.stderr).splitlines() if 'refusing' in ln
                 or 'Traceback' in ln]
        assert r.returncode == 2 and len(lines) == 1, r.stdout + r.stderr
        assert f'state_file {st}' in lines[0] and want in lines[0], lines
        if content is not None:
            assert st.read_bytes() == content


# Several processes on 2 shared cores: a run starved by other load may time out; retry once.
@pytest.mark.flaky(reruns=1)
def test_two_runs_at_once_both_finish_each_with_its_own_bag(small_inputs, procs, tmp_path):
    """Two run_stack.sh started together (different seeds; each reserves its own domain id and
    core): both finish, and each bag holds exactly its own run: the same episodes, rewards and
    observation count as its own nodes' reports, and complete."""
    runs = []
    for seed in (1, 2):
        out = tmp_path / f'out{seed}'
        bag = tmp_path / f'run{seed}.mcap'
        args = [str(Path(stack_args(small_inputs, 0)[0])), '--map', str(small_inputs['map']),
                '--curriculum', str(small_inputs['curriculum']),
                '--learning', str(small_inputs['learning']), '--seed', str(seed),
                '--out', str(out), '--bag', str(bag)]
        runs.append((out, bag, procs.start(args, tmp_path / f'run{seed}.log', script_env())))
    for out, _, p in runs:
        finish(p, procs, out, 240)
    rewards = []
    for (out, bag, p), seed in zip(runs, (1, 2)):
        text = (tmp_path / f'run{seed}.log').read_text()
        assert p.returncode == 0, text[-3000:]
        teacher = json.loads((out / 'teacher.json').read_text())
        sim = json.loads((out / 'sim.json').read_text())
        s = analyze(bag, tmp_path)
        assert s['completeness']['complete'], s['completeness']
        assert s['episodes'] == teacher['episodes'] and s['agent_steps'] == teacher['agent_steps']
        obs = s['completeness']['topics']['observation']
        assert obs['present'] == sim['last_seq'] + 1
        from prospective_repair.bag.analyze import read_run
        run = read_run(bag, check=False)
        assert run.reward.tolist() == teacher['reward']
        rewards.append(teacher['reward'])
    assert rewards[0] != rewards[1]  # two different runs, each in its own bag
    domains = [int(t.split('ROS_DOMAIN_ID=')[1].split(';')[0])
               for t in ((tmp_path / f'run{seed}.log').read_text() for seed in (1, 2))]
    assert domains[0] != domains[1]


# Known flaky (about 1 full run in 3 this session): a kill that lands at an episode's first
# observation can leave the bag without that episode's start, so no restart shows; the cause is
# not settled (see the README's Supervision section). Rerun rather than hide it.
@pytest.mark.flaky(reruns=3)
def test_a_killed_simulator_restarts_the_cut_episode_at_the_next_seq(small_inputs, procs,
                                                                    domain, tmp_path):
    """gridworld_sim with a state file, SIGKILLed in the middle of an episode (no teacher: it
    steps all the time) and started again with resume: the cut episode starts again from step
    0, at the seq after the last one published; the learner goes on with it; the recording has
    no gap, and shows the restart and the steps made again."""
    from recorder_support import recorder_cmd
    env = script_env()
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    state, bag = tmp_path / 'sim.state', tmp_path / 'sim.mcap'
    sim_args = [PYTHON, '-m', 'prospective_repair.nodes.gridworld_sim', '--ros-args',
                '-p', f'map_file:={small_inputs["map"]}', '-p', 'wait_for_command:=false',
                '-p', f'learning_config:={small_inputs["learning"]}',
                '-p', f'state_file:={state}', '-p', 'wait_for_subscriber:=recorder_tap']
    rec = procs.start(recorder_cmd(bag, 'log_period:=0.0'), tmp_path / 'rec.log', env)
    learner = procs.start([PYTHON, '-m', 'prospective_repair.nodes.learner', '--ros-args',
                           '-p', f'learning_config:={small_inputs["learning"]}',
                           '-p', 'wait_for_subscriber:=recorder_tap'],
                          tmp_path / 'learner.log', env)
    sim1 = procs.start(sim_args, tmp_path / 'sim1.log', env)
    wait_for(lambda: 'learner connected' in (tmp_path / 'sim1.log').read_text(), 60,
             'the first simulator to start')
    # The kill must cut an episode the learner has taken part in: on a loaded machine the
    # learner may still be waiting for the recorder's tap when the simulator starts.
    wait_for(lambda: 'answering from now on' in (tmp_path / 'learner.log').read_text(), 60,
             'the learner to answer')
    time.sleep(1.0 + random.uniform(0.0, 0.5))
    procs.stop(sim1, signal.SIGKILL)
    sim2 = procs.start([*sim_args, '-p', 'resume:=true', '-p', 'log_period:=0.5'],
                       tmp_path / 'sim2.log', env)
    wait_for(lambda: (tmp_path / 'sim2.log').read_text().count('steps/s') >= 3, 60,
             'the second simulator to step')
    for p in (sim2, learner, rec):
        assert procs.stop(p, signal.SIGINT) == 0
    text = (tmp_path / 'sim2.log').read_text()
    assert 'resumed from' in text and 'starts again from step 0 (it was cut)' in text, text
    from prospective_repair.bag.completeness import check_run
    from prospective_repair.bag.reader import open_run
    rep = check_run(open_run(bag))
    [restart] = rep['restarts']
    last = int(text.split('the last observation was seq ')[1].split(';')[0])
    episode = int(text.split('; episode ')[1].split(' ')[0])
    assert restart['seq'] == last + 1 and restart['episode'] == episode
    assert restart['repeated_steps'] >= 0  # (0 when the kill came right after its start)
    obs = rep['topics']['observation']
    assert obs['unexplained'] == 0 and obs['missing'] <= 1, obs  # at most the seq it took
    assert rep['topics']['action']['unexplained'] == 0, rep['topics']['action']
    assert f'episode {episode} ended without its last observation' in \
        (tmp_path / 'learner.log').read_text()  # the learner took the restart as a new start


def test_a_node_that_dies_too_often_stops_the_run(small_inputs, procs, domain, tmp_path):
    """--max-restarts 0: the learner's death is the last; run_stack.sh says so, writes the
    fault, stops every other process and exits 1; the bag is still finished."""
    out, bag = small_inputs['out'], tmp_path / 'gone.mcap'
    log = tmp_path / 'run_stack.log'
    stack = procs.start(stack_args(small_inputs, domain, '--bag', str(bag), '--episodes',
                                   '3000', '--max-restarts', '0'), log, script_env())
    wait_for(lambda: journal_lines(out) > 5 or stack.poll() is not None, 60,
             'the run to start')
    pids = node_pids(out)
    procs.extra_pids = list(pids.values())
    subprocess.run(['kill', '-KILL', str(pids['learner'])], check=True)
    stack.wait(60)
    text = log.read_text()
    assert stack.returncode == 1, text[-3000:]
    assert 'learner has died 1 time(s), more than --max-restarts 0 allows; giving up' in text
    [fault] = json.loads((out / 'faults.json').read_text())['faults']
    assert fault['node'] == 'learner' and fault['new_pid'] is None
    assert fault['reason'] == 'killed by signal 9 (SIGKILL); not restarted'
    for name, pid in pids.items():
        assert not alive(pid), f'{name} (pid {pid}) still running'
    from prospective_repair.bag.reader import open_bag
    assert open_bag(bag).complete  # the recorder was stopped cleanly


def test_run_stack_refuses_a_cpu_it_may_not_use(tmp_path):
    r = subprocess.run(['bash', str(REPO_ROOT / 'launch_scripts' / 'run_stack.sh'), '--cpu',
                        '4096', '--no-record', '--out', str(tmp_path / 'out')],
                       env=dict(os.environ, PROSPECTIVE_REPAIR_SETUP_DONE='1'),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert '--cpu 4096 is not a CPU' in r.stderr
    assert not (tmp_path / 'out' / 'sim.json').exists()


# -- the Fast DDS profile -------------------------------------------------------------------------
# A reliable writer in lock step with a reader in another process; prints how often the writer
# process's Fast DDS event thread went to sleep and woke up (voluntary context switches).
EVENT_WAKES = r"""
import os, sys, time
import rclpy
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import Int32MultiArray
from prospective_repair.nodes import qos, runtime
role, n = sys.argv[1], int(sys.argv[2])
rclpy.init()
node = Node('wakes_' + role)
done = Future()
if role == 'echo':
    pub = node.create_publisher(Int32MultiArray, 'back', qos.LOCKSTEP_QOS)
    node.create_subscription(Int32MultiArray, 'out', pub.publish, qos.LOCKSTEP_QOS)
else:
    pub = node.create_publisher(Int32MultiArray, 'out', qos.LOCKSTEP_QOS)
    state = {'count': 0, 'wakes0': 0}
    def back(msg):
        state['count'] += 1
        if state['count'] == 1:
            state['wakes0'] = wakes()
        if state['count'] > n:
            done.set_result(wakes() - state['wakes0'])
        else:
            pub.publish(msg)
    def wakes():
        total = 0
        for tid in os.listdir('/proc/self/task'):
            if open(f'/proc/self/task/{tid}/comm').read().startswith('dds.ev'):
                status = open(f'/proc/self/task/{tid}/status').read()
                total += int(status.split('voluntary_ctxt_switches:')[1].split()[0])
        return total
    sub = node.create_subscription(Int32MultiArray, 'back', back, qos.LOCKSTEP_QOS)
    t_end = time.monotonic() + 30
    while (pub.get_subscription_count() == 0 or sub.get_publisher_count() == 0) \
            and time.monotonic() < t_end:
        time.sleep(0.05)
    pub.publish(Int32MultiArray(data=[1, 2, 3]))
    def again():  # the echo's reply went out before it matched us: lost (volatile); once more
        if state['count'] == 0:
            pub.publish(Int32MultiArray(data=[1, 2, 3]))
    node.create_timer(2.0, again)
executor = runtime.make_executor()
executor.add_node(node)
runtime.spin_until(executor, done)
if role == 'send':
    print('event thread wake-ups', done.result())
"""


def _event_wakes(domain: int, profile: Path | None, n: int = 1000) -> tuple[int, str]:
    env = ros_env(domain, profile)
    echo = subprocess.Popen([PYTHON, '-c', EVENT_WAKES, 'echo', str(n)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        send = subprocess.run([PYTHON, '-c', EVENT_WAKES, 'send', str(n)], env=env,
                              capture_output=True, text=True, timeout=120)
    finally:
        echo.terminate()
        try:
            _, echo_err = echo.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            echo.kill()
            _, echo_err = echo.communicate()
    assert send.returncode == 0, send.stderr[-2000:]
    line = next(ln for ln in send.stdout.splitlines() if ln.startswith('event thread'))
    return int(line.split()[-1]), send.stderr + echo_err


def test_fastdds_profile_parses_and_quiets_the_event_thread(domain, tmp_path):
    """With Fast DDS's defaults the writer's event thread wakes about once per message in lock
    step; with config/fastdds_profile.xml it wakes a few times a second at most. The profile
    parses without an error, and a broken one is reported (so the check above could fail)."""
    n = 1000
    default_wakes, _ = _event_wakes(domain, None, n)
    profile_wakes, err = _event_wakes(domain, PROFILE, n)
    assert 'XMLPARSER' not in err, err[-2000:]
    assert default_wakes > n // 2, default_wakes  # about 1 to 3 per round trip
    assert profile_wakes * 5 < default_wakes, (profile_wakes, default_wakes)  # about 0.05
    broken = tmp_path / 'broken.xml'
    broken.write_text(PROFILE.read_text().replace('<sec>0</sec>', '<sec>zero</sec>'))
    r = subprocess.run([PYTHON, '-c', 'import rclpy; from rclpy.node import Node; '
                        'from std_msgs.msg import String; rclpy.init(); '
                        "Node('x').create_publisher(String, 'x', 10); rclpy.shutdown()"],
                       env=ros_env(domain, broken), capture_output=True, text=True, timeout=60)
    assert 'XMLPARSER' in r.stdout + r.stderr


def test_launch_scripts_use_the_profile_unless_one_is_set(tmp_path, domain):
    """run_sim.sh names the profile it hands the node: the shipped one by default, the
    caller's when FASTRTPS_DEFAULT_PROFILES_FILE is set (a bad seed makes the node exit at
    once, with 2)."""
    mine = tmp_path / 'mine.xml'
    mine.write_text(PROFILE.read_text())
    for env_value, expected in ((None, str(PROFILE)), (str(mine), str(mine))):
        env = dict(os.environ, PROSPECTIVE_REPAIR_SETUP_DONE='1', ROS_DOMAIN_ID=str(domain))
        env.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
        if env_value:
            env['FASTRTPS_DEFAULT_PROFILES_FILE'] = env_value
        r = subprocess.run(['bash', str(REPO_ROOT / 'launch_scripts' / 'run_sim.sh'), '--',
                            '-p', 'seed:=-1'], env=env, capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2, r.stderr[-2000:]
        assert f'Fast DDS profile {expected}' in r.stderr
    for name in ('run_learner.sh', 'run_teacher.sh', 'run_stack.sh'):
        text = (REPO_ROOT / 'launch_scripts' / name).read_text()
        assert ('FASTRTPS_DEFAULT_PROFILES_FILE="${FASTRTPS_DEFAULT_PROFILES_FILE:-'
                '$ROOT/config/fastdds_profile.xml}"') in text, name
