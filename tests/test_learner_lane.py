"""The learner's compiled lane (``nodes.learner_lane``) does what the Python path does, bit for
bit, and declines, changing nothing, whatever it is not sure of. The whole-stack parity with the
batch runner, with the lane on and off, is ``test_gridworld_sim``'s; speed is bench_ros's."""

from __future__ import annotations

from array import array
import copy
import random

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from prospective_repair.core import draws as draws_module
from prospective_repair.core.config import load_learning_config
from prospective_repair.core.draws import DrawBlock
from prospective_repair.core.repair import EXECUTE, I_NE, ProspectiveLearner
from prospective_repair.core.repair.plain import EV_RETURN
from prospective_repair.core.rules import TRIED_EPOCH
from prospective_repair.core.world import Percept
from prospective_repair.nodes import learner_lane
from prospective_repair.nodes.gridworld_sim import GridworldSim
from prospective_repair.nodes.learner import LearnerNode
from prospective_repair.nodes.learner_lane import PlainStepLane, VALUES
from prospective_repair.nodes.messages import (ACTION_FIELDS, labelled_layout, observation_fields,
                                               observation_values)
from prospective_repair.nodes.wire import ActionReader, direct_call, WireFormat

from conftest import LEARNING_YAML


W, H, K = 7, 5, 3


def percept(rng: random.Random, episode: int, step: int, **kw) -> Percept:
    p = dict(x=rng.randrange(W), y=rng.randrange(H),
             indicators=tuple(rng.randrange(2) for _ in range(K)),
             reward=rng.choice([-0.01, -0.01, 0.5, -1.25]), episode_start=False,
             episode_end=False, reached_goal=False, bumped=rng.random() < 0.2, watched=-1,
             episode=episode, step=step)
    p.update(kw)
    return Percept(**p)


def observation(p: Percept, seq: int, stage: int = 0, width: int = W, height: int = H) -> bytes:
    wire = WireFormat(Float64MultiArray, observation_fields(len(p.indicators)))
    return wire.encode(observation_values(seq, stage, width, height, p))


def started(seed: int = 0, epsilon: float | None = None, probe: bool = False,
            execute: bool = False) -> tuple[ProspectiveLearner, Percept]:
    cfg = load_learning_config(LEARNING_YAML)
    learner = ProspectiveLearner(W, H, K, cfg, np.random.default_rng(seed))
    learner.set_stage(0)
    if epsilon is not None:
        learner.epsilon = epsilon
    if probe:  # as after probe_after successful episodes: this one is a greedy probe of pi
        learner._streak = cfg.repair.probe_after
    if execute:  # pi' after the first context, frozen: the bump and loop rules apply
        learner.mode, learner.learning = EXECUTE, False
    p0 = percept(random.Random(seed), 0, 0, episode_start=True, reward=0.0)
    learner.start_episode(p0)
    assert learner._ep.probe == probe
    return learner, p0


def quiet_learner(ros, compiled: bool) -> LearnerNode:
    """A learner node in the test's Context, its lane on or off, no progress lines or markers."""
    return ros.add(LearnerNode(context=ros.context, parameter_overrides=[
        Parameter('compiled_steps', value=compiled), Parameter('log_period', value=0.0),
        Parameter('policy_marker_period', value=0.0)]))


def lane_for(learner: ProspectiveLearner, block: int | None = None) -> PlainStepLane:
    if block is not None:  # the learner's random numbers in blocks of this size
        learner._draws = DrawBlock(learner._draws.generator(), block)
    lane = PlainStepLane(W, H, K)
    assert lane.arm(learner, last_seq=0, expect=(0, 1))
    return lane


def lane_state(lane: PlainStepLane, learner: ProspectiveLearner) -> list[np.ndarray]:
    """Everything a declined step must leave as it was: the lane's slots (but the scratch
    slots the message's values are read into), the learner's arrays and its random block."""
    run = lane.run
    return [lane.st[:VALUES].copy(), learner.pi.copy(), run.ist.copy(), run.armed.copy(),
            run.seen.copy(), run.source[0].copy(), run.source[1].copy(), run.cells[:1].copy()]


@pytest.mark.parametrize('seed, epsilon, learning, block, probe, execute', [
    (0, None, True, 4096, False, False), (1, 0.5, True, 4096, False, False),
    (2, 0.3, False, 4096, False, False), (3, 0.4, True, 3, False, False),
    (4, 0.5, True, 4096, True, False), (5, 0.0, False, 4096, False, True)])
