"""``nodes/gridworld_sim.py`` with the other nodes in one process on a private Context (real
rclpy, no mocks): lock-step parity with the batch runner; parameter validation at start and at
run time; a learner that vanishes and a new one that joins; a command sent by hand; bad input
(a few hundred malformed or out-of-range messages mixed with good ones from a real rclpy
publisher: every bad one is logged and counted and changes nothing, every good one is handled,
the node keeps running)."""

from __future__ import annotations

import json
import random

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray, Int32MultiArray, String

from prospective_repair.core.config import ConfigError, load_learning_config
from prospective_repair.core.curriculum import load_curriculum
from prospective_repair.core.gridmap import load_map, MapError
from prospective_repair.core.prospective import run_prospective_trial
from prospective_repair.nodes import messages, qos
from prospective_repair.nodes.gridworld_sim import GridworldSim
from prospective_repair.nodes.learner import LearnerNode
from prospective_repair.nodes.teacher import TeacherNode

from ros_support import N_BAD, params, send


# -- lock step across the transport equals the batch runner ------------------------------------

@pytest.mark.parametrize('compiled', [True, False], ids=['compiled_lane', 'python_only'])
def test_in_process_stack_matches_batch_run(ros, small_inputs, compiled):
    """Same seed: the per-episode rewards through the topics equal run_prospective_trial's, and
    the stages advance at the same episodes; no observation is lost or repeated. With the
    compiled lanes of the simulator and the learner (the default) and without."""
    f = {k: str(v) for k, v in small_inputs.items()}
    seed = 0
    sim = ros.add(GridworldSim(context=ros.context, parameter_overrides=params(
        map_file=f['map'], curriculum_file=f['curriculum'], seed=seed,
        learning_config=f['learning'], log_period=0.0, compiled_steps=compiled)))
    teacher = ros.add(TeacherNode(context=ros.context, parameter_overrides=params(
        map_file=f['map'], curriculum_file=f['curriculum'], seed=seed, out_dir=f['out'],
        log_period=0.0)))
    learner = ros.add(LearnerNode(context=ros.context, parameter_overrides=params(
        seed=seed, learning_config=f['learning'], out_dir=f['out'], log_period=0.0,
        compiled_steps=compiled)))
    ros.spin_until(teacher.done.done, timeout=90)

    gmap = load_map(small_inputs['map'])
    cfg = load_learning_config(small_inputs['learning'])
    cur = load_curriculum(small_inputs['curriculum'], gmap)
    ref = run_prospective_trial('prospective', gmap, cfg, seed, 0, cur.episodes,
                                curriculum=cur, evaluate=False)
    assert np.array_equal(teacher.session.reward, ref['reward'])
    assert np.array_equal(teacher.session.steps, ref['steps'])
    assert np.array_equal(teacher.session.stage, ref['stage'])
    starts = teacher.session.teacher.stage_starts
    assert starts == ref['details']['stage_starts']
    assert len(starts) == len(cur.stages), 'the curriculum must finish'
    assert learner.learner.events == ref['details']['events']
    assert learner.session.counts['gaps'] == learner.session.counts['duplicates'] == 0
    assert learner.session.counts['observations'] == sim.session.counts['steps'] + cur.episodes
    assert sim.session.counts['steps'] == int(ref['steps'].sum()) == \
        learner.session.counts['actions']
    assert not sim.bad.counts and not learner.bad.counts and not teacher.bad.counts
    kinds = {e['event'] for e in teacher.session.events}
    assert {'tree_learned', 'contingency_added'} <= kinds
    result = json.loads((small_inputs['out'] / 'teacher.json').read_text())
    assert result['reward'] == ref['reward'].tolist()
    assert [r['stage'] for r in result['per_stage']] == [s.name for s in cur.stages]
    learner.close()
    saved = json.loads((small_inputs['out'] / 'learner.json').read_text())
    assert saved['gaps'] == 0 and saved['summary']['contingencies']
    # the lane made most of the steps, also after the first context (the schema's plain steps)
    first_context = int(ref['steps'][:ref['details']['stage_starts'][1]].sum())
    assert (saved['compiled_steps'] > int(ref['steps'].sum()) // 2
            and saved['compiled_steps'] > first_context) if compiled else \
        saved['compiled_steps'] == 0
    # the simulator's lane made every step but the episodes' last ones and those after
    # each of its hand-backs (markers, at most 10 a second, and duplicates)
    counts = sim.session.counts
    assert (counts['compiled_steps'] > counts['steps'] // 2) if compiled else \
        counts['compiled_steps'] == 0


# -- parameters --------------------------------------------------------------------------------

@pytest.mark.parametrize('overrides, needle', [
    ({'world__step_cap': 0}, 'world.step_cap'),
    ({'seed': -1}, 'seed'),
    ({'seed': 'three'}, 'seed'),
    ({'q_learning__alpha': 1.5}, 'q_learning.alpha'),
    ({'resend_timeout': 0.0}, 'resend_timeout'),
    ({'map_file': 5}, 'map_file'),
])
def test_bad_parameters_are_refused_at_start(ros, overrides, needle):
    node_cls = LearnerNode if 'q_learning__alpha' in overrides else GridworldSim
    with pytest.raises(ConfigError, match=needle.replace('.', r'\.')):
        node_cls(context=ros.context, parameter_overrides=params(**overrides))


def test_bad_files_are_refused_at_start(ros, tmp_path):
    with pytest.raises(MapError, match='cannot read map'):
        GridworldSim(context=ros.context, parameter_overrides=params(
            map_file=str(tmp_path / 'missing.txt')))
    (tmp_path / 'bad.yaml').write_text('name: x\nepisodes: 10\nstages: [{name: a, closed: [7]}]\n')
    with pytest.raises(ConfigError, match="door '7' is not on map"):
        TeacherNode(context=ros.context, parameter_overrides=params(
            curriculum_file=str(tmp_path / 'bad.yaml')))


def test_bad_parameters_are_refused_at_run_time(ros):
    sim = ros.add(GridworldSim(context=ros.context))
    res = sim.set_parameters([Parameter('marker_rate', value=-2.0)])[0]
    assert not res.successful and 'marker_rate' in res.reason
    res = sim.set_parameters([Parameter('seed', value=3)])[0]
    assert not res.successful and 'read-only' in res.reason
    res = sim.set_parameters([Parameter('marker_rate', value=2)])[0]
    assert res.successful and sim.marker_period == 0.5


# -- peers that disappear, and a command by hand -----------------------------------------------

def test_simulator_waits_for_a_vanished_learner_and_a_new_one_joins(ros, small_inputs):
    sim = ros.add(GridworldSim(context=ros.context, parameter_overrides=params(
        map_file=str(small_inputs['map']), wait_for_command=False, resend_timeout=0.1,
        log_period=0.0)))
    learner = ros.add(LearnerNode(context=ros.context, parameter_overrides=params(
        log_period=0.0)))
    ros.spin_until(lambda: sim.session.counts['steps'] > 200)
    ros.remove(learner)
    steps = sim.session.counts['steps']
    ros.spin_for(0.6)
    assert sim.session.counts['resent_observations'] >= 2  # waiting, re-sending, not crashing
    assert sim.session.counts['steps'] - steps <= 1
    learner = ros.add(LearnerNode(context=ros.context, parameter_overrides=params(
        log_period=0.0)))
    ros.spin_until(lambda: sim.session.counts['steps'] > steps + 200)
    assert learner.session.counts['late_joins'] + learner.session.counts['episodes'] >= 1


def test_hand_command_applies_at_the_next_episode_start(ros, small_inputs):
    sim = ros.add(GridworldSim(context=ros.context, parameter_overrides=params(
        map_file=str(small_inputs['map']), wait_for_command=False, log_period=0.0)))
    ros.add(LearnerNode(context=ros.context, parameter_overrides=params(log_period=0.0)))
    stats = []
    probe = ros.add(rclpy.create_node('probe', context=ros.context))
    probe.create_subscription(String, 'episode_stats',
                              lambda m: stats.append(json.loads(m.data)), qos.REPORT_QOS)
    pub = probe.create_publisher(Int32MultiArray, 'command', qos.LATCHED_QOS)
    ros.spin_until(lambda: len(stats) >= 1)
    assert stats[0]['closed_doors'] == [] and stats[0]['stage'] == 0
    pub.publish(Int32MultiArray(data=messages.encode_command(-1, 2, True, [1, 2])))
    ros.spin_until(lambda: sim.session.current.closed_doors == (1, 2))
    n = len(stats)
    ros.spin_until(lambda: len(stats) >= n + 2, timeout=60)
    assert stats[-1]['closed_doors'] == [1, 2] and stats[-1]['stage'] == 2
    assert stats[-1]['buttons_live'] is True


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
