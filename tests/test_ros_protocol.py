"""The ROS 2 nodes in one process with a private Context (real rclpy, no mocks): the message
layouts, the learner's percept-only input, lock-step parity with the batch runner, parameter
validation, peers that disappear, and a command sent by hand."""

from __future__ import annotations

import ast
from collections.abc import Callable
import json
import os
from pathlib import Path
import time

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray, Int32MultiArray, String
import yaml

from prospective_repair.core.config import ConfigError, load_learning_config
from prospective_repair.core.curriculum import load_curriculum
from prospective_repair.core.gridmap import load_map, MapError
from prospective_repair.core.prospective import run_prospective_trial
from prospective_repair.core.world import Percept, Watch
from prospective_repair.cli import domains
from prospective_repair.nodes import messages, qos, runtime
from prospective_repair.nodes.messages import BadMessage
from prospective_repair.nodes.gridworld_sim import GridworldSim
from prospective_repair.nodes.learner import LearnerNode
from prospective_repair.nodes.teacher import TeacherNode

from conftest import LEARNING_YAML, REPO_ROOT, SHORT_CURRICULUM, TWO_DOOR_MAP

NODES_DIR = REPO_ROOT / 'src' / 'prospective_repair' / 'prospective_repair' / 'nodes'



@pytest.fixture
def small_inputs(tmp_path: Path) -> dict[str, Path]:
    """The two-door map, a short curriculum, and the shipped learning.yaml with a 300-step cap."""
    (tmp_path / 'two_doors.txt').write_text(TWO_DOOR_MAP, encoding='utf-8')
    (tmp_path / 'short.yaml').write_text(yaml.safe_dump(SHORT_CURRICULUM), encoding='utf-8')
    learning = yaml.safe_load(LEARNING_YAML.read_text(encoding='utf-8'))
    learning['world']['step_cap'] = 300
    (tmp_path / 'learning.yaml').write_text(yaml.safe_dump(learning), encoding='utf-8')
    return {'map': tmp_path / 'two_doors.txt', 'curriculum': tmp_path / 'short.yaml',
            'learning': tmp_path / 'learning.yaml', 'out': tmp_path / 'out'}