def test_lane_steps_equal_python_steps(seed, epsilon, learning, block, probe, execute):
    """Random plain observations (teleporting, ties in pi, exploration, no learning, a greedy
    probe, a 3-number block that is drawn again and again, a frozen greedy pi' that comes back
    to cells again and again, so that the bump and loop rules leave moves out): the same
    actions, pi, first visits, moves tried and generator state."""
    python, _ = started(seed, epsilon, probe, execute)
    python.learning = learning
    for cell in range(0, W * H, 3):  # ties for the tie-break draws
        python.pi[cell] = [0.5, 0.5, 0.25, 0.5] if cell % 2 else [0.1, 0.7, 0.7, 0.0]
    fast = copy.deepcopy(python)
    lane = lane_for(fast, block)
    act = ActionReader(W, H, K)
    armed_with = set(python._ep.first_step)
    rng = random.Random(seed)
    cells = []
    for step in range(1, 400):
        p = percept(rng, 0, step)
        cells.append(p.y * W + p.x)
        out = lane.step(observation(p, seq=step))
        assert out is not None
        a = act(out)
        assert (a.seq, a.episode, a.step, a.watch) == (step, 0, step, None)
        assert a.action == python.step(p).action
    back = lane.take_back()
    assert (back.last_seq, back.expect, back.steps) == (399, (0, 400), 399)
    assert np.array_equal(fast.pi, python.pi)
    assert fast.rng.bit_generator.state == python.rng.bit_generator.state
    assert list(fast._ep.first_step.items()) == list(python._ep.first_step.items())
    assert list(fast._ep.first_bits.items()) == list(python._ep.first_bits.items())
    assert (fast._ep.s, fast._ep.a) == (python._ep.s, python._ep.a)
    assert back.visited == cells
    assert set(python._ep.first_step) - armed_with <= set(cells)
    assert np.array_equal(fast._plain.tried, python._plain.tried)
    assert fast._plain.epoch == python._plain.epoch
    if execute:  # the loop rule was at work
        assert python._plain.tried.max() >> TRIED_EPOCH == python._plain.epoch
        assert any(bin(t & 15).count('1') > 1 for t in python._plain.tried.tolist())


def test_generator_is_handed_back_where_single_draws_leave_it():
    """Even with a buffered 32-bit half in the generator, and blocks of 5 numbers."""
    python, _ = started(4)
    python.rng.integers(0, 10, dtype=np.int32)  # leaves half a 64-bit draw buffered
    assert python.rng.bit_generator.state['has_uint32'] == 1
    fast = copy.deepcopy(python)
    lane = lane_for(fast, block=5)
    rng = random.Random(4)
    for step in range(1, 30):
        p = percept(rng, 0, step)
        lane.step(observation(p, seq=step))
        python.step(p)
    lane.take_back()
    assert fast.rng.bit_generator.state == python.rng.bit_generator.state
    assert fast.rng.integers(0, 2**31, 5, dtype=np.int32).tolist() == \
        python.rng.integers(0, 2**31, 5, dtype=np.int32).tolist()


def _declined_variants(rng: random.Random) -> list[tuple[str, bytes]]:
    good = percept(rng, 0, 1)
    bits = WireFormat(Float64MultiArray, observation_fields(K))
    values = list(observation_values(1, 0, W, H, good))

    def spoiled(i: int, v: float) -> bytes:
        out = list(values)
        out[i] = v
        return bits.encode(out)

    labels = Float64MultiArray(layout=labelled_layout(('Seq',) + bits_fields()[1:]),
                               data=array('d', values))
    return [
        ('a gap', observation(good, seq=2)),
        ('a repeat', observation(good, seq=0)),
        ('another step', observation(percept(rng, 0, 2), seq=1)),
        ('another episode', observation(percept(rng, 1, 1), seq=1)),
        ('an episode start', observation(percept(rng, 0, 1, episode_start=True), seq=1)),
        ('the episode end', observation(percept(rng, 0, 1, episode_end=True), seq=1)),
        ('the goal', observation(percept(rng, 0, 1, episode_end=True, reached_goal=True),
                                 seq=1)),
        ('another width', observation(good, seq=1, width=W + 1)),
        ('another height', observation(good, seq=1, height=H + 1)),
        ('other indicators', observation(percept(rng, 0, 1, indicators=(0, 1)), seq=1)),
        ('other labels', serialize_message(labels)),
        ('no labels', serialize_message(Float64MultiArray(data=array('d', values)))),
        ('truncated', bits.encode(values)[:-8]),
        ('NaN reward', spoiled(8, float('nan'))),
        ('infinite reward', spoiled(8, float('inf'))),
        ('NaN step', spoiled(2, float('nan'))),
        ('fractional x', spoiled(6, 1.5)),
        ('x off the map', spoiled(6, W)),
        ('negative y', spoiled(7, -1.0)),
        ('bit 2', spoiled(14, 2.0)),
        ('watched 2', spoiled(13, 2.0)),
        ('bumped 0.5', spoiled(12, 0.5)),
        ('seq beyond int32', spoiled(0, 2.0 ** 31)),
        ('infinite stage', spoiled(3, float('inf'))),
        ('goal without end', spoiled(11, 1.0)),
    ]


