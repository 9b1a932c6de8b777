"""The ``recorder`` node with real rclpy and real MCAP files: in one process (private Context),
every message published is in the bag, in order, with the latched ones sent before it joined;
with the real nodes in separate processes the bag's counts equal the publishers' counts and
the bag has the rosbag2 layout; SIGINT and SIGTERM finish the bag; after a SIGKILL the bag is
read up to its last complete chunk and analysed. Each test has its own ROS_DOMAIN_ID (150-199)
with localhost discovery, and every process is stopped by its pid, also when a test fails."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path
import signal
import subprocess
import time

import pytest
import rclpy
from rclpy.parameter import Parameter

from prospective_repair.bag import analyze, BagError, PROJECT_TOPICS
from prospective_repair.bag.completeness import CHECKED
from prospective_repair.bag.reader import open_bag
from prospective_repair.core.config import ConfigError
from prospective_repair.nodes.recorder import Recorder

from bag_support import check_rosbag2_layout, CLASSES, fake_run, QOS_OF
from recorder_support import recorder_cmd, reserved_domain, Ros, ros_env
from ros_support import SCRIPTS


def wait_for(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f'timed out after {timeout} s waiting for {what}'
        time.sleep(0.05)


class FakeStack:
    """Publishers of the project's topics with the nodes' QoS, in a node of its own."""

    def __init__(self, ros: Ros):
        self.node = ros.add(rclpy.create_node('fake_stack', context=ros.context))
        self.pubs = {t: self.node.create_publisher(CLASSES[PROJECT_TOPICS[t]], t, QOS_OF[t])
                     for t in PROJECT_TOPICS}

    def matched(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.pubs.values())


# -- in one process -----------------------------------------------------------------------------
def test_recorder_records_every_message_in_order(tmp_path):
    run = fake_run(episodes=10)
    out = tmp_path / 'rec.mcap'
    with reserved_domain(0) as domain:
        ros = Ros(domain)
        try:
            stack = FakeStack(ros)
            stack.pubs['map'].publish(run[0][2])  # latched, before the recorder exists
            rec = ros.add(Recorder(context=ros.context, parameter_overrides=[
                Parameter('output', value=str(out)), Parameter('chunk_size', value=4096),
                Parameter('log_period', value=0.0)]))
            ros.spin_until(lambda: stack.matched() and '/map' in rec.writer.topics, 10,
                           'the recorder to match every publisher and take the latched map')
            ros.spin_for(0.3)  # the recorder has matched the publishers, and they it
            for topic, _, data in run[1:]:
                name = '/' + topic
                before = rec.writer.topics[name].count if name in rec.writer.topics else 0
                stack.pubs[topic].publish(data)
                ros.spin_until(lambda: name in rec.writer.topics
                               and rec.writer.topics[name].count > before, 5, f'{name}')
            rec.request_stop('the test')
            ros.spin_until(rec.done.done, 5, 'the recorder to drain')
            rec.close()
            assert rec.counts() == {'/' + t: sum(1 for x, _, _ in run if x == t)
                                    for t in PROJECT_TOPICS}
        finally:
            ros.close()
    bag = open_bag(out)
    assert bag.complete
    assert [(m.topic, m.data) for m in bag.messages()] == [('/' + t, d) for t, _, d in run]
    check_rosbag2_layout(out)
    assert bag.topics['/map'].offered_qos[0]['durability'] == 'transient_local'
    assert bag.topics['/observation'].offered_qos[0]['durability'] == 'volatile'
    assert bag.topics['/observation'].offered_qos[0]['history'] == 'unknown'


def test_recorder_says_ready_once_the_named_topics_have_publishers(tmp_path):
    """ready_topics: the recorder waits for a publisher on each of them (run_stack.sh starts
    the teacher on its 'ready' line); one that is not recorded is refused."""
    with reserved_domain(3) as domain:
        ros = Ros(domain)
        try:
            rec = ros.add(Recorder(context=ros.context, parameter_overrides=[
                Parameter('output', value=str(tmp_path / 'r.mcap')),
                Parameter('ready_topics', value='observation, action'),
                Parameter('log_period', value=0.0)]))
            fake = ros.add(rclpy.create_node('fake_sim', context=ros.context))
            fake.create_publisher(CLASSES[PROJECT_TOPICS['observation']], 'observation',
                                  QOS_OF['observation'])
            ros.spin_until(lambda: rec.subs[0].get_publisher_count() > 0, 10, 'the match')
            ros.spin_for(0.5)
            assert rec.session.waiting_for == ['/observation', '/action']
            fake.create_publisher(CLASSES[PROJECT_TOPICS['action']], 'action', QOS_OF['action'])
            ros.spin_until(lambda: not rec.session.waiting_for, 10, "the recorder's ready line")
            with pytest.raises(ConfigError, match="ready_topics: 'map' is not a recorded topic"):
                Recorder(context=ros.context, parameter_overrides=[
                    Parameter('output', value=str(tmp_path / 's.mcap')),
                    Parameter('topics', value='observation,action'),
                    Parameter('ready_topics', value='action,map')])
            assert not (tmp_path / 's.mcap').exists()  # refused before it wrote anything
            rec.request_stop('the test')
            ros.spin_until(rec.done.done, 5, 'the recorder to drain')
            rec.close()
        finally:
            ros.close()


def test_recorder_refuses_bad_parameters(tmp_path):
    with reserved_domain(1) as domain:
        ros = Ros(domain)
        try:
            for params, err, match in (
                    ([Parameter('topics', value='observation,nope')], ConfigError,
                     "unknown topic 'nope'"),
                    ([Parameter('compression', value='gzip')], ConfigError, "'gzip'"),
                    ([Parameter('chunk_size', value=10)], ConfigError, 'chunk_size'),
                    ([Parameter('run_id', value='a/b')], ConfigError, 'not a file name')):
                with pytest.raises(err, match=match):
                    Recorder(context=ros.context, parameter_overrides=[
                        Parameter('output', value='' if params[0].name == 'run_id' else
                                  str(tmp_path / 'x.mcap')), *params])
            (tmp_path / 'exists.mcap').write_bytes(b'keep me')
            with pytest.raises(BagError, match='exists already'):
                Recorder(context=ros.context,
                         parameter_overrides=[Parameter('output', value=str(tmp_path /
                                                                           'exists.mcap'))])
            assert (tmp_path / 'exists.mcap').read_bytes() == b'keep me'
        finally:
            ros.close()
    with reserved_domain(2) as domain:
        r = subprocess.run(recorder_cmd(tmp_path / 'y.mcap', 'topics:=nope'), env=ros_env(domain),
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "refusing to start: parameter topics: unknown topic 'nope'" \
        in r.stderr and 'Traceback' not in r.stderr


def test_sigterm_finishes_the_bag(tmp_path, procs):
    out = tmp_path / 'term.mcap'
    with reserved_domain(3) as domain:
        p = procs.start(recorder_cmd(out), tmp_path / 'rec.log', ros_env(domain))
        wait_for(lambda: 'recording 9 topics' in (tmp_path / 'rec.log').read_text(), 30,
                 'the recorder to start')
        assert procs.stop(p, signal.SIGTERM) == 0
    log = (tmp_path / 'rec.log').read_text()
    assert 'stopping on SIGTERM' in log and f'wrote {out}: 0 messages' in log
    assert open_bag(out).complete


# -- with the real nodes in separate processes -------------------------------------------------
# Several processes on 2 shared cores: a run starved by other load may time out; retry once.
@pytest.mark.flaky(reruns=1)
def test_recorder_with_the_real_nodes_drops_nothing(small_inputs, procs, tmp_path):
    """gridworld_sim, learner and teacher on the two-door map (120 episodes) recorded by the
    recorder: every topic's count in the bag equals what its publisher sent, the bag has the
    rosbag2 layout, SIGINT finishes it, and its rewards are the teacher's."""
    inp, out = small_inputs, small_inputs['out']
    bag_path = tmp_path / 'stack.mcap'
    with reserved_domain(4) as domain:
        env = ros_env(domain)
        common_args = ['--seed', '0', '--domain-id', str(domain), '--out', str(out)]
        sim = procs.start([str(SCRIPTS / 'run_sim.sh'), '--map', str(inp['map']),
                           '--curriculum', str(inp['curriculum']), '--learning',
                           str(inp['learning']), *common_args], tmp_path / 'sim.log', env)
        learner = procs.start([str(SCRIPTS / 'run_learner.sh'), '--learning',
                               str(inp['learning']), *common_args], tmp_path / 'learner.log',
                              env)
        rec = procs.start(recorder_cmd(bag_path, 'log_period:=0.0'), tmp_path / 'rec.log', env)
        wait_for(lambda: 'learner connected' in (tmp_path / 'sim.log').read_text()
                 and 'recording 9 topics' in (tmp_path / 'rec.log').read_text(), 30,
                 'the simulator, the learner and the recorder')
        # The run starts with the teacher's first command: by then the recorder has matched
        # the simulator's and the learner's publishers (a volatile message sent before that
        # would not reach it; see the issue notes). The teacher waits until the recorder
        # subscribes to its topics (as run_stack.sh has it do): a teacher that once finished
        # its 120 episodes before the recorder had seen it left no command in the bag.
        time.sleep(2.0)
        teacher = procs.start([str(SCRIPTS / 'run_teacher.sh'), '--map', str(inp['map']),
                               '--curriculum', str(inp['curriculum']), '--episodes', '120',
                               *common_args, '--', '-p', 'wait_for_subscriber:=recorder'],
                              tmp_path / 'teacher.log', env)
        assert teacher.wait(90) == 0, (tmp_path / 'teacher.log').read_text()[-2000:]
        assert procs.stop(sim, signal.SIGINT) == 0
        assert procs.stop(learner, signal.SIGINT) == 0
        assert procs.stop(rec, signal.SIGINT) == 0
    sim_j = json.loads((out / 'sim.json').read_text())
    lr_j = json.loads((out / 'learner.json').read_text())
    t_j = json.loads((out / 'teacher.json').read_text())
    counts = check_rosbag2_layout(bag_path)
    # Each count is what its publisher sent (re-sent messages included).
    assert counts['/observation'] == sim_j['last_seq'] + 1 + sim_j['resent_observations'] \
        == lr_j['observations']
    assert counts['/action'] == sim_j['actions'] >= lr_j['actions']
    assert counts['/episode_stats'] == sim_j['episodes'] + sim_j['resent_stats']
    assert counts['/learner_events'] == lr_j['episodes'] == 120
    commands = {int(o.data[0]) for _, o in open_bag(bag_path).decoded(['command'])}
    assert commands == set(range(120))
    assert counts['/command'] == sim_j['commands']
    assert counts['/curriculum_status'] == len(t_j['stage_starts']) + 1
    assert counts['/map'] == 1 and counts['/world_markers'] > 0 and counts['/policy_markers'] > 0
    bag = open_bag(bag_path)
    seqs = [int(o.data[0]) for _, o in bag.decoded(['observation'])]
    assert sorted(set(seqs)) == list(range(sim_j['last_seq'] + 1))
    run = analyze.read_run(bag_path)
    assert run.reward.tolist() == t_j['reward'] and run.steps.tolist() == t_j['steps']
    summary = analyze.summarize(run)
    assert [s['first_episode'] for s in summary['stages']] == t_j['stage_starts']
    log = (tmp_path / 'rec.log').read_text()
    assert 'stopping on SIGINT' in log and 'the middleware reported 0 lost' in log
    assert 'message(s) lost' not in log
    assert analyze.read_run(bag_path).completeness['complete']


