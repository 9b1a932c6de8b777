"""Learner checkpoints (``core/checkpoint.py``): a learner run on a small map, checkpointed in
the middle of a repair, restored, and both going on make the same decisions and end with the
same schema; the file is written atomically and keeps the previous good one; truncated,
corrupt, foreign and mismatched files are refused with a clear message."""

from __future__ import annotations

import copy
import dataclasses
import json
import pickle

import numpy as np
import pytest

from prospective_repair.core import checkpoint as ck
from prospective_repair.core.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from prospective_repair.core.gridmap import parse_map
from prospective_repair.core.repair import ACQUIRE, EXECUTE, ProspectiveLearner, REPAIR
from prospective_repair.core.seeding import AGENT, LAYOUT, stream
from prospective_repair.core.world import draw_indicators, GridWorld

from conftest import DOOR_MAP

SEED = 3
DOOR_1 = 1  # the mask of door index 0 (the map's door '1')


def small_cfg(cfg):
    return dataclasses.replace(cfg, world=dataclasses.replace(cfg.world, step_cap=300))


def episode(world: GridWorld, learner: ProspectiveLearner, mask: int, live: bool) -> list:
    """One episode; the learner's decisions (action, watch) in order."""
    p = world.reset(mask, live)
    d = learner.start_episode(p)
    out = []
    while d is not None:
        out.append((d.action, d.watch))
        p = world.step(d.action, d.watch)
        d = learner.step(p)
    return out


def schedule(e: int) -> tuple[int, int, bool]:
    """(stage, door mask, buttons live) of episode e: all open, then door 1 closed."""
    return (0, 0, False) if e < 80 else (1, DOOR_1, True)


def run(world, learner, first: int, last: int) -> list:
    decisions = []
    for e in range(first, last):
        stage, mask, live = schedule(e)
        if stage != learner.stage:
            learner.set_stage(stage)
        decisions.append(episode(world, learner, mask, live))
    return decisions


@pytest.fixture(scope='module')
def mid_repair(cfg):
    """A learner run until it is repairing (pi learned, door 1 closed, g found), its world, and
    the episode it is at."""
    c = small_cfg(cfg)
    gmap = parse_map(DOOR_MAP, 'door.txt')
    indicators = draw_indicators(gmap, stream(SEED, 0, LAYOUT), c.world.indicators_per_cell)
    world = GridWorld(gmap, indicators, c.world)
    learner = ProspectiveLearner(gmap.width, gmap.height, world.n_indicators, c,
                                 stream(SEED, 0, AGENT))
    learner.set_stage(0)
    e = 0
    while learner.mode != REPAIR or learner._repair.episodes < 2:
        run(world, learner, e, e + 1)
        e += 1
        assert e < 400, f'no repair under way after {e} episodes (mode {learner.mode})'
    return c, world, learner, e


def test_saved_attributes_cover_the_learner(cfg):
    """Every attribute of the learner is saved or deliberately given anew: a field added to
    ProspectiveLearner fails here until the checkpoint knows it."""
    learner = ProspectiveLearner(4, 3, 2, cfg, np.random.default_rng(0))
    assert set(vars(learner)) == set(ck.SAVED) | set(ck.NOT_SAVED)
    assert not set(ck.SAVED) & set(ck.NOT_SAVED)


def test_restored_learner_goes_on_exactly_like_the_original(mid_repair, tmp_path):
    c, world, learner, e = mid_repair
    original, world_a = copy.deepcopy(learner), copy.deepcopy(world)
    path = save_checkpoint(original, tmp_path / 'learner.ckpt', extra={'events_sent': 7})
    rng = stream(SEED, 0, AGENT)  # what a restarted node makes, then given the saved state
    got = load_checkpoint(path, c, rng, shape=(learner.width, learner.height,
                                               learner.n_indicators))
    restored, world_b = got.learner, copy.deepcopy(world)
    assert got.extra == {'events_sent': 7} and got.path == path and not got.refused
    assert restored.rng is rng and restored.mode == REPAIR and restored.episode == e - 1
    assert got.header['episode'] == e - 1 and got.header['mode'] == REPAIR
    np.testing.assert_array_equal(restored.pi, original.pi)
    # The repair in progress shares its record and candidates with the learner's lists.
    assert restored._repair.record is restored.repairs[-1]
    assert restored._repair.candidates is restored.repairs[-1].candidates

    a = run(world_a, original, e, e + 150)
    b = run(world_b, restored, e, e + 150)
    assert a == b
    assert sum(map(len, a)) > 1000
    assert original.mode == restored.mode == EXECUTE
    assert len(original.contingencies) == len(restored.contingencies) >= 1
    for x, y in zip(original.contingencies, restored.contingencies):
        np.testing.assert_array_equal(x.q, y.q)
        assert (x.trigger, x.zone, x.features) == (y.trigger, y.zone, y.features)
    np.testing.assert_array_equal(original.pi, restored.pi)
    assert original.events == restored.events
    assert original.rng.bit_generator.state == restored.rng.bit_generator.state