def bits_fields() -> tuple[str, ...]:
    return observation_fields(K)


def test_lane_declines_and_changes_nothing():
    learner, _ = started(5)
    lane = lane_for(learner)
    before = (lane_state(lane, learner), bytes(lane.out_buf))
    variants = _declined_variants(random.Random(5))
    for what, msg in variants:
        assert lane.step(msg) is None, what
        after = (lane_state(lane, learner), bytes(lane.out_buf))
        assert all(np.array_equal(a, b) for a, b in zip(before[0], after[0])), what
        assert before[1] == after[1], what
    assert lane.step(observation(percept(random.Random(5), 0, 1), seq=1)) is not None


def test_lane_is_not_armed_outside_an_episode_or_on_a_way_back():
    cfg = load_learning_config(LEARNING_YAML)
    learner = ProspectiveLearner(W, H, K, cfg, np.random.default_rng(6))
    assert learner.plain_run() is None  # no episode under way
    assert not PlainStepLane(W, H, K).arm(learner, 0, (0, 1))
    learner, _ = started(6)
    learner.set_stage(1)  # the schema is executed: its plain steps are the lane's too
    assert PlainStepLane(W, H, K).arm(learner, 0, (0, 1))
    learner._ep.stack[-1].phase = 1  # a pi_g retracing its way: the Python path's
    assert learner.plain_run() is None


@pytest.mark.parametrize('how', ['nan_in_the_row', 'nan_from_the_backup'])
def test_lane_declines_a_nan_row_and_changes_nothing(how):
    """A NaN where the greedy choice reads it, in pi already or made by this step's backup
    (inf - inf when the robot stays in its cell, its other moves bumped there already, so that
    the greedy choice reads every action, ``rules.bumped``): declined, nothing changed, a new
    cell's first visit not recorded; the Python path then raises."""
    learner, _ = started(7, epsilon=0.0)
    learner._ep.a = 0  # the last action: a backup of (s, 0), read first by max()
    if how == 'nan_from_the_backup':
        learner._ep.avoid = 0b1110
    python = copy.deepcopy(learner)
    lane = lane_for(learner)
    s_prev = learner._ep.s
    x, y = s_prev % W, s_prev // W
    if how == 'nan_in_the_row':  # a cell not visited yet
        p = percept(random.Random(8), 0, 1, x=(x + 1) % W, y=y)
        rows = [p.y * W + p.x]
    else:  # a bump: the backup of (s, a) reads and writes the same row
        p = percept(random.Random(8), 0, 1, x=x, y=y, bumped=True)
        rows = []
    for q in (learner.pi, python.pi):
        if rows:
            q[rows[0], 0] = np.nan
        else:
            q[s_prev] = [np.inf, 0.0, 0.0, 0.0]  # inf + alpha * (inf - inf) = NaN
    before = lane_state(lane, learner)
    assert lane.step(observation(p, seq=1)) is None
    for a, b in zip(before, lane_state(lane, learner)):
        assert np.array_equal(a, b, equal_nan=True)  # pi, first visits, the block, ...
    with pytest.raises(FloatingPointError):
        python.step(p)


