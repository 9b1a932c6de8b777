"""The simulator's compiled lane (``nodes.sim_lane``) steps the world exactly as
``GridWorld.step`` does and encodes the same observation bytes, and declines, changing
nothing, every step that ends an episode and every action it is not sure of. The whole-stack
parity with the batch runner, lanes on and off, is ``test_ros_protocol``'s."""

from __future__ import annotations

from array import array
import random

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from prospective_repair.core.config import WorldConfig
from prospective_repair.core.seeding import TrialStreams
from prospective_repair.core.world import draw_indicators, GridWorld, Watch
from prospective_repair.nodes import common
from prospective_repair.nodes.sim_lane import WorldStepLane

ACT = common.WireFormat(Int32MultiArray, common.ACTION_FIELDS)


def world_pair(gmap, step_cap: int, seed: int, per_cell: int = 3):
    cfg = WorldConfig(step_cap=step_cap, indicators_per_cell=per_cell)
    ind = draw_indicators(gmap, TrialStreams.make(seed, 0).layout, per_cell)
    return GridWorld(gmap, ind, cfg), GridWorld(gmap, ind, cfg)


def action(seq: int, h, a: int, watch: Watch | None) -> bytes:
    w = (-1, -1, -1) if watch is None else (watch.x, watch.y, watch.bit)
    return ACT.encode((seq, h.episode, h.step, a, *w))


@pytest.mark.parametrize('which, step_cap', [('paper', 80), ('door', 40), ('tiny', 30)])
def test_lane_steps_equal_world_steps(paper_map, door_map, tiny_map, which, step_cap):
    """Random actions and watches, buttons live or inert, random doors: the lane's observation
    bytes are the encoding of GridWorld.step's percept, and it declines exactly the steps that
    end an episode (which then go to the reference step, as in the node)."""
    gmap = {'paper': paper_map, 'door': door_map, 'tiny': tiny_map}[which]
    python, lane_world = world_pair(gmap, step_cap, seed=len(which))
    k = python.n_indicators
    wire = common.WireFormat(Float64MultiArray, common.observation_fields(k))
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
            out = lane.step(msg)
            p = python.step(a, watch)
            seq += 1
            if out is None:  # only an episode's last step is declined
                assert p.episode_end
                assert lane.take_back() == seq - 1
                h, g = lane_world.hidden_state(), python.hidden_state()
                assert (h.cell, h.step) != (g.cell, g.step)  # the lane changed nothing
                ends += 1
                break
            made += 1
            assert out == wire.encode(common.observation_values(seq, stage, gmap.width,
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
    wire = common.WireFormat(Float64MultiArray, common.observation_fields(world.n_indicators))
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
    before = (lane.st.copy(), bytes(lane.out_buf))
    for what, values in variants.items():
        assert lane.step(ACT.encode(values)) is None, what
        assert np.array_equal(lane.st, before[0]) and bytes(lane.out_buf) == before[1], what
    other = [serialize_message(Int32MultiArray(data=array('i', good))),  # no labels
             ACT.encode(good)[:-4], b'junk']
    for msg in other:
        assert lane.step(msg) is None
    assert lane.step(ACT.encode(good)) is not None


def test_lane_needs_a_world_of_its_observation_layout(door_map):
    world, _ = world_pair(door_map, 40, seed=1)
    wrong = common.WireFormat(Float64MultiArray, common.observation_fields(2))
    with pytest.raises(RuntimeError, match='layout'):
        WorldStepLane(world, wrong)


def test_lane_steps_a_world_without_indicators(door_map):
    python, lane_world = world_pair(door_map, 40, seed=2, per_cell=0)
    wire = common.WireFormat(Float64MultiArray, common.observation_fields(0))
    lane = WorldStepLane(lane_world, wire)
    python.reset(1, True)
    lane_world.reset(1, True)
    lane.arm(0, 0)
    out = lane.step(action(0, python.hidden_state(), 2, None))
    p = python.step(2)
    assert out == wire.encode(common.observation_values(1, 0, door_map.width, door_map.height,
                                                        p))
