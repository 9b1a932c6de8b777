"""``nodes/learner.py``: by construction it sees percepts only (its code never names the world
or its hidden state, the node subscribes to observations only); it waits for a missing
simulator; it ignores bad observations (in one process on a private Context, real rclpy). Its
checkpoints with the real nodes as separate processes (two-door map, short curriculum, a
reserved ROS_DOMAIN_ID, localhost discovery): the learner is SIGKILLed mid-run once a checkpoint
holds a contingency, a new learner resumes from it and the run completes with the contingencies
intact; a truncated checkpoint is refused with one line and exit code 2; a corrupt checkpoint
with a good .prev resumes from the .prev and keeps it. Every process a test starts is stopped by
its pid, also when the test fails."""

from __future__ import annotations

import ast
import json
import os
from pathlib import Path
import random
import shutil
import signal
import subprocess

import rclpy
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from prospective_repair.core.checkpoint import CheckpointError, read_header
from prospective_repair.core.config import WorldConfig
from prospective_repair.core.gridmap import parse_map
from prospective_repair.core.seeding import LAYOUT, stream
from prospective_repair.core.world import draw_indicators, GridWorld
from prospective_repair.nodes import messages, qos
from prospective_repair.nodes.learner import LearnerNode

from conftest import PYTHON, REPO_ROOT, TWO_DOOR_MAP
from ros_support import N_BAD, params, script_env, SCRIPTS, send, wait_for


def header_or_none(path: Path) -> dict | None:
    try:
        return read_header(path)
    except CheckpointError:
        return None


def learner_cmd(ck: Path, *extra: str) -> list[str]:
    return [PYTHON, '-m', 'prospective_repair.nodes.learner', '--ros-args',
            '-p', f'checkpoint_path:={ck}', *extra]


