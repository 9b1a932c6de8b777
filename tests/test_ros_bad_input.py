"""Bad input (issue 4 item 7): each node gets a few hundred malformed or out-of-range messages
mixed with good ones from a real rclpy publisher. Every bad one is logged and counted and
changes nothing; every good one is handled; the node keeps running."""

from __future__ import annotations

from collections.abc import Callable
import json
import os
from pathlib import Path
import random
import time

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray, Int32MultiArray, String

from prospective_repair.cli import domains
from prospective_repair.core.config import WorldConfig
from prospective_repair.core.gridmap import parse_map
from prospective_repair.core.seeding import LAYOUT, stream
from prospective_repair.core.world import draw_indicators, GridWorld
from prospective_repair.nodes import messages, qos, reports, runtime
from prospective_repair.nodes.gridworld_sim import GridworldSim
from prospective_repair.nodes.learner import LearnerNode
from prospective_repair.nodes.teacher import TeacherNode

from conftest import TWO_DOOR_MAP

CURRICULUM = ('name: tiny\nepisodes: 1000\nadvance: {window: 5}\n'
              'defaults: {min_episodes: 5, max_episodes: 10}\n'
              'stages: [{name: all_open, buttons_live: false}, {name: close_door_1, closed: [1]},'
              ' {name: random, p_closed: 0.5}]\n')
N_BAD = 300