def stalled_run(inp: dict, procs, tmp_path: Path, domain: int, name: str, *node_params: str):
    """The real nodes on the two-door map (60 episodes), their whole run made while the
    recorder is stopped (SIGSTOP: a recorder that gets no CPU, or whose disk stalls, takes
    nothing); it is let go (SIGCONT) once the teacher is done. Returns the bag, the recorder's
    log and the simulator's report."""
    env = ros_env(domain)
    out = tmp_path / name
    args = ['--seed', '0', '--domain-id', str(domain), '--out', str(out)]
    extra = ['--', *sum((['-p', p] for p in node_params), [])] if node_params else []
    bag_path = tmp_path / f'{name}.mcap'
    rec = procs.start(recorder_cmd(bag_path, 'log_period:=0.0',
                                   'ready_topics:=observation,action,episode_stats,'
                                   'learner_events'), tmp_path / f'{name}_rec.log', env)
    sim = procs.start([str(SCRIPTS / 'run_sim.sh'), '--map', str(inp['map']), '--curriculum',
                       str(inp['curriculum']), '--learning', str(inp['learning']), *args,
                       *extra], tmp_path / f'{name}_sim.log', env)
    learner = procs.start([str(SCRIPTS / 'run_learner.sh'), '--learning', str(inp['learning']),
                           *args, *extra], tmp_path / f'{name}_learner.log', env)
    wait_for(lambda: '[recorder]: ready:' in (tmp_path / f'{name}_rec.log').read_text(), 60,
             'the recorder to match the publishers')
    time.sleep(0.5)
    rec.send_signal(signal.SIGSTOP)
    try:
        teacher = procs.start([str(SCRIPTS / 'run_teacher.sh'), '--map', str(inp['map']),
                               '--curriculum', str(inp['curriculum']), '--episodes', '60',
                               *args, '--', '-p', 'exit_when_done:=false'],
                              tmp_path / f'{name}_teacher.log', env)
        wait_for(lambda: (out / 'teacher.json').exists() or teacher.poll() is not None, 90,
                 'the teacher to finish the 60 episodes')
    finally:
        rec.send_signal(signal.SIGCONT)
    time.sleep(2.0)  # the recorder discovers the teacher it has not seen yet
    # Stopped with SIGINT, each node waits until every subscriber acknowledged what it sent
    # (the recorder is repaired from the publishers' history at their next heartbeat).
    for p in (teacher, sim, learner):
        assert procs.stop(p, signal.SIGINT) == 0
    assert procs.stop(rec, signal.SIGINT) == 0
    return bag_path, (tmp_path / f'{name}_rec.log').read_text(), \
        json.loads((out / 'sim.json').read_text())