def test_lane_agrees_on_nan_after_the_first_entry():
    """Python's max() keeps the first value when a later one is NaN (no error), and so does the
    lane: rows with NaN anywhere but first, stepped both ways."""
    python, _ = started(10, epsilon=0.3)
    rng = np.random.default_rng(10)
    for cell in range(W * H):
        python.pi[cell, 1 + rng.integers(3)] = np.nan
    fast = copy.deepcopy(python)
    lane = lane_for(fast)
    prng = random.Random(10)
    for step in range(1, 300):
        p = percept(prng, 0, step)
        out = lane.step(observation(p, seq=step))
        try:
            expected = python.step(p).action
        except FloatingPointError:  # a NaN written at index 0 by a backup: both decline/raise
            assert out is None
            break
        assert out is not None and ActionReader(W, H, K)(out).action == expected
    lane.take_back()
    assert np.array_equal(fast.pi, python.pi, equal_nan=True)
    assert fast.rng.bit_generator.state == python.rng.bit_generator.state


def test_lane_guards_what_it_is_given():
    """Any bit generator (the block is drawn again to put it back), a writeable pi, and
    messages as bytes; after warm_up the compiled entry point is called directly."""
    learner_lane.warm_up()
    for bit_generator in (np.random.PCG64(1), np.random.PCG64DXSM(1), np.random.Philox(1),
                          np.random.MT19937(1)):
        learner, _ = started(11)
        learner.rng = np.random.Generator(bit_generator)
        assert PlainStepLane(W, H, K).arm(learner, 0, (0, 1))
    learner, _ = started(12)
    learner.pi.flags.writeable = False
    assert not PlainStepLane(W, H, K).arm(learner, 0, (0, 1))
    learner.pi.flags.writeable = True
    lane = lane_for(learner)
    assert lane._step is not learner_lane._lane_step  # the entry point, not the dispatcher
    msg = observation(percept(random.Random(12), 0, 1), seq=1)
    assert lane.step(bytearray(msg)) is None
    assert lane.step(msg) is not None