# Where the classes of a learner state lived when the learner was one module, core/repair.py:
# checkpoints written then name them so.
OLD_NAMES = {'Policy': 'Policy', 'Contingency': 'Contingency', 'RepairRecord': 'RepairRecord',
             'Candidate': 'Candidate', 'TreeResult': 'TreeResult',
             'EpisodeTrace': 'EpisodeTrace', 'TriggerSearch': '_RepairState'}


def test_a_checkpoint_naming_the_classes_as_core_repair_py_did_loads(mid_repair, tmp_path):
    """Written with every class named ``prospective_repair.core.repair.<old name>`` (as before
    the learner became the package core/repair/), a checkpoint loads and goes on like the
    original."""
    c, world, learner, e = mid_repair
    objects = [learner.root, learner.repairs[-1], learner.repairs[-1].candidates[0],
               learner.repairs[-1].tree, learner.root.snapshot[0], learner._repair,
               learner._repair.contingency]
    classes = {type(o) for o in objects}
    assert {k.__name__ for k in classes} == set(OLD_NAMES)
    original, world_a = copy.deepcopy(learner), copy.deepcopy(world)
    now = {k: (k.__module__, k.__qualname__) for k in classes}
    try:
        for k in classes:
            k.__module__, k.__qualname__ = 'prospective_repair.core.repair', OLD_NAMES[k.__name__]
        path = save_checkpoint(original, tmp_path / 'old.ckpt')
    finally:
        for k, (module, qualname) in now.items():
            k.__module__, k.__qualname__ = module, qualname
    payload = path.read_bytes()
    assert b'core.repair.schema' not in payload and b'_RepairState' in payload
    restored = load_checkpoint(path, c, stream(SEED, 0, AGENT), fallback=False).learner
    assert {type(o).__module__ for o in (restored.root, restored._repair)} == {
        'prospective_repair.core.repair.schema', 'prospective_repair.core.repair.compensatory'}
    assert run(world_a, original, e, e + 100) == run(copy.deepcopy(world), restored, e, e + 100)
    assert original.events == restored.events


def test_a_checkpoint_written_before_policies_kept_percepts_given_up_loads(mid_repair, tmp_path):
    """Written before policies kept the percepts of repairs given up apart from the others left
    out of their trees (``Policy.given_up``), a checkpoint loads with none kept, and goes on
    like the original."""
    c, world, learner, e = mid_repair

    def policies(lrn):
        return [lrn.root, *(k.policy for k in lrn.contingencies), lrn._repair.contingency.policy]

    original, world_a = copy.deepcopy(learner), copy.deepcopy(world)
    assert all(p.given_up == set() for p in policies(original))
    old = copy.deepcopy(learner)
    for p in policies(old):
        del p.__dict__['given_up']
    path = save_checkpoint(old, tmp_path / 'old.ckpt')
    restored = load_checkpoint(path, c, stream(SEED, 0, AGENT), fallback=False).learner
    assert all(p.given_up == set() for p in policies(restored))
    assert run(world_a, original, e, e + 100) == run(copy.deepcopy(world), restored, e, e + 100)


def test_checkpoint_before_the_first_context_change(cfg, tmp_path):
    """A learner still acquiring pi: the stage change after the restore freezes pi as in the
    original."""
    c = small_cfg(cfg)
    gmap = parse_map(DOOR_MAP, 'door.txt')
    indicators = draw_indicators(gmap, stream(1, 0, LAYOUT), c.world.indicators_per_cell)
    world = GridWorld(gmap, indicators, c.world)
    learner = ProspectiveLearner(gmap.width, gmap.height, world.n_indicators, c,
                                 stream(1, 0, AGENT))
    run(world, learner, 0, 40)
    assert learner.mode == ACQUIRE
    path = save_checkpoint(learner, tmp_path / 'a.ckpt')
    restored = load_checkpoint(path, c, stream(1, 0, AGENT)).learner
    w2 = copy.deepcopy(world)
    assert run(world, learner, 40, 120) == run(w2, restored, 40, 120)
    assert learner.events == restored.events


def test_saving_keeps_the_previous_good_checkpoint(mid_repair, tmp_path):
    c, _, learner, _ = mid_repair
    path = tmp_path / 'learner.ckpt'
    save_checkpoint(learner, path, extra={'n': 1})
    assert not ck.prev_path(path).exists()
    save_checkpoint(learner, path, extra={'n': 2})
    assert load_checkpoint(ck.prev_path(path), c, stream(SEED, 0, AGENT),
                           fallback=False).extra == {'n': 1}
    # A damaged current checkpoint is not rotated into .prev: the good .prev stays.
    path.write_bytes(path.read_bytes()[:-10])
    save_checkpoint(learner, path, extra={'n': 3})
    assert load_checkpoint(path, c, stream(SEED, 0, AGENT)).extra == {'n': 3}
    assert load_checkpoint(ck.prev_path(path), c, stream(SEED, 0, AGENT),
                           fallback=False).extra == {'n': 1}
    assert not list(tmp_path.glob('.*tmp*'))  # no temporary file left behind