class Ros:
    """A private Context on a reserved domain, one executor, the nodes added to it."""

    def __init__(self):
        self.domain, self._fd = domains.reserve_domain_id()
        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain)
        self.executor = runtime.make_executor(self.context)
        self.nodes = []

    def add(self, node):
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def spin_until(self, done: Callable[[], bool], timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < deadline, f'timed out after {timeout} s'
            self.executor.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        for node in self.nodes:
            self.executor.remove_node(node)
        deadline = time.monotonic() + 0.1
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
        for node in self.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        os.close(self._fd)


@pytest.fixture
def ros(monkeypatch):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    r = Ros()
    try:
        yield r
    finally:
        r.close()


@pytest.fixture
def map_file(tmp_path: Path) -> Path:
    path = tmp_path / 'two_doors.txt'
    path.write_text(TWO_DOOR_MAP, encoding='utf-8')
    return path


def params(**kw) -> list[Parameter]:
    return [Parameter(k.replace('__', '.'), value=v) for k, v in kw.items()]


def send(ros: Ros, pub, msg, received: Callable[[], int]) -> None:
    """Publish one message and spin until the node has taken it (so none is dropped)."""
    n = received()
    pub.publish(msg)
    ros.spin_until(lambda: received() > n, timeout=5.0)


def test_simulator_ignores_bad_actions_and_commands(ros, map_file):
    sim = ros.add(GridworldSim(context=ros.context, parameter_overrides=params(
        map_file=str(map_file), resend_timeout=30.0, log_period=0.0, marker_rate=0.0)))
    fake = ros.add(rclpy.create_node('fake_learner', context=ros.context))
    obs: list = []
    fake.create_subscription(Float64MultiArray, 'observation', lambda m: obs.append(
        messages.decode_observation(m)), qos.LOCKSTEP_QOS)
    act_pub = fake.create_publisher(Int32MultiArray, 'action', qos.LOCKSTEP_QOS)
    cmd_pub = fake.create_publisher(Int32MultiArray, 'command', qos.LATCHED_QOS)
    got_action = lambda: sim.session.counts['actions']  # noqa: E731
    got_command = lambda: sim.session.counts['commands']  # noqa: E731
    # Episode 0 waits for its command; a bad one first, then the good one.
    ros.spin_until(lambda: sim.session.state == 'waiting_command')
    send(ros, cmd_pub, Int32MultiArray(data=[0, 0, 1, 9]), got_command)  # unknown door 9
    assert not obs
    send(ros, cmd_pub, Int32MultiArray(data=messages.encode_command(0, 0, True, [])), got_command)
    ros.spin_until(lambda: len(obs) == 1)
    rng = random.Random(1)
    bad_actions = bad_commands = good = 0
    episode = 0
    while bad_actions + bad_commands < N_BAD:
        o = obs[-1]
        p = o.percept
        if p.episode_end:  # the next episode waits for its command
            episode += 1
            send(ros, cmd_pub, Int32MultiArray(data=messages.encode_command(
                episode, 0, True, [1] if episode % 2 else [])), got_command)
            ros.spin_until(lambda: obs[-1].percept.episode == episode)
            continue
        kind = rng.randrange(4)
        if kind == 0:
            good += 1
            n = len(obs)
            send(ros, act_pub, Int32MultiArray(data=messages.encode_action(
                o.seq, p.episode, p.step, rng.randrange(4), None)), got_action)
            ros.spin_until(lambda: len(obs) > n)
        elif kind == 1:
            bad_commands += 1
            data = rng.choice([[episode + 1, 0, 1, 3], [episode + 1, -5, 1], [episode + 1, 0, 2],
                               [episode + 1], [episode + 1, 0, 1, 1, 1], [-7, 0, 1],
                               [episode + 1, 0, 1, 1, 2, 3]])
            send(ros, cmd_pub, Int32MultiArray(data=data), got_command)
        else:
            bad_actions += 1
            data = rng.choice([
                [o.seq, p.episode, p.step, 7, -1, -1, -1],  # unknown action
                [o.seq, p.episode, p.step, -1, -1, -1, -1],
                [o.seq, p.episode, p.step, 1],  # wrong length
                [o.seq, p.episode, p.step, 1, 40, 2, 0],  # watch outside the map
                [o.seq, p.episode, p.step, 1, 2, 2, 5],  # no such indicator bit
                [o.seq + 5, p.episode, p.step, 1, -1, -1, -1],  # answers the future
                [o.seq, p.episode + 3, p.step, 1, -1, -1, -1],  # wrong episode
                [o.seq, p.episode, p.step + 2, 1, -1, -1, -1],  # wrong step
                [-1, p.episode, p.step, 1, -1, -1, -1],
            ])
            send(ros, act_pub, Int32MultiArray(data=data), got_action)
    # each good action moved the world once, no bad one did
    assert sim.session.counts['steps'] == good
    assert sim.bad.counts['action'] == bad_actions
    assert sim.bad.counts['command'] == bad_commands + 1
    assert sim.session.counts['episodes'] == episode
    seqs = [o.seq for o in obs]
    assert seqs == list(range(len(obs)))  # one observation per good action, plus resets
    assert rclpy.ok(context=ros.context)


def test_learner_ignores_bad_observations(ros, map_file):
    learner = ros.add(LearnerNode(context=ros.context, parameter_overrides=params(
        log_period=0.0, policy_marker_period=0.0)))
    fake = ros.add(rclpy.create_node('fake_sim', context=ros.context))
    actions: list = []
    fake.create_subscription(Int32MultiArray, 'action', lambda m: actions.append(
        messages.decode_action(m, 11, 5, 2)), qos.LOCKSTEP_QOS)
    obs_pub = fake.create_publisher(Float64MultiArray, 'observation', qos.LOCKSTEP_QOS)
    ros.spin_until(lambda: obs_pub.get_subscription_count() > 0)
    gmap = parse_map(TWO_DOOR_MAP, 'two_doors.txt')
    world = GridWorld(gmap, draw_indicators(gmap, stream(0, 0, LAYOUT), 3),
                      WorldConfig(step_cap=60))
    got = lambda: learner.session.counts['observations']  # noqa: E731
    rng = random.Random(2)
    seq, bad, good = 0, 0, 0
    p = world.reset(0, True)
    data = messages.encode_observation(seq, 0, gmap.width, gmap.height, p)

    def send_good(data) -> None:
        nonlocal good
        good += 1
        n = len(actions)
        send(ros, obs_pub, Float64MultiArray(data=data), got)
        if not p.episode_end:
            ros.spin_until(lambda: len(actions) > n)

    send_good(data)
    while bad < N_BAD:
        if rng.random() < 0.3:
            if p.episode_end:
                p = world.reset(rng.randrange(4), True)
            else:
                a = actions[-1]
                assert a.seq == seq
                p = world.step(a.action, a.watch)
            seq += 1
            data = messages.encode_observation(seq, 0, gmap.width, gmap.height, p)
            send_good(data)
            continue
        bad += 1
        broken = list(data)
        broken[0] = seq + 1  # would be the next one, were it valid
        i, v = rng.choice([(8, float('nan')), (6, float('nan')), (6, 99.0), (7, -3.0),
                           (14, 2.0), (13, 5.0), (2, 0.5), (1, float('inf')), (4, 0.0),
                           (9, 2.0), (10, -1.0), (15, float('-inf')), (3, -1.0)])
        broken[i] = v
        if rng.random() < 0.1:
            broken = broken[:rng.randrange(14)]  # wrong length
        send(ros, obs_pub, Float64MultiArray(data=broken), got)
    assert learner.bad.counts['observation'] == bad
    assert learner.session.counts['actions'] == len(actions)
    assert learner.session.counts['gaps'] == learner.session.counts['duplicates'] == 0
    # A repeat of the last good observation is answered with the same action, learning nothing.
    n = len(actions)
    if not p.episode_end:
        send(ros, obs_pub, Float64MultiArray(data=data), got)
        ros.spin_until(lambda: len(actions) > n)
        assert actions[-1] == actions[-2] and learner.session.counts['duplicates'] == 1
    # A simulator restarted from a state saved just before its last observation starts the cut
    # episode again at the same seq: that is a new observation (an episode start), answered
    # for itself, not a repeat of the old one (whose answer the simulator would refuse).
    if not p.episode_end:
        n, restarts = len(actions), learner.session.counts['restarts']
        again = world.reset(0, True)
        send(ros, obs_pub, Float64MultiArray(data=messages.encode_observation(
            seq, 0, gmap.width, gmap.height, again)), got)
        ros.spin_until(lambda: len(actions) > n)
        assert (actions[-1].seq, actions[-1].episode, actions[-1].step) == \
            (seq, again.episode, 0)
        assert learner.session.counts['restarts'] == restarts + 1
        assert learner.session.counts['duplicates'] == 1
    assert rclpy.ok(context=ros.context)


def test_teacher_ignores_bad_stats_and_event_reports(ros, map_file, tmp_path):
    cur = tmp_path / 'tiny.yaml'
    cur.write_text(CURRICULUM, encoding='utf-8')
    teacher = ros.add(TeacherNode(context=ros.context, parameter_overrides=params(
        map_file=str(map_file), curriculum_file=str(cur), log_period=0.0)))
    fake = ros.add(rclpy.create_node('fake_sim_and_learner', context=ros.context))
    commands: list = []
    fake.create_subscription(Int32MultiArray, 'command', lambda m: commands.append(
        messages.decode_command(m, ('1', '2'), 3)), qos.LATCHED_QOS)
    stats_pub = fake.create_publisher(String, 'episode_stats', qos.REPORT_QOS)
    events_pub = fake.create_publisher(String, 'learner_events', qos.EVENTS_QOS)
    ros.spin_until(lambda: len(commands) == 1)
    got_stats = lambda: teacher.session.counts['stats']  # noqa: E731
    got_report = lambda: teacher.session.counts['reports']  # noqa: E731
    rng = random.Random(3)
    bad_stats = bad_reports = 0
    while bad_stats + bad_reports < N_BAD:
        e = len(commands) - 1
        c = commands[-1]
        stats = {'episode': e, 'stage': c.stage, 'steps': 10, 'reward': 0.91, 'success': True}
        report = {'episode': e, 'events': [{'event': 'failure', 'episode': e,
                                            'stage': c.stage}] if e % 3 == 0 else []}
        r = rng.random()
        if r < 0.15:  # a good episode: its statistics and the learner's report, in any order
            n = len(commands)
            pairs = [(stats_pub, reports.json_msg(stats), got_stats),
                     (events_pub, reports.json_msg(report), got_report)]
            rng.shuffle(pairs)
            for pub, msg, got in pairs:
                send(ros, pub, msg, got)
            ros.spin_until(lambda: len(commands) > n)
        elif r < 0.4:
            bad_reports += 1
            text = rng.choice(['{"episode": 3}', '[1, 2]', 'not json', '{"episode": -1, '
                               '"events": []}', json.dumps({'episode': e, 'events': [5]}),
                               json.dumps({'episode': e, 'events': [{'name': 'x'}]}),
                               json.dumps({'episode': e, 'events': 'failure'}),
                               json.dumps({'episode': True, 'events': []})])
            send(ros, events_pub, String(data=text), got_report)
        else:
            bad_stats += 1
            broken = dict(stats)
            key, value = rng.choice([('stage', 42), ('stage', -1), ('steps', -3),
                                     ('steps', 2.5), ('reward', 'NaN'), ('success', 'yes'),
                                     ('episode', e + 5), ('episode', None), ('reward', None)])
            broken[key] = value
            text = json.dumps(broken).replace('"NaN"', 'NaN')
            if rng.random() < 0.1:
                text = rng.choice(['{', '"just a string"', json.dumps({'episode': e})])
            send(ros, stats_pub, String(data=text), got_stats)
    assert teacher.bad.counts['episode_stats'] == bad_stats
    assert teacher.bad.counts['learner_events'] == bad_reports
    assert teacher.session.expected == len(commands) - 1  # one command per good episode
    assert [c.episode for c in commands] == list(range(len(commands)))
    assert np.all(teacher.session.reward[:teacher.session.expected] == 0.91)
    assert teacher.session.counts['events'] == len(range(0, teacher.session.expected, 3))
    assert rclpy.ok(context=ros.context) and not teacher.done.done()


def test_teacher_waits_for_both_reports_of_an_episode(ros, map_file, tmp_path):
    """The statistics alone do not advance the teacher: it records an episode once the
    learner's report for it is in, whichever comes first."""
    cur = tmp_path / 'tiny.yaml'
    cur.write_text(CURRICULUM, encoding='utf-8')
    teacher = ros.add(TeacherNode(context=ros.context, parameter_overrides=params(
        map_file=str(map_file), curriculum_file=str(cur), log_period=0.0)))
    fake = ros.add(rclpy.create_node('fake_sim_and_learner', context=ros.context))
    stats_pub = fake.create_publisher(String, 'episode_stats', qos.REPORT_QOS)
    events_pub = fake.create_publisher(String, 'learner_events', qos.EVENTS_QOS)
    ros.spin_until(lambda: stats_pub.get_subscription_count() > 0
                   and events_pub.get_subscription_count() > 0)
    stats = {'episode': 0, 'stage': 0, 'steps': 10, 'reward': 0.91, 'success': True}
    send(ros, stats_pub, reports.json_msg(stats), lambda: teacher.session.counts['stats'])
    assert teacher.session.expected == 0
    send(ros, events_pub, reports.json_msg({'episode': 1, 'events': []}),
         lambda: teacher.session.counts['reports'])
    assert teacher.session.expected == 0  # a report for a later episode is kept, not used
    send(ros, events_pub, reports.json_msg({'episode': 0, 'events': []}),
         lambda: teacher.session.counts['reports'])
    assert teacher.session.expected == 1
    send(ros, stats_pub, reports.json_msg({**stats, 'episode': 1}),
         lambda: teacher.session.counts['stats'])
    assert teacher.session.expected == 2


def test_teacher_goes_on_when_a_learner_report_never_comes(ros, map_file, tmp_path):
    """A learner killed between an episode's end and its report: after report_timeout the
    teacher records the episode without events, warns, counts it, and sends the next command."""
    cur = tmp_path / 'tiny.yaml'
    cur.write_text(CURRICULUM, encoding='utf-8')
    teacher = ros.add(TeacherNode(context=ros.context, parameter_overrides=params(
        map_file=str(map_file), curriculum_file=str(cur), log_period=0.0,
        report_timeout=0.5)))
    fake = ros.add(rclpy.create_node('fake_sim', context=ros.context))
    commands: list = []
    fake.create_subscription(Int32MultiArray, 'command', commands.append, qos.LATCHED_QOS)
    stats_pub = fake.create_publisher(String, 'episode_stats', qos.REPORT_QOS)
    ros.spin_until(lambda: stats_pub.get_subscription_count() > 0 and commands)
    stats = {'episode': 0, 'stage': 0, 'steps': 10, 'reward': 0.91, 'success': True}
    for _ in range(3):  # the simulator re-sends its statistics while it waits
        send(ros, stats_pub, reports.json_msg(stats), lambda: teacher.session.counts['stats'])
        assert teacher.session.expected == 0
    ros.spin_until(lambda: teacher.session.expected == 1, timeout=5.0)
    assert teacher.session.counts['missing_reports'] == 1
    ros.spin_until(lambda: commands[-1].data[0] == 1, timeout=5.0)  # episode 1's command


def test_nodes_ignore_bytes_that_are_no_message(ros, map_file):
    """Raw payloads that are not the topic's type at all (published as bytes, so no serializer
    stands between): each is logged and counted, and a good message afterwards still works."""
    sim = ros.add(GridworldSim(context=ros.context, parameter_overrides=params(
        map_file=str(map_file), wait_for_command=False, resend_timeout=30.0, log_period=0.0,
        marker_rate=0.0)))
    learner = ros.add(LearnerNode(context=ros.context, parameter_overrides=params(
        log_period=0.0, policy_marker_period=0.0)))
    fake = ros.add(rclpy.create_node('junk', context=ros.context))
    obs_pub = fake.create_publisher(Float64MultiArray, 'observation', qos.LOCKSTEP_QOS)
    act_pub = fake.create_publisher(Int32MultiArray, 'action', qos.LOCKSTEP_QOS)
    ros.spin_until(lambda: sim.session.counts['steps'] > 20)  # the pair is stepping
    junk = [b'\x00\x01\x00\x00' + bytes([i]) * (i % 50) for i in range(60)]
    for payload in junk:  # (the pair's own traffic counts too, so wait for the bad counts)
        obs_pub.publish(payload)
        act_pub.publish(payload)
        ros.executor.spin_once(timeout_sec=0.01)
    ros.spin_until(lambda: learner.bad.counts['observation'] >= len(junk)
                   and sim.bad.counts['action'] >= len(junk))
    assert learner.bad.counts['observation'] == len(junk)
    assert sim.bad.counts['action'] == len(junk)
    steps = sim.session.counts['steps']
    ros.spin_until(lambda: sim.session.counts['steps'] > steps + 20)  # and the lock step goes on
    assert learner.session.counts['gaps'] == 0 and rclpy.ok(context=ros.context)