def node_env(domain_id: int) -> dict:
    env = script_env()
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def test_killed_learner_resumes_from_its_checkpoint(small_inputs, procs, domain,  # noqa: F811
                                                    tmp_path):
    env = script_env()
    common = ['--seed', '0', '--domain-id', str(domain)]
    ck = tmp_path / 'ck' / 'learner.ckpt'
    sim_out, out1, out2, t_out = (tmp_path / d for d in ('sim', 'learner1', 'learner2', 'teacher'))
    sim = procs.start([str(SCRIPTS / 'run_sim.sh'), '--map', str(small_inputs['map']),
                       '--curriculum', str(small_inputs['curriculum']),
                       '--learning', str(small_inputs['learning']), '--out', str(sim_out),
                       *common], tmp_path / 'sim.log', env)
    learner_args = ['--learning', str(small_inputs['learning']), *common,
                    '--checkpoint', str(ck), '--checkpoint-every', '2']
    learner1 = procs.start([str(SCRIPTS / 'run_learner.sh'), *learner_args, '--out', str(out1)],
                           tmp_path / 'learner1.log', env)
    wait_for(lambda: 'learner connected' in (tmp_path / 'sim.log').read_text(), 60,
             'the learner')
    teacher = procs.start([str(SCRIPTS / 'run_teacher.sh'), '--map', str(small_inputs['map']),
                           '--curriculum', str(small_inputs['curriculum']), '--out', str(t_out),
                           *common], tmp_path / 'teacher.log', env)

    def has_contingency() -> bool:
        assert learner1.poll() is None and teacher.poll() is None, \
            (tmp_path / 'learner1.log').read_text()[-2000:]
        h = header_or_none(ck)
        return h is not None and h['contingencies'] >= 1

    wait_for(has_contingency, 60, 'a checkpoint with a contingency')
    procs.stop(learner1, signal.SIGKILL)
    saved = read_header(ck)
    assert not (out1 / 'learner.json').exists()  # killed: no report, only the checkpoint

    learner2 = procs.start([str(SCRIPTS / 'run_learner.sh'), *learner_args, '--resume',
                            '--out', str(out2)], tmp_path / 'learner2.log', env)
    try:
        teacher.wait(90)
    except subprocess.TimeoutExpired:
        pass
    assert teacher.returncode == 0, (tmp_path / 'teacher.log').read_text()[-2000:]
    assert procs.stop(learner2) == 0 and procs.stop(sim) == 0
    log2 = (tmp_path / 'learner2.log').read_text()
    assert 'resumed from' in log2, log2[-2000:]

    res = json.loads((t_out / 'teacher.json').read_text())
    assert res['episodes'] == res['budget']  # the run completed
    report = json.loads((out2 / 'learner.json').read_text())
    resumed = report['resumed']
    assert resumed is not None and resumed['path'] == str(ck) and not resumed['refused']
    assert resumed['episode'] >= saved['episode'] >= 1  # a later checkpoint may have come
    assert resumed['contingencies'] >= saved['contingencies'] >= 1
    conts = report['summary']['contingencies']
    assert len(conts) >= resumed['contingencies']  # kept, not relearned from nothing
    added = [ev for ev in report['events'] if ev['event'] == 'contingency_added']
    assert len(added) == len(conts) and min(ev['episode'] for ev in added) <= saved['episode']
    assert report['episodes'] < res['episodes']  # the second learner did not start over
    assert report['checkpoints_written'] >= 1
    final = read_header(ck)  # written at shutdown; the one it replaced kept as .prev
    assert final['contingencies'] == len(conts) and final['episode'] >= resumed['episode']
    assert read_header(ck.with_name(ck.name + '.prev'))['episode'] <= final['episode']

    # A truncated copy and a corrupt one (one byte flipped), without a .prev: one line, exit 2.
    same = ['-p', f'learning_config:={small_inputs["learning"]}']
    good = ck.read_bytes()
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0xFF
    for name, blob, why in (('cut', good[: len(good) // 2], 'truncated'),
                            ('flipped', bytes(flipped), 'checksum')):
        bad_ck = tmp_path / name / 'learner.ckpt'
        bad_ck.parent.mkdir()
        bad_ck.write_bytes(blob)
        bad = subprocess.run(learner_cmd(bad_ck, '-p', 'resume:=true', *same),
                             capture_output=True, text=True, timeout=60, env=node_env(domain),
                             stdin=subprocess.DEVNULL)
        lines = (bad.stdout + bad.stderr).strip().splitlines()
        assert bad.returncode == 2, bad.stdout + bad.stderr
        assert len(lines) == 1 and 'refusing to start' in lines[0] and why in lines[0], lines
        assert bad_ck.read_bytes() == blob  # left as it was

    # A corrupt checkpoint with a good .prev: resumes from the .prev (with a warning), keeps it.
    other = tmp_path / 'other' / 'learner.ckpt'
    other.parent.mkdir()
    prev = other.with_name(other.name + '.prev')
    shutil.copyfile(ck, prev)
    blob = bytearray(ck.read_bytes())
    blob[-10] ^= 0xFF
    other.write_bytes(bytes(blob))
    log3 = tmp_path / 'learner3.log'
    learner3 = procs.start(learner_cmd(other, '-p', 'resume:=true', *same), log3, node_env(domain))
    wait_for(lambda: 'resumed from' in log3.read_text() or learner3.poll() is not None, 30,
             'the learner to resume from the .prev')
    text = log3.read_text()
    assert f'resumed from {prev}' in text and 'checksum' in text, text
    assert procs.stop(learner3, signal.SIGINT) == 0, log3.read_text()
    assert read_header(prev)['episode'] == final['episode']  # the good .prev kept
    assert read_header(other)['episode'] == final['episode']  # the bad one replaced at shutdown
    os.remove(other)


NODES_DIR = REPO_ROOT / 'src' / 'prospective_repair' / 'prospective_repair' / 'nodes'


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
               'core.draws': {'DrawBlock', 'STEP_DRAWS'},
               'core.executor': {'DECLINED', 'plain_step'},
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


def test_learner_waits_for_a_missing_simulator(ros):
    learner = ros.add(LearnerNode(context=ros.context, parameter_overrides=params(
        idle_log_period=0.1, log_period=0.0)))
    ros.spin_for(1.2)
    assert learner.t_idle_log > 0  # it logged that it waits
    assert learner.session.counts['observations'] == 0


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