@pytest.mark.flaky(reruns=1)
def test_a_stalled_recorder_loses_nothing_and_a_loss_is_reported(small_inputs, procs, tmp_path):
    """The publishers keep what the recorder has not acknowledged (the lock-step ones a deep
    history, LOCKSTEP_DEPTH), so a recorder stopped for a whole run still records all of it.
    With the old depth of 100 the same stall loses observations and actions: the recorder logs
    what the middleware reports lost, and the completeness check names the missing ranges."""
    with reserved_domain(6) as domain:
        bag, log, sim = stalled_run(small_inputs, procs, tmp_path, domain, 'deep')
        rep = analyze.read_run(bag).completeness
        assert rep['complete'], rep
        assert rep['topics']['observation']['present'] == sim['last_seq'] + 1 > 1000
        # (world_markers keep only their latest message, a snapshot: what the stall skipped
        # of them is reported lost, and is not part of a complete run)
        assert not [t for t in CHECKED if f'message(s) lost on /{t} ' in log], log[-3000:]

        bag, log, sim = stalled_run(small_inputs, procs, tmp_path, domain, 'shallow',
                                    'lockstep_depth:=100')
    rep = analyze.read_run(bag).completeness
    obs = rep['topics']['observation']
    assert not rep['complete'] and obs['missing'] > 0 and obs['unexplained'] == obs['missing']
    assert obs['present'] + obs['missing'] == sim['last_seq'] + 1
    assert 'message(s) lost on /observation' in log
    reported = int(log.split('the middleware reported ')[1].split(' lost')[0])
    assert reported >= obs['missing']  # every lost observation was reported (and actions)
    meta = open_bag(bag).recording
    assert meta['finished'] == 'true' and '/observation=' in meta['lost']


