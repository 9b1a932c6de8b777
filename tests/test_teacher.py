"""``nodes/teacher.py`` in one process on a private Context (real rclpy, no mocks): it waits for a
missing simulator; bad input (malformed statistics and event reports mixed with good ones, each
bad one logged and counted and changing nothing); it waits for both reports of an episode and
goes on when a learner report never comes."""

from __future__ import annotations

import json
import random

import numpy as np
import rclpy
from std_msgs.msg import Int32MultiArray, String

from prospective_repair.nodes import messages, qos, reports
from prospective_repair.nodes.teacher import TeacherNode

from ros_support import CURRICULUM, N_BAD, params, send


def test_teacher_waits_for_a_missing_simulator(ros, small_inputs):
    teacher = ros.add(TeacherNode(context=ros.context, parameter_overrides=params(
        map_file=str(small_inputs['map']), curriculum_file=str(small_inputs['curriculum']))))
    teacher.session.t_stats -= 10.0  # as if nothing had come for 10 s
    ros.spin_for(0.7)
    assert not teacher.done.done() and teacher.session.expected == 0
    assert teacher.t_wait_log > teacher.session.t0  # it logged that it waits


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
