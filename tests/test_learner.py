"""``nodes/learner.py``. Its checkpoints with the real nodes as separate processes (two-door map,
short curriculum, a reserved ROS_DOMAIN_ID, localhost discovery): the learner is SIGKILLed
mid-run once a checkpoint holds a contingency, a new learner resumes from it and the run
completes with the contingencies intact; a truncated checkpoint is refused with one line and exit
code 2; a corrupt checkpoint with a good .prev resumes from the .prev and keeps it. Every process
a test starts is stopped by its pid, also when the test fails."""

from __future__ import annotations

import json
import os
from pathlib import Path
import shutil
import signal
import subprocess

from prospective_repair.core.checkpoint import CheckpointError, read_header

from conftest import PYTHON
from ros_support import script_env, SCRIPTS, wait_for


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