def test_nan_in_pi_raises_in_the_node_as_without_the_lane(ros):
    """A NaN in pi: the node raises the Python path's error, and what it and the learner hold
    (the lane's steps before it included) is what they hold without the lane."""
    rng = random.Random(9)
    start = percept(rng, 0, 0, episode_start=True, reward=0.0)
    steps = [percept(rng, 0, i) for i in range(1, 7)]
    visited = {p.y * W + p.x for p in [start, *steps]}
    new = min(set(range(W * H)) - visited)  # the NaN step's cell: a first visit, not recorded
    steps.append(percept(rng, 0, 7, x=new % W, y=new // W))
    messages = [observation(p, seq=i) for i, p in enumerate([start, *steps])]
    nodes = {}
    for compiled in (True, False):
        node = quiet_learner(ros, compiled)
        for msg in messages[:-1]:
            node._on_observation(msg)
        last = steps[-1]
        node.learner.pi[last.y * W + last.x, :] = np.nan
        node.learner.epsilon = 0.0
        with pytest.raises(FloatingPointError) as err:
            node._on_observation(messages[-1])
        nodes[compiled] = (node, str(err.value))
    (fast, fast_err), (slow, slow_err) = nodes[True], nodes[False]
    assert fast_err == slow_err
    # the lane made every step after the start (armed at the learner's very first answer)
    fast, slow = fast.session, slow.session
    assert fast.counts.pop('compiled_steps') == 6 and slow.counts.pop('compiled_steps') == 0
    assert fast.counts == slow.counts
    for name in ('last_seq', 'expect', 'visited', 'action_bytes', 'answered', 'in_episode'):
        assert getattr(fast, name) == getattr(slow, name), name
    assert np.array_equal(fast.learner.pi, slow.learner.pi, equal_nan=True)
    assert fast.learner.rng.bit_generator.state == slow.learner.rng.bit_generator.state
    assert list(fast.learner._ep.first_step.items()) == \
        list(slow.learner._ep.first_step.items())
    assert list(fast.learner._ep.first_bits.items()) == \
        list(slow.learner._ep.first_bits.items())


def test_wire_format_reads_messages_whatever_their_padding_holds():
    """CDR leaves the padding after the label and before the doubles open (rclpy's serializer
    leaves stale memory there): the codecs send zeros and read any padding."""
    for msg_type, fields in ((Float64MultiArray, observation_fields(K)),
                             (Float64MultiArray, observation_fields(2)),
                             (Int32MultiArray, ACTION_FIELDS)):
        wire = WireFormat(msg_type, fields)
        pads = [i for i in range(len(wire.prefix))
                if not (i < len(wire.head) or wire.dims_at <= i < wire.dims_at + 16)]
        assert all(wire.prefix[i] == 0 for i in pads)
        values = tuple(range(3, 3 + len(fields)))
        raw = bytearray(wire.encode(values))
        for i in pads:
            raw[i] = 0xA5
        assert wire.decode(bytes(raw)) == values
        back = deserialize_message(bytes(raw), msg_type)
        assert tuple(back.data) == values
        assert back.layout.dim[0].label == ','.join(fields)
    obs_pads = WireFormat(Float64MultiArray, observation_fields(K))
    assert len(obs_pads.prefix) - len(obs_pads.head) - 16 > 0  # there was padding to spoil


# -- the node: lane on and off give the same answers, also among bad messages -----------------
def _lock_step_messages(ros, n: int) -> list[bytes]:
    """The observations of a real simulator answering a real learner (the Python path), with
    junk, repeats and stale messages mixed in, in a fixed order."""
    sim = ros.add(GridworldSim(context=ros.context, parameter_overrides=[
        Parameter('wait_for_command', value=False), Parameter('marker_rate', value=0.0),
        Parameter('log_period', value=0.0), Parameter('world.step_cap', value=60)]))
    learner = quiet_learner(ros, compiled=False)
    seen: list[bytes] = []
    publish = sim.obs_pub.publish
    sim.obs_pub.publish = lambda m: (seen.append(m), publish(m))
    ros.spin_until(lambda: len(seen) >= n, timeout=60)
    ros.remove(sim)
    ros.remove(learner)
    rng = random.Random(8)
    out: list[bytes] = []
    for i, msg in enumerate(seen[:n]):
        out.append(msg)
        r = rng.random()
        if r < 0.03:
            out.append(msg)  # a re-send
        elif r < 0.05:
            out.append(rng.choice([b'\x00\x01\x00\x00' + b'\xff' * 40, msg[:-8], b'junk']))
        elif r < 0.06 and i > 3:
            out.append(seen[i - 3])  # stale
    return out


def _answers(ros, messages: list[bytes], compiled: bool) -> tuple[list[bytes], dict, LearnerNode]:
    learner = quiet_learner(ros, compiled)
    answers: list[bytes] = []
    publish = learner.action_pub.publish
    learner.action_pub.publish = lambda m: (answers.append(m), publish(m))
    for msg in messages:
        learner._on_observation(msg)
    report = learner.report()
    return answers, report, learner


def test_node_answers_equal_with_and_without_the_lane(ros, monkeypatch):
    """The same answers and counters among repeats, junk and stale messages; blocks of 5 random
    numbers, so that the lane draws again and again."""
    monkeypatch.setattr(draws_module, 'BLOCK', 5)
    messages = _lock_step_messages(ros, 3000)
    fast, fast_report, fast_node = _answers(ros, messages, True)
    slow, slow_report, slow_node = _answers(ros, messages, False)
    assert fast == slow
    assert fast_report.pop('compiled_steps') > 2000
    assert slow_report.pop('compiled_steps') == 0
    for r in (fast_report, slow_report):
        for k in ('cpu_us_per_observation_after_warmup',
                  'main_thread_cpu_us_per_observation_after_warmup'):
            r.pop(k)
    assert fast_report == slow_report
    assert slow_report['duplicates'] > 0 and slow_report['bad_messages']
    assert np.array_equal(fast_node.learner.pi, slow_node.learner.pi)
    assert fast_node.session.visited == slow_node.session.visited
    assert (fast_node.learner.rng.bit_generator.state
            == slow_node.learner.rng.bit_generator.state)


def test_draw_block_rejects_too_small_a_block():
    with pytest.raises(ValueError, match='block'):
        DrawBlock(np.random.default_rng(0), 1)


def test_direct_call_only_for_a_function_of_one_signature():
    """The lanes call numba's compiled entry point directly (no type resolution) only when the
    function has exactly one signature, the one warm_up compiled."""
    import numba

    @numba.njit
    def add(a, b):
        return a + b

    assert direct_call(add) is add  # not compiled yet
    add(1, 2)
    direct = direct_call(add)
    assert direct is not add and direct(3, 4) == 7
    add(1.5, 2.0)
    assert direct_call(add) is add  # two signatures: the dispatcher chooses


# (on d2_nested the run stops in the trigger search of its first contingency: its firings are
# the Python step's; frozen: the evaluation's learner, which does not learn; where pi_g takes
# over in the lane, it hands back there too, learning or not)
@pytest.mark.parametrize('name, takes_over, frozen', [('paper_30x30', True, False),
                                                      ('paper_30x30', True, True),
                                                      ('suite/d2_nested', False, False)])
def test_lane_equals_python_steps_in_the_later_stages(name, takes_over, frozen):
    """With contingencies merged (nested ones on d2_nested): a learner answering through the
    lane (the Python path where it declines) and one answering in Python alone, fed the same
    observations of a real world over every door configuration, give the same actions and
    watches, Q tables, events and random stream; most steps are the lane's, contingencies
    taking over among them (the answer then keeps the contingency's percept in view)."""
    from prospective_repair.core import paths
    from prospective_repair.core.curriculum import load_curriculum, Teacher
    from prospective_repair.core.gridmap import load_map
    from prospective_repair.core.prospective import Executor, run_episode
    from prospective_repair.core.seeding import TrialStreams
    from prospective_repair.core.world import draw_indicators, GridWorld
    gmap = load_map(paths.config_dir() / 'maps' / f'{name}.txt')
    cfg = load_learning_config(LEARNING_YAML)
    streams = TrialStreams.make(3, 0)
    world = GridWorld(gmap, draw_indicators(gmap, streams.layout, 3), cfg.world)
    learner = ProspectiveLearner(gmap.width, gmap.height, world.n_indicators, cfg, streams.agent)
    teacher = Teacher(load_curriculum(paths.default_curriculum(), gmap), gmap.n_doors,
                      streams.doors)
    learner.set_stage(0)
    executor = Executor(world)
    while len(learner.contingencies) < gmap.n_doors - 1 and learner.episode < 3000:
        mask, live = teacher.episode_config()
        _, steps, ok = run_episode(world, learner, mask, live, executor)
        if teacher.record(steps, ok, [e['event'] for e in learner.events[-20:]]):
            learner.set_stage(teacher.stage_index)
    assert learner.contingencies, 'no contingency to test the lane on'
    python, fast = learner, copy.deepcopy(learner)
    if frozen:
        python, fast = (x.frozen(np.random.default_rng(5), 0.1) for x in (python, fast))
    hand_backs = []
    done = fast.plain_run_done

    def noting_done(run):
        hand_backs.extend(run.events[:run.ist[I_NE], 0].tolist())
        return done(run)

    fast.plain_run_done = noting_done
    lane = PlainStepLane(gmap.width, gmap.height, world.n_indicators)
    act = ActionReader(gmap.width, gmap.height, world.n_indicators)
    seq, lane_steps, all_steps = 0, 0, 0
    for mask in range(1 << gmap.n_doors):
        p = world.reset(mask, True)
        d, d_fast = python.start_episode(p), fast.start_episode(p)
        while d is not None:
            assert d_fast is not None and (d_fast.action, d_fast.watch) == (d.action, d.watch)
            if not lane.armed:  # after an answer of the Python path, as the session does
                lane.arm(fast, seq, (p.episode, p.step + 1), d_fast.watch)
            p = world.step(d.action, d.watch)
            seq += 1
            all_steps += 1
            out = lane.step(observation(p, seq, p.episode and 0, gmap.width, gmap.height)) \
                if lane.armed else None
            d = python.step(p)
            if out is not None:
                lane_steps += 1
                a = act(out)
                assert d is not None and (a.action, a.watch) == (d.action, d.watch)
                d_fast = d  # (the lane answered; its learner's decision is the action sent)
                continue
            if lane.armed:
                lane.take_back()
            d_fast = fast.step(p)
            assert (d is None) == (d_fast is None)
        if lane.armed:
            lane.take_back()
    assert lane_steps > all_steps / 2
    assert (lane.takeovers > 0) == takes_over
    assert (EV_RETURN in hand_backs) == takes_over
    assert fast.events == python.events
    for qf, qp in zip([fast.pi, *(c.q for c in fast.contingencies)],
                      [python.pi, *(c.q for c in python.contingencies)]):
        np.testing.assert_array_equal(qf, qp)
    assert fast.rng.bit_generator.state == python.rng.bit_generator.state