class Ros:
    """A private Context on a reserved domain, one executor, and the nodes added to it."""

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

    def remove(self, node) -> None:
        """Stop spinning a node, let events already queued for it drain, then destroy it."""
        self.executor.remove_node(node)
        self.nodes.remove(node)
        self.spin_for(0.1)
        node.destroy_node()

    def spin_until(self, done: Callable[[], bool], timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < deadline, f'timed out after {timeout} s'
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        for node in list(self.nodes):
            self.remove(node)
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


def params(**kw) -> list[Parameter]:
    """Parameter overrides; ``world__step_cap`` stands for ``world.step_cap``."""
    return [Parameter(k.replace('__', '.'), value=v) for k, v in kw.items()]


# -- by construction: the learner sees percepts only -------------------------------------------

HIDDEN_NAMES = {'GridWorld', 'HiddenState', 'hidden_state', 'draw_indicators', 'load_map',
                'parse_map', 'indicator_doors', 'closed_mask', 'LAYOUT', 'DOORS',
                'TrialStreams', 'optimal_steps', 'KernelWorld'}


def core_imports(tree: ast.AST) -> dict[str, set[str]]:
    """Module (relative to the package) -> names imported from it."""
    out: dict[str, set[str]] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level >= 1:
            out.setdefault(node.module or '', set()).update(a.name for a in node.names)
    return out


def test_learner_code_never_names_the_world_or_its_hidden_state():
    """The learner node, its session, its compiled lane and its markers name nothing of the
    world's dynamics or hidden state, and they and every node module they import take from the
    core only the learner, its config and checkpoints, the seed streams,
    what the four actions mean, the Percept and Watch types, and the writing of files."""
    allowed = {'core': None, 'core.config': None, 'core.checkpoint': None,
               'core.repair': None, 'core.seeding': {'AGENT', 'stream'},
               'core.results': {'atomic_write', 'write_json'},
               'core.draws': {'STEP_DRAWS'}, 'core.executor': {'DECLINED', 'plain_step'},
               'core.gridmap': {'ACTION_DELTAS'}, 'core.world': {'Percept', 'Watch'}}
    todo, seen = {'learner'}, set()
    while todo:
        name = todo.pop()
        seen.add(name)
        tree = ast.parse((NODES_DIR / f'{name}.py').read_text(encoding='utf-8'))
        if name.startswith('learner') or name == 'markers':  # (messages decodes commands)
            names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
            names |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
            assert not names & HIDDEN_NAMES, (name, names & HIDDEN_NAMES)
        for module, imported in core_imports(tree).items():
            if module.startswith('core'):
                assert module in allowed, (name, module)
                assert allowed[module] is None or imported <= allowed[module], (name, imported)
            elif module:
                todo |= {module} - seen
    assert {'learner_session', 'learner_lane', 'messages', 'wire', 'markers'} <= seen
    assert not seen & {'gridworld_sim', 'sim_session', 'sim_lane', 'world_markers'}


def test_learner_node_subscribes_to_observations_only(ros):
    node = ros.add(LearnerNode(context=ros.context))
    subs = [(s.topic_name, s.msg_type) for s in node.subscriptions]
    assert subs == [('/observation', Float64MultiArray)]
    declared = set(node._parameters)
    assert not {n for n in declared if 'map' in n or 'curriculum' in n}, declared
    from prospective_repair.core.world import GridWorld, HiddenState
    assert not any(isinstance(v, (GridWorld, HiddenState)) for v in vars(node).values())


# -- message layouts ---------------------------------------------------------------------------

def test_observation_round_trip_and_labels():
    p = Percept(x=3, y=2, indicators=(1, 0, 1), reward=-0.01, episode_start=False,
                episode_end=True, reached_goal=True, bumped=False, watched=1, episode=7, step=12)
    msg = Float64MultiArray(layout=messages.labelled_layout(messages.observation_fields(3)),
                            data=messages.encode_observation(41, 2, 11, 5, p))
    obs = messages.decode_observation(msg)
    assert (obs.seq, obs.stage, obs.width, obs.height) == (41, 2, 11, 5)
    assert obs.percept == p
    label = msg.layout.dim[0].label.split(',')
    assert label[:9] == ['seq', 'episode', 'step', 'stage', 'width', 'height', 'x', 'y', 'reward']
    assert label[-3:] == ['indicator_0', 'indicator_1', 'indicator_2']
    assert msg.layout.dim[0].size == len(msg.data) == len(label)


@pytest.mark.parametrize('index, value, needle', [
    (8, float('nan'), 'reward'), (6, float('nan'), 'x'), (6, 11.0, 'x is 11'),
    (7, -1.0, 'y is -1'), (14, 2.0, 'indicator_0'), (0, 1.5, 'not an integer'),
    (13, 3.0, 'watched'), (2, float('inf'), 'step'), (9, 1.0, 'episode_start with step'),
])
def test_bad_observations_say_what_is_wrong(index, value, needle):
    p = Percept(x=3, y=2, indicators=(1, 0, 1), reward=-0.01, episode_start=False,
                episode_end=False, reached_goal=False, bumped=False, watched=-1, episode=7,
                step=12)
    data = list(messages.encode_observation(41, 2, 11, 5, p))
    data[index] = value
    with pytest.raises(BadMessage, match=needle):
        messages.decode_observation(Float64MultiArray(data=data))
    with pytest.raises(BadMessage, match='values'):
        messages.decode_observation(Float64MultiArray(data=data[:5]))


def test_action_and_command_round_trip():
    msg = Int32MultiArray(data=messages.encode_action(5, 1, 3, 2, Watch(4, 1, 2)))
    a = messages.decode_action(msg, 11, 5, 3)
    assert (a.seq, a.episode, a.step, a.action, a.watch) == (5, 1, 3, 2, Watch(4, 1, 2))
    assert messages.decode_action(Int32MultiArray(data=messages.encode_action(5, 1, 3, 0, None)),
                                  11, 5, 3).watch is None
    with pytest.raises(BadMessage, match='unknown action 4'):
        messages.decode_action(Int32MultiArray(data=[5, 1, 3, 4, -1, -1, -1]), 11, 5, 3)
    with pytest.raises(BadMessage, match='watch'):
        messages.decode_action(Int32MultiArray(data=[5, 1, 3, 0, 11, 0, 0]), 11, 5, 3)
    c = messages.decode_command(Int32MultiArray(data=messages.encode_command(4, 2, True, [2])),
                                ('1', '2'), 4)
    assert (c.episode, c.stage, c.buttons_live, c.closed_mask, c.closed_doors) == (
        4, 2, True, 0b10, (2,))
    with pytest.raises(BadMessage, match='unknown door 3'):
        messages.decode_command(Int32MultiArray(data=[4, 2, 1, 3]), ('1', '2'), 4)
    with pytest.raises(BadMessage, match='unknown stage 4'):
        messages.decode_command(Int32MultiArray(data=[4, 4, 1]), ('1', '2'), 4)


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


def test_learner_waits_for_a_missing_simulator(ros):
    learner = ros.add(LearnerNode(context=ros.context, parameter_overrides=params(
        idle_log_period=0.1, log_period=0.0)))
    ros.spin_for(1.2)
    assert learner.t_idle_log > 0  # it logged that it waits
    assert learner.session.counts['observations'] == 0


def test_teacher_waits_for_a_missing_simulator(ros, small_inputs):
    teacher = ros.add(TeacherNode(context=ros.context, parameter_overrides=params(
        map_file=str(small_inputs['map']), curriculum_file=str(small_inputs['curriculum']))))
    teacher.session.t_stats -= 10.0  # as if nothing had come for 10 s
    ros.spin_for(0.7)
    assert not teacher.done.done() and teacher.session.expected == 0
    assert teacher.t_wait_log > teacher.session.t0  # it logged that it waits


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
