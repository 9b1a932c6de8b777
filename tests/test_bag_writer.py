"""``bag/writer.py`` without a ROS runtime: every project message type written and read back;
the rosbag2 MCAP layout checked with the plain ``mcap`` reader (profile, encodings, full schema
text, QoS metadata, log and publish times, the ``rosbag2`` record, the summary); a bag abandoned
without its summary; what the writer refuses."""

from __future__ import annotations

from collections import Counter
import json
from pathlib import Path
import subprocess
import sys

from mcap.reader import make_reader
from nav_msgs.msg import OccupancyGrid
import pytest
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
from std_msgs.msg import Float64MultiArray, Int32MultiArray, String
import yaml

from prospective_repair.bag import BagError, PROJECT_TOPICS, writer as bw
from prospective_repair.bag.reader import open_bag
from prospective_repair.bag.writer import BagWriter, message_definition, qos_profile
from prospective_repair.nodes.messages import ACTION_FIELDS

from bag_support import check_rosbag2_layout, CLASSES, fake_run, SAMPLE_BAG, T0, write_bag
from conftest import REPO_ROOT
from ros_support import script_env, SCRIPTS


# -- tests ------------------------------------------------------------------------------------
def test_round_trip_of_every_project_type(tmp_path):
    run = fake_run()
    path = tmp_path / 'run.mcap'
    write_bag(path, run)
    bag = open_bag(path)
    assert bag.complete and not bag.notes and bag.ros_distro == 'jazzy'
    assert set(bag.topics) == {'/' + t for t, _, _ in run}
    got = list(bag.messages())
    assert [(m.topic, m.data) for m in got] == [('/' + t, d) for t, _, d in run]
    assert [m.log_time for m in got] == [T0 + i * 1_000_000 for i in range(len(run))]
    assert all(m.publish_time == m.log_time - 500 for m in got)
    # Decoded without ROS (mcap_ros2) they equal what was published.
    for (m, obj), (topic, msg, _) in zip(bag.decoded(), run):
        assert m.type_name == PROJECT_TOPICS[topic]
        if isinstance(msg, String):
            assert obj.data == msg.data
        elif isinstance(msg, (Float64MultiArray, Int32MultiArray)):
            assert list(obj.data) == list(msg.data)
            assert obj.layout.dim[0].label == msg.layout.dim[0].label
        elif isinstance(msg, OccupancyGrid):
            assert (obj.info.width, obj.info.height) == (4, 3)
            assert list(obj.data) == list(msg.data) and obj.header.frame_id == 'map'
        else:
            assert obj.markers[0].text == msg.markers[0].text
            assert obj.markers[0].pose.position.x == msg.markers[0].pose.position.x
        # ... and rclpy reads the recorded bytes back as the same message.
        assert deserialize_message(m.data, CLASSES[m.type_name]) == msg
    assert sum(t.count for t in bag.topics.values()) == len(run)


def test_rosbag2_layout(tmp_path):
    run = fake_run()
    path = tmp_path / 'run.mcap'
    write_bag(path, run)
    counts = check_rosbag2_layout(path)
    assert counts == {'/' + t: sum(1 for x, _, _ in run if x == t) for t, _, _ in run}


def test_schema_text_is_rosbag2s_concatenation():
    """The .msg text, then each dependency once, depth first in sorted order, after 80 '=' and
    'MSG: pkg/Type' (rosbag2_storage_mcap's MessageDefinitionCache)."""
    share = bw.share_dir('std_msgs') / 'msg'
    text = message_definition('std_msgs/msg/Float64MultiArray')
    sep = '\n' + '=' * 80 + '\n'
    assert text == (share.joinpath('Float64MultiArray.msg').read_text()
                    + sep + 'MSG: std_msgs/MultiArrayLayout\n'
                    + share.joinpath('MultiArrayLayout.msg').read_text()
                    + sep + 'MSG: std_msgs/MultiArrayDimension\n'
                    + share.joinpath('MultiArrayDimension.msg').read_text())
    assert message_definition('std_msgs/msg/String') == share.joinpath('String.msg').read_text()
    heads = [line for line in message_definition('visualization_msgs/msg/MarkerArray')
             .splitlines() if line.startswith('MSG: ')]
    assert heads == ['MSG: ' + t for t in (
        'visualization_msgs/Marker', 'builtin_interfaces/Duration', 'geometry_msgs/Point',
        'geometry_msgs/Pose', 'geometry_msgs/Quaternion', 'geometry_msgs/Vector3',
        'sensor_msgs/CompressedImage', 'std_msgs/Header', 'builtin_interfaces/Time',
        'std_msgs/ColorRGBA', 'visualization_msgs/MeshFile', 'visualization_msgs/UVCoordinate')]
    with pytest.raises(BagError, match='no message definition for std_msgs/msg/Nope'):
        message_definition('std_msgs/msg/Nope')


def test_qos_and_metadata_yaml_as_rosbag2_dumps_them():
    text = bw.qos_profiles_yaml([qos_profile(durability='transient_local')])
    assert text.splitlines()[:6] == ['- history: unknown', '  depth: 0',
                                     '  reliability: reliable', '  durability: transient_local',
                                     '  deadline:', '    sec: 9223372036']
    assert text.endswith('  avoid_ros_namespace_conventions: false')
    assert bw.qos_profiles_yaml([]) == '[]'
    doc = {'a': '', 'b': None, 'c': [], 'd': '42', 'e': [{'f': {'g': 'x: y'}}], 'h': 'jazzy'}
    assert yaml.safe_load(bw.to_yaml(doc)) == {**doc, 'b': None}
    assert 'custom_data: ~' in bw.to_yaml({'custom_data': None})


def test_a_bag_abandoned_without_summary_holds_its_written_chunks(tmp_path):
    run = fake_run()
    w = write_bag(tmp_path / 'killed.mcap', run, chunk_size=2048, finish=False)
    bag = open_bag(tmp_path / 'killed.mcap')
    assert not bag.complete
    assert bag.message_count == len(run) - w.pending  # only the open chunk is lost
    assert w.pending * 31 <= 2048 + 400


def test_writer_refuses_what_it_cannot_write(tmp_path):
    p = tmp_path / 'a.mcap'
    BagWriter(p).close()
    with pytest.raises(BagError, match='exists already'):
        BagWriter(p)
    with pytest.raises(BagError, match="compression 'gzip'"):
        BagWriter(tmp_path / 'b.mcap', compression='gzip')
    w = BagWriter(tmp_path / 'c.mcap')
    with pytest.raises(BagError, match='fully qualified'):
        w.add_topic('relative', 'std_msgs/msg/String')
    with pytest.raises(BagError, match='was not added'):
        w.write('/nope', b'', T0)
    w.close()


def test_reader_and_writer_do_not_import_rclpy(tmp_path):
    code = ('import sys; from prospective_repair.bag.reader import open_bag; '
            'from prospective_repair.bag.writer import BagWriter; '
            f'b = open_bag({str(SAMPLE_BAG)!r}); list(b.decoded(["episode_stats"])); '
            "sys.exit(1 if 'rclpy' in sys.modules else 0)")
    assert subprocess.run([sys.executable, '-c', code], timeout=60).returncode == 0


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
    # One action per step, and under load an answer again to an observation the simulator
    # re-sent (the same seq, episode and step: README, topics the recorder records).
    key = [ACTION_FIELDS.index(f) for f in ('seq', 'episode', 'step')]
    answered = {tuple(msg.data[i] for i in key)
                for _, msg in open_bag(bag).decoded(['/action'])}
    assert len(answered) == teacher['agent_steps'] <= counts['/action']