def test_a_stalled_disk_does_not_stop_the_taking(tmp_path, monkeypatch):
    """While the disk is slow (every write of the bag file takes 0.2 s), the recorder's
    executor thread goes on taking messages from the middleware into its queue; once the disk
    catches up, all of them are in the bag, in order."""
    from prospective_repair.bag import writer as bw
    run = fake_run(episodes=20)
    out = tmp_path / 'slow.mcap'
    stalled = {'on': False}
    real_write = bw._FileSink.write

    def slow_write(self, data):
        if stalled['on']:
            time.sleep(0.2)
        return real_write(self, data)

    monkeypatch.setattr(bw._FileSink, 'write', slow_write)
    with reserved_domain(7) as domain:
        ros = Ros(domain)
        try:
            stack = FakeStack(ros)
            rec = ros.add(Recorder(context=ros.context, parameter_overrides=[
                Parameter('output', value=str(out)), Parameter('chunk_size', value=1024),
                Parameter('flush_period', value=0.0), Parameter('log_period', value=0.0)]))
            ros.spin_until(stack.matched, 10, 'the recorder to match every publisher')
            ros.spin_for(0.3)
            stalled['on'] = True
            for topic, _, data in run:
                stack.pubs[topic].publish(data)
                ros.executor.spin_once(timeout_sec=0.0005)
            # Every message is taken from the middleware while the disk has written few.
            ros.spin_until(lambda: rec.session.taken == len(run), 20,
                           'the recorder to take everything')
            assert rec.writer.message_count < len(run) and rec.out.queued_bytes > 0
            stalled['on'] = False
            ros.spin_until(lambda: rec.writer.message_count == len(run), 30,
                           'the writer to catch up')
            rec.request_stop('the test')
            ros.spin_until(rec.done.done, 5, 'the recorder to drain')
            rec.close()
        finally:
            ros.close()
    bag = open_bag(out)
    assert [(m.topic, m.data) for m in bag.messages()] == [('/' + t, d) for t, _, d in run]