def damage(blob: bytes, kind: str) -> bytes:
    if kind == 'truncated':
        return blob[:len(blob) // 2]
    if kind == 'bit_flip':
        i = len(blob) - 50
        return blob[:i] + bytes([blob[i] ^ 0x40]) + blob[i + 1:]
    if kind == 'empty':
        return b''
    if kind == 'not_a_checkpoint':
        return b'PK\x03\x04 some zip file'
    if kind == 'no_header':
        return ck.MAGIC + b'{"format": 1'
    if kind == 'magic_only':
        return ck.MAGIC[:10]
    if kind == 'extra_bytes':
        return blob + b'junk'
    raise AssertionError(kind)


MESSAGES = {'truncated': 'truncated', 'bit_flip': 'checksum', 'empty': 'empty',
            'not_a_checkpoint': 'not a learner checkpoint', 'no_header': 'header',
            'magic_only': 'truncated', 'extra_bytes': 'after the payload'}


@pytest.mark.parametrize('kind', sorted(MESSAGES))
def test_damaged_checkpoint_is_refused_and_the_previous_one_used(mid_repair, tmp_path, kind):
    c, _, learner, _ = mid_repair
    path = tmp_path / 'learner.ckpt'
    save_checkpoint(learner, path, extra={'n': 1})
    save_checkpoint(learner, path, extra={'n': 2})
    path.write_bytes(damage(path.read_bytes(), kind))
    with pytest.raises(CheckpointError, match=MESSAGES[kind]) as exc:
        load_checkpoint(path, c, stream(SEED, 0, AGENT), fallback=False)
    assert str(path) in str(exc.value) and '\n' not in str(exc.value)
    got = load_checkpoint(path, c, stream(SEED, 0, AGENT))
    assert got.extra == {'n': 1} and got.path == ck.prev_path(path)
    assert len(got.refused) == 1 and MESSAGES[kind] in got.refused[0]


def test_both_damaged_or_missing_is_refused(mid_repair, tmp_path):
    c, _, learner, _ = mid_repair
    path = tmp_path / 'learner.ckpt'
    with pytest.raises(CheckpointError, match='no checkpoint there.*no learner.ckpt.prev'):
        load_checkpoint(path, c, stream(SEED, 0, AGENT))
    save_checkpoint(learner, path)
    save_checkpoint(learner, path)
    for p in (path, ck.prev_path(path)):
        p.write_bytes(p.read_bytes()[:100])
    with pytest.raises(CheckpointError, match='truncated.*truncated'):
        load_checkpoint(path, c, stream(SEED, 0, AGENT))


def test_other_parameters_shape_or_format_are_refused(mid_repair, tmp_path):
    c, _, learner, _ = mid_repair
    path = save_checkpoint(learner, tmp_path / 'learner.ckpt')
    other = dataclasses.replace(c, q_learning=dataclasses.replace(c.q_learning, alpha=0.5))
    with pytest.raises(CheckpointError, match=r'other learning parameters \(q_learning.alpha'):
        load_checkpoint(path, other, stream(SEED, 0, AGENT), fallback=False)
    with pytest.raises(CheckpointError, match='made for a 8 x 5 world'):
        load_checkpoint(path, c, stream(SEED, 0, AGENT), shape=(9, 5, 1), fallback=False)
    with pytest.raises(CheckpointError, match='generator'):
        load_checkpoint(path, c, np.random.Generator(np.random.MT19937(0)), fallback=False)
    blob = path.read_bytes()
    end = blob.index(b'\n', len(ck.MAGIC))
    header = json.loads(blob[len(ck.MAGIC):end])
    header['format'] = 99
    path.write_bytes(ck.MAGIC + json.dumps(header).encode() + blob[end:])
    with pytest.raises(CheckpointError, match='format 99, this version reads 1'):
        load_checkpoint(path, c, stream(SEED, 0, AGENT), fallback=False)


def test_a_payload_with_foreign_classes_is_not_unpickled(tmp_path, cfg):
    """Even with a matching checksum, only the classes of a learner state are loaded."""
    import hashlib
    payload = pickle.dumps({'state': dict.fromkeys(ck.SAVED), 'evil': print})
    header = {'format': ck.FORMAT, 'payload_bytes': len(payload),
              'sha256': hashlib.sha256(payload).hexdigest()}
    path = tmp_path / 'evil.ckpt'
    path.write_bytes(ck.MAGIC + json.dumps(header).encode() + b'\n' + payload)
    with pytest.raises(CheckpointError, match='builtins.print is not part of a learner state'):
        load_checkpoint(path, cfg, np.random.default_rng(0), fallback=False)


def test_checkpoint_module_does_not_import_rclpy():
    import subprocess
    import sys
    code = ('import sys, prospective_repair.core.checkpoint; '
            "sys.exit(1 if 'rclpy' in sys.modules else 0)")
    assert subprocess.run([sys.executable, '-c', code], timeout=60).returncode == 0
