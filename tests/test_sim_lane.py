"""The simulator's compiled lane (``nodes.sim_lane``) steps the world exactly as
``GridWorld.step`` does and encodes the same observation bytes, and declines, changing
nothing, every step that ends an episode and every action it is not sure of. The whole-stack
parity with the batch runner, lanes on and off, is ``test_gridworld_sim``'s."""

from __future__ import annotations

from array import array
import json
import random

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from prospective_repair.core.config import WorldConfig
from prospective_repair.core.seeding import TrialStreams
from prospective_repair.core.world import draw_indicators, GridWorld, Watch
from prospective_repair.nodes.gridworld_sim import GridworldSim
from prospective_repair.nodes.messages import (ACTION_FIELDS, encode_command, observation_fields,
                                               observation_values)
from prospective_repair.nodes import sim_lane
from prospective_repair.nodes.sim_lane import WorldStepLane
from prospective_repair.nodes.wire import ObservationReader, WireFormat


ACT = WireFormat(Int32MultiArray, ACTION_FIELDS)


def world_pair(gmap, step_cap: int, seed: int, per_cell: int = 3):
    cfg = WorldConfig(step_cap=step_cap, indicators_per_cell=per_cell)
    ind = draw_indicators(gmap, TrialStreams.make(seed, 0).layout, per_cell)
    return GridWorld(gmap, ind, cfg), GridWorld(gmap, ind, cfg)


def action(seq: int, h, a: int, watch: Watch | None) -> bytes:
    w = (-1, -1, -1) if watch is None else (watch.x, watch.y, watch.bit)
    return ACT.encode((seq, h.episode, h.step, a, *w))


def lane_state(lane: WorldStepLane) -> np.ndarray:
    """All of the lane's state but the scratch slots an action's values are read into."""
    return np.concatenate([lane.st[:sim_lane.ACT_VALUES], lane.st[sim_lane.HEAD:]])


@pytest.mark.parametrize('which, step_cap', [('paper', 80), ('door', 40), ('tiny', 30)])
def test_lane_steps_equal_world_steps(paper_map, door_map, tiny_map, which, step_cap):
    """Random actions and watches, buttons live or inert, random doors: the lane's observation
    bytes are the encoding of GridWorld.step's percept, and it declines exactly the steps that
    end an episode (which then go to the reference step, as in the node)."""
    gmap = {'paper': paper_map, 'door': door_map, 'tiny': tiny_map}[which]
    python, lane_world = world_pair(gmap, step_cap, seed=len(which))
    k = python.n_indicators
    wire = WireFormat(Float64MultiArray, observation_fields(k))
    lane = WorldStepLane(lane_world, wire)
    rng = random.Random(step_cap)
    seq, stage, made, ends = 0, 3, 0, 0
    for episode in range(40):
        mask, live = rng.randrange(1 << gmap.n_doors), rng.random() < 0.7
        python.reset(mask, live)
        lane_world.reset(mask, live)
        lane.arm(seq, stage)
        while True:
            a = rng.randrange(4)
            watch = None if k == 0 or rng.random() < 0.5 else Watch(
                rng.randrange(gmap.width), rng.randrange(gmap.height), rng.randrange(k))
            msg = action(seq, python.hidden_state(), a, watch)
            before = lane_state(lane)
            out = lane.step(msg)
            p = python.step(a, watch)
            seq += 1
            if out is None:  # only an episode's last step is declined, changing nothing
                assert p.episode_end
                assert np.array_equal(lane_state(lane), before)
                assert lane.take_back() == seq - 1
                lane_world.step(a, watch)  # the node's Python path makes it
                h, g = lane_world.hidden_state(), python.hidden_state()
                assert (h.cell, h.closed_mask, h.step, h.done) == \
                    (g.cell, g.closed_mask, g.step, g.done)
                ends += 1
                break
            made += 1
            assert out == wire.encode(observation_values(seq, stage, gmap.width,
                                                         gmap.height, p))
            if rng.random() < 0.05:  # the node takes back now and then (markers)
                assert lane.take_back() == seq
                h, g = lane_world.hidden_state(), python.hidden_state()
                assert (h.cell, h.closed_mask, h.step, h.episode, h.done) == \
                    (g.cell, g.closed_mask, g.step, g.episode, g.done)
                lane.arm(seq, stage)
        seq += 1  # the next episode's start observation
    assert made > 500 and ends == 40


def test_lane_declines_and_changes_nothing(door_map):
    world, _ = world_pair(door_map, 40, seed=1)
    wire = WireFormat(Float64MultiArray, observation_fields(world.n_indicators))
    lane = WorldStepLane(world, wire)
    world.reset(0, True)
    lane.arm(7, 0)
    h = world.hidden_state()
    good = (7, h.episode, h.step, 1, -1, -1, -1)
    variants = {
        'negative seq': (-1, *good[1:]),
        'a repeat': (6, *good[1:]),
        'ahead': (8, *good[1:]),
        'another episode': (7, h.episode + 1, *good[2:]),
        'another step': (7, h.episode, h.step + 1, *good[3:]),
        'action 4': (*good[:3], 4, -1, -1, -1),
        'action -1': (*good[:3], -1, -1, -1, -1),
        'watch off the map': (*good[:4], door_map.width, 0, 0),
        'watch bit 3': (*good[:4], 1, 1, 3),
        'half a watch': (*good[:4], -1, 2, 0),
    }
    before = (lane_state(lane), bytes(lane.out_buf))
    for what, values in variants.items():
        assert lane.step(ACT.encode(values)) is None, what
        assert np.array_equal(lane_state(lane), before[0]) and bytes(lane.out_buf) == before[1], \
            what
    other = [serialize_message(Int32MultiArray(data=array('i', good))),  # no labels
             ACT.encode(good)[:-4], b'junk', bytearray(ACT.encode(good))]  # bytes only
    for msg in other:
        assert lane.step(msg) is None
    assert lane.step(ACT.encode(good)) is not None


