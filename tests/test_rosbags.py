"""Bags that third-party tools read: ``rosbags`` (a pure-Python rosbag2 reader, as a user without
ROS would use it) opens the shipped sample bag and a bag freshly recorded by ``run_stack.sh``
from the real nodes, and decodes every message with its ROS 2 Jazzy type store; each channel's
``topic_type_hash`` (the MCAP channel metadata, as rosbag2 writes it) equals the RIHS01 hash
rosbags computes, from its Jazzy store and from the definitions the bag itself carries; the
message counts equal those of the project's own reader."""

from __future__ import annotations

from collections import Counter
import json
from pathlib import Path
import subprocess

from mcap.reader import make_reader
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores

from prospective_repair.bag import PROJECT_TOPICS
from prospective_repair.bag.reader import open_bag
from test_ros_multiprocess import (alive, domain, procs, script_env, SCRIPTS,  # noqa: F401
                                   small_inputs)

from conftest import REPO_ROOT

SAMPLE = REPO_ROOT / 'bags' / 'sample_small.mcap'
JAZZY = get_typestore(Stores.ROS2_JAZZY)


def check_with_rosbags(bag: Path) -> dict[str, int]:
    """Everything rosbags can check; returns the decoded messages per topic."""
    with bag.open('rb') as fh:
        summary = make_reader(fh).get_summary()
    total = sum(summary.statistics.channel_message_counts.values())
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id]
        assert ch.message_encoding == 'cdr' and schema.encoding == 'ros2msg'
        assert ch.metadata['topic_type_hash'] == JAZZY.hash_rihs01(schema.name), ch.topic
    decoded: Counter[str] = Counter()
    with AnyReader([bag], default_typestore=JAZZY) as reader:
        assert reader.message_count == total
        assert {c.topic for c in reader.connections} == {f'/{t}' for t in PROJECT_TOPICS}
        for conn in reader.connections:
            assert conn.msgtype == PROJECT_TOPICS[conn.topic[1:]]
            assert conn.ext.serialization_format == 'cdr' and conn.ext.offered_qos_profiles
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)  # raises on anything undecodable
            if conn.msgtype == 'std_msgs/msg/String':
                assert isinstance(json.loads(msg.data), dict)
            decoded[conn.topic] += 1
    assert sum(decoded.values()) == total  # 100% of the messages
    # The definitions the bag carries (its ros2msg schemas) give the same hashes.
    with AnyReader([bag]) as own:
        for conn in own.connections:
            assert own.typestore.hash_rihs01(conn.msgtype) == JAZZY.hash_rihs01(conn.msgtype)
    # And the same counts as the project's own reader.
    ours = Counter(m.topic for m in open_bag(bag).messages())
    assert dict(ours) == dict(decoded)
    return dict(decoded)


def test_rosbags_decodes_every_message_of_the_sample_bag():
    counts = check_with_rosbags(SAMPLE)
    assert counts['/observation'] == 7796 and sum(counts.values()) == 16039


# Several processes on 2 shared cores: a run starved by other load may time out; retry once.
@pytest.mark.flaky(reruns=1)
def test_rosbags_decodes_every_message_of_a_fresh_recording(small_inputs, procs, domain,
                                                             tmp_path):
    bag = tmp_path / 'fresh.mcap'
    out = small_inputs['out']
    stack = procs.start([str(SCRIPTS / 'run_stack.sh'), '--map', str(small_inputs['map']),
                         '--curriculum', str(small_inputs['curriculum']),
                         '--learning', str(small_inputs['learning']), '--episodes', '40',
                         '--out', str(out), '--domain-id', str(domain), '--bag', str(bag)],
                        tmp_path / 'run_stack.log', env=script_env())
    try:
        stack.wait(150)
    except subprocess.TimeoutExpired:
        pass
    if (out / 'pids').exists():
        words = (out / 'pids').read_text().split()
        procs.extra_pids = [int(w) for w in words[1::2]]
    assert stack.returncode == 0, (tmp_path / 'run_stack.log').read_text()[-3000:]
    counts = check_with_rosbags(bag)
    teacher = json.loads((out / 'teacher.json').read_text())
    assert counts['/episode_stats'] >= 40 and counts['/learner_events'] == 40
    assert counts['/action'] == teacher['agent_steps']