def test_sigkill_loses_at_most_the_open_chunk(tmp_path, procs):
    """The recorder killed mid-run: the bag is read up to its last complete chunk, what it
    holds is exactly the start of what was published, the loss is within one chunk, and
    prospective-analyze summarises the episodes it holds."""
    chunk = 8192
    run = fake_run(episodes=40)
    out = tmp_path / 'killed.mcap'
    with reserved_domain(5) as domain:
        rec = procs.start(recorder_cmd(out, f'chunk_size:={chunk}', 'flush_period:=0.0',
                                       'log_period:=0.0'), tmp_path / 'rec.log', ros_env(domain))
        ros = Ros(domain)
        try:
            stack = FakeStack(ros)
            ros.spin_until(stack.matched, 30, 'the recorder to subscribe')
            time.sleep(0.5)
            for i, (topic, _, data) in enumerate(run):
                stack.pubs[topic].publish(data)
                if i % 20 == 19:
                    time.sleep(0.004)  # about 4000 messages a second
            time.sleep(0.5)  # everything delivered; the open chunk is still in memory
            rec.send_signal(signal.SIGKILL)
            rec.wait(10)
        finally:
            ros.close()
    bag = open_bag(out)
    assert not bag.complete and 'unfinished bag' in bag.notes[0]
    got = [(m.topic, m.data) for m in bag.messages()]
    # Between processes the middleware pads a serialized message to a multiple of 4 bytes.
    sent = [('/' + t, d + b'\0' * (-len(d) % 4)) for t, _, d in run]
    assert got == sent[:len(got)] and len(got) > len(sent) // 2
    lost = sent[len(got):]
    lost_bytes = sum(len(d) for _, d in lost)
    assert 0 < lost_bytes <= chunk  # the open chunk, no more
    print(f'\nSIGKILL: {len(got)} of {len(sent)} messages in the bag, {len(lost)} lost '
          f'({lost_bytes} bytes of messages, chunk_size {chunk}); file {out.stat().st_size} '
          f'bytes, {bag.chunks} complete chunks')
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = analyze.main([str(out), '--out', str(tmp_path / 'killed.png')])
    assert code == 0 and (tmp_path / 'killed.png').is_file()
    assert 'unfinished bag' in stderr.getvalue() and 'unfinished bag' in stdout.getvalue()
    n_stats = sum(1 for t, _ in got if t == '/episode_stats')
    assert f'{n_stats} episodes (0..{n_stats - 1})' in stdout.getvalue()


def test_a_publisher_with_an_incompatible_qos_is_reported(tmp_path):
    """A best-effort publisher on a topic the recorder subscribes to reliably: the middleware
    reports the mismatch, the recorder logs it and counts it in the bag's metadata."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    out = tmp_path / 'qos.mcap'
    with reserved_domain(8) as domain:
        ros = Ros(domain)
        try:
            rec = ros.add(Recorder(context=ros.context, parameter_overrides=[
                Parameter('output', value=str(out)), Parameter('topics', value='episode_stats'),
                Parameter('log_period', value=0.0)]))
            node = ros.add(rclpy.create_node('best_effort', context=ros.context))
            node.create_publisher(String, 'episode_stats', QoSProfile(
                depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
            ros.spin_until(lambda: rec.session.incompatible['/episode_stats'] > 0, 10,
                           'the incompatible-QoS report')
            rec.request_stop('the test')
            ros.spin_until(rec.done.done, 5, 'the recorder to drain')
            rec.close()
        finally:
            ros.close()
    assert open_bag(out).recording['incompatible_qos'] == '/episode_stats=1'