def test_lane_needs_a_world_of_its_observation_layout(door_map):
    world, _ = world_pair(door_map, 40, seed=1)
    wrong = WireFormat(Float64MultiArray, observation_fields(2))
    with pytest.raises(RuntimeError, match='layout'):
        WorldStepLane(world, wrong)


def test_lane_steps_a_world_without_indicators(door_map):
    python, lane_world = world_pair(door_map, 40, seed=2, per_cell=0)
    wire = WireFormat(Float64MultiArray, observation_fields(0))
    lane = WorldStepLane(lane_world, wire)
    python.reset(1, True)
    lane_world.reset(1, True)
    lane.arm(0, 0)
    out = lane.step(action(0, python.hidden_state(), 2, None))
    p = python.step(2)
    assert out == wire.encode(observation_values(1, 0, door_map.width, door_map.height,
                                                 p))


# -- the node: lane on and off publish the same ------------------------------------------------
def _sim_run(ros, compiled: bool, marker_rate: float, n: int = 4000):
    """A real simulator driven with random answers (watches, repeats, bad bytes, forced
    re-sends, episodes of 70 steps, buttons live); what it published and reported."""
    sim = ros.add(GridworldSim(context=ros.context, parameter_overrides=[
        Parameter('compiled_steps', value=compiled), Parameter('wait_for_command', value=False),
        Parameter('buttons_live', value=True), Parameter('marker_rate', value=marker_rate),
        Parameter('log_period', value=0.0), Parameter('world.step_cap', value=70),
        Parameter('stop_after_steps', value=n - 500)]))
    published, stats = [], []
    publish = sim.obs_pub.publish
    sim.obs_pub.publish = lambda m: (published.append(m), publish(m))
    publish_stats = sim.stats_pub.publish
    sim.stats_pub.publish = lambda m: (stats.append(m.data), publish_stats(m))
    sim.session.state = 'waiting_command'
    sim._send(sim.session.try_start_episode())
    read = ObservationReader()
    rng = random.Random(3)
    prev = None
    for i in range(n):
        if i == n // 3:  # by hand: stage 2, doors 1 and 3 closed from the next episode
            sim._on_command(Int32MultiArray(data=encode_command(-1, 2, True, [1, 3])))
        o = read(published[-1])
        p = o.percept
        w = (-1, -1, -1) if rng.random() < 0.5 else (
            rng.randrange(o.width), rng.randrange(o.height), rng.randrange(len(p.indicators)))
        msg = ACT.encode((o.seq, p.episode, p.step, rng.randrange(4), *w))
        r = rng.random()
        if r < 0.03 and prev is not None:
            sim._on_action(prev)  # an old answer again
        elif r < 0.05:
            sim._on_action(msg[:-4])  # bad
        elif r < 0.06:
            sim.session.t_sent = 0.0  # the learner is late: the tick re-sends
            sim._tick()
        sim._on_action(msg)
        prev = msg
        if sim.session.state == 'stopped':
            break
    report = sim.report()
    for k in ('stepping_wall_s', 'steps_per_s', 'steps_per_s_after_warmup',
              'cpu_us_per_step_after_warmup', 'main_thread_cpu_us_per_step_after_warmup'):
        report.pop(k)
    compiled_steps = report.pop('compiled_steps')
    stats = [{k: v for k, v in json.loads(s).items() if k != 'wall_s'} for s in stats]
    h = sim.world.hidden_state()
    ros.remove(sim)
    return published, stats, report, (h.cell, h.closed_mask, h.step, h.episode, h.done), \
        compiled_steps


@pytest.mark.parametrize('marker_rate', [0.0, 1e6], ids=['no_markers', 'markers_every_step'])
def test_node_publishes_the_same_with_and_without_the_lane(ros, marker_rate):
    """Observation bytes (the stage of a command by hand included), episode stats, counters and
    the final world agree; markers on every step hand the world back every time."""
    fast, slow = _sim_run(ros, True, marker_rate), _sim_run(ros, False, marker_rate)
    assert fast[:4] == slow[:4]
    assert slow[4] == 0
    assert fast[4] > 2000 if marker_rate == 0.0 else fast[4] > 1000
    assert slow[2]['duplicate_actions'] > 0 and slow[2]['bad_messages']
    assert slow[2]['resent_observations'] > 0 and len(slow[1]) > 20
    read = ObservationReader()
    assert {read(m).stage for m in fast[0]} == {0, 2}
