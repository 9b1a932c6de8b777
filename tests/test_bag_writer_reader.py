"""Bags without a ROS runtime (``bag/writer.py``, ``bag/reader.py``): every project message type
written and read back; the rosbag2 MCAP layout checked with the plain ``mcap`` reader (profile,
encodings, full schema text, QoS metadata, log and publish times, the ``rosbag2`` record, the
summary); a bag cut anywhere read up to its last complete chunk; each bad bag refused with one
clear line. The helpers here (a fake run, the layout check) are used by the other bag tests."""

from __future__ import annotations

from array import array
import json
from pathlib import Path
import subprocess
import sys

from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import OccupancyGrid
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64MultiArray, Int32MultiArray, String
from visualization_msgs.msg import Marker, MarkerArray
import yaml

from prospective_repair.bag import BagError, PROJECT_TOPICS
from prospective_repair.bag import writer as bw
from prospective_repair.bag.reader import open_bag
from prospective_repair.bag.writer import BagWriter, message_definition, qos_profile
from prospective_repair.nodes import messages, qos

from conftest import REPO_ROOT

SAMPLE_BAG = REPO_ROOT / 'bags' / 'sample_small.mcap'
T0 = 1_700_000_000_000_000_000
CLASSES = {'std_msgs/msg/Float64MultiArray': Float64MultiArray,
           'std_msgs/msg/Int32MultiArray': Int32MultiArray, 'std_msgs/msg/String': String,
           'nav_msgs/msg/OccupancyGrid': OccupancyGrid,
           'visualization_msgs/msg/MarkerArray': MarkerArray}
QOS_OF = {'map': qos.LATCHED_QOS, 'world_markers': qos.LATCHED_QOS,
          'policy_markers': qos.LATCHED_QOS, 'command': qos.LATCHED_QOS,
          'curriculum_status': qos.LATCHED_QOS, 'learner_events': qos.EVENTS_QOS,
          'episode_stats': qos.REPORT_QOS, 'observation': qos.LOCKSTEP_QOS,
          'action': qos.LOCKSTEP_QOS}


# -- a fake run: the messages the nodes send, in lock-step order -------------------------------
def fake_run(episodes: int = 12, steps: int = 20, stages: tuple[int, ...] = (4, 4, 4)):
    """``(topic, message, CDR bytes)`` as the stack publishes them: the map, then per episode
    a command, the observations and actions, the statistics and the learner's report, markers
    now and then and the teacher's status at each stage change. Rewards dip at stage starts.
    (The bytes are serialized once: rclpy leaves CDR padding bytes uninitialised.)"""
    obs_fields = messages.observation_fields(3)
    out = []
    grid = OccupancyGrid()
    grid.header.frame_id = 'map'
    grid.info.width, grid.info.height, grid.info.resolution = 4, 3, 1.0
    grid.data = [100, 0, 0, 100, 0, 0, 0, 0, 100, 0, 100, 0]
    out.append(('map', grid))
    starts = [sum(stages[:i]) for i in range(len(stages))]
    names = ['all_open', 'close_door_1', 'random']
    seq = 0
    for e in range(episodes):
        stage = max(i for i, s in enumerate(starts) if s <= e) if e < sum(stages) else 0
        if e in starts:
            out.append(('curriculum_status', String(data=json.dumps(
                {'stage': stage, 'stage_name': names[stage], 'stage_start': e, 'episode': e,
                 'budget': episodes, 'finished_curriculum': False, 'done': False}))))
        out.append(('command', Int32MultiArray(
            layout=messages.labelled_layout(messages.command_fields(1 if stage else 0)),
            data=array('i', [e, stage, 1] + ([1] if stage else [])))))
        n = steps + (15 if e in starts[1:] else 0)
        for k in range(n + 1):
            out.append(('observation', Float64MultiArray(
                layout=messages.labelled_layout(obs_fields),
                data=array('d', [seq, e, k, stage, 4, 3, k % 4, 1, -0.01 if k else 0.0,
                                 int(k == 0), int(k == n), int(k == n), 0, -1, 0, 1, 0]))))
            seq += 1
            if k < n:
                out.append(('action', Int32MultiArray(
                    layout=messages.labelled_layout(messages.ACTION_FIELDS),
                    data=array('i', [seq - 1, e, k, k % 4, -1, -1, -1]))))
        reward = 1.0 - 0.01 * n - (4.0 if e in starts[1:] else 0.0)
        out.append(('episode_stats', String(data=json.dumps(
            {'episode': e, 'stage': stage, 'steps': n, 'reward': reward, 'success': True,
             'stage_name': names[stage]}))))
        events = [{'event': 'contingency_added', 'episode': e, 'contingency': 0,
                   'trigger': [1, 1, 0], 'measured_steps': 3.0, 'stage': stage}] \
            if e == starts[1] + 2 else []
        out.append(('learner_events', String(data=json.dumps(
            {'episode': e, 'stage': stage, 'mode': 'execute', 'events': events}))))
        if e % 3 == 0:
            m = Marker(ns='robot', id=0, type=Marker.SPHERE, text=f'episode {e}')
            m.header.frame_id = 'map'
            m.pose.position.x = float(e)
            m.pose.orientation.w = 1.0
            out.append(('world_markers', MarkerArray(markers=[m])))
    return [(topic, msg, serialize_message(msg)) for topic, msg in out]


def write_bag(path: Path, run, chunk_size: int = 4096, finish: bool = True,
              compression: str = 'zstd') -> BagWriter:
    """The fake run written as the recorder would, 1 ms apart."""
    w = BagWriter(path, chunk_size=chunk_size, compression=compression)
    for i, (topic, _, data) in enumerate(run):
        name = '/' + topic
        if name not in w.topics:
            q = QOS_OF[topic]
            w.add_topic(name, PROJECT_TOPICS[topic], [qos_profile(
                durability=q.durability.name.lower())])
        w.write(name, data, T0 + i * 1_000_000, T0 + i * 1_000_000 - 500)
    if finish:
        w.close()
    else:
        w.abandon()
    return w


# -- the rosbag2 layout, checked with the plain mcap reader ------------------------------------
def check_rosbag2_layout(path: Path) -> dict:
    """Assert the rosbag2 MCAP layout of a finished bag; returns {topic: count}."""
    with open(path, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == 'ros2'
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.chunk_indexes and all(c.message_index_offsets
                                             for c in summary.chunk_indexes)
        counts = {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas[ch.schema_id]
            assert ch.topic.startswith('/') and ch.message_encoding == 'cdr'
            assert schema.encoding == 'ros2msg' and schema.name.count('/') == 2
            assert schema.data.decode() == message_definition(schema.name)
            qos = yaml.safe_load(ch.metadata['offered_qos_profiles'])
            assert isinstance(qos, list)
            for q in qos:
                assert list(q) == list(bw.QOS_KEYS)
                assert q['reliability'] in ('reliable', 'best_effort')
                assert q['durability'] in ('volatile', 'transient_local')
                assert q['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
            assert ch.metadata['topic_type_hash'].startswith('RIHS01_')
            counts[ch.topic] = summary.statistics.channel_message_counts.get(cid, 0)
        records = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        assert len(records) == 2  # at the start and, with the counts, at the end
        doc = yaml.safe_load(records[-1].metadata['serialized_metadata'])
        assert doc['version'] == 9 and doc['storage_identifier'] == 'mcap'
        assert doc['ros_distro'] == 'jazzy' and records[-1].metadata['ROS_DISTRO'] == 'jazzy'
        assert doc['message_count'] == summary.statistics.message_count
        assert doc['relative_file_paths'] == [path.name]
        assert doc['files'][0]['message_count'] == summary.statistics.message_count
        assert {t['topic_metadata']['name']: t['message_count']
                for t in doc['topics_with_message_count']} == counts
        for t in doc['topics_with_message_count']:
            assert t['topic_metadata']['serialization_format'] == 'cdr'
            assert t['topic_metadata']['type_description_hash'].startswith('RIHS01_')
        last = 0
        for schema, channel, msg, decoded in reader.iter_decoded_messages(log_time_order=False):
            assert msg.log_time >= last and msg.publish_time > 0
            last = msg.log_time
            assert decoded is not None
    return counts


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


@pytest.mark.parametrize('cut', [0.3, 0.6, 0.9, 'summary'])
def test_a_cut_bag_reads_up_to_its_last_complete_chunk(tmp_path, cut):
    run = fake_run()
    whole = tmp_path / 'whole.mcap'
    w = write_bag(whole, run, chunk_size=2048)
    blob = whole.read_bytes()
    size = w.bytes_written - 40 if cut == 'summary' else int(len(blob) * cut)
    part = tmp_path / 'part.mcap'
    part.write_bytes(blob[:size])
    bag = open_bag(part)
    assert not bag.complete and len(bag.notes) == 1 and 'unfinished bag' in bag.notes[0]
    got = [(m.topic, m.data) for m in bag.messages()]
    expected = [('/' + t, d) for t, _, d in run]
    assert got == expected[:len(got)]  # a prefix: nothing reordered, nothing invented
    assert bag.message_count == len(got) and bag.chunks >= 1
    # Every chunk that ends before the cut is read whole, and nothing after it.
    with open(whole, 'rb') as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    done = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= size]
    last_time = max(c.message_end_time for c in done)
    assert len(got) == sum(1 for i in range(len(run)) if T0 + i * 1_000_000 <= last_time)
    if cut == 'summary':
        assert len(got) == len(run)


def test_a_bag_abandoned_without_summary_holds_its_written_chunks(tmp_path):
    run = fake_run()
    w = write_bag(tmp_path / 'killed.mcap', run, chunk_size=2048, finish=False)
    bag = open_bag(tmp_path / 'killed.mcap')
    assert not bag.complete
    assert bag.message_count == len(run) - w.pending  # only the open chunk is lost
    assert w.pending * 31 <= 2048 + 400


def bad_bag(tmp_path: Path, kind: str) -> Path:
    p = tmp_path / f'{kind}.mcap'
    if kind == 'missing':
        return p
    if kind == 'empty':
        p.write_bytes(b'')
    elif kind == 'text':
        p.write_text('this is not a bag\n')
    elif kind == 'magic_only':
        p.write_bytes(bytes((137, 77, 67, 65, 80, 48, 13, 10)))
    elif kind == 'cut_header':
        write_bag(tmp_path / 'ok.mcap', fake_run(2))
        p.write_bytes((tmp_path / 'ok.mcap').read_bytes()[:20])
    elif kind in ('profile', 'json_encoding', 'jsonschema', 'bad_type_name', 'bad_qos'):
        with open(p, 'wb') as fh:
            w = Writer(fh)
            w.start(profile='' if kind == 'profile' else 'ros2', library='test')
            sid = w.register_schema(
                name='not a type' if kind == 'bad_type_name' else 'std_msgs/msg/String',
                encoding='jsonschema' if kind == 'jsonschema' else 'ros2msg',
                data=b'string data')
            meta = {'offered_qos_profiles': '{not: [a list' if kind == 'bad_qos' else ''}
            cid = w.register_channel('/x', 'json' if kind == 'json_encoding' else 'cdr', sid,
                                     meta)
            w.add_message(cid, T0, serialize_message(String(data='a')), T0)
            w.finish()
    elif kind == 'folder':
        p.mkdir()
        (p / 'a.mcap').write_bytes(b'')
        (p / 'b.mcap').write_bytes(b'')
    return p


BAD = {'missing': 'no such file', 'empty': 'empty file', 'text': 'not an MCAP file',
       'magic_only': 'before the MCAP header', 'cut_header': 'truncated inside the MCAP header',
       'profile': "profile '', not 'ros2'", 'json_encoding': "encoded as 'json', not 'cdr'",
       'jsonschema': "'jsonschema' schema", 'bad_type_name': 'not pkg/msg/Type',
       'bad_qos': 'offered_qos_profiles is not a YAML list', 'folder': '2 .mcap files'}


@pytest.mark.parametrize('kind', sorted(BAD))
def test_bad_bags_are_refused_with_one_clear_line(tmp_path, kind):
    path = bad_bag(tmp_path, kind)
    with pytest.raises(BagError) as exc:
        open_bag(path)
    msg = str(exc.value)
    assert BAD[kind] in msg and str(path.name) in msg and '\n' not in msg


def test_a_message_that_does_not_decode_is_a_bag_error(tmp_path):
    p = tmp_path / 'garbage.mcap'
    w = BagWriter(p)
    w.add_topic('/episode_stats', 'std_msgs/msg/String')
    w.write('/episode_stats', b'\x00\x01\x00\x00', T0)  # a header and no string
    w.close()
    with pytest.raises(BagError, match='message 1 on /episode_stats does not decode as '
                                       'std_msgs/msg/String'):
        list(open_bag(p).decoded())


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


def test_sample_bag_is_a_small_complete_rosbag2_bag():
    assert SAMPLE_BAG.stat().st_size < 2 * 1024 * 1024
    counts = check_rosbag2_layout(SAMPLE_BAG)
    assert set(counts) == {'/' + t for t in PROJECT_TOPICS}
    assert counts['/episode_stats'] > 100 and counts['/observation'] > 1000
    bag = open_bag(SAMPLE_BAG)
    seqs = [int(obj.data[0]) for _, obj in bag.decoded(['observation'])]
    assert seqs == list(range(len(seqs)))  # every observation, none twice


def test_reader_and_writer_do_not_import_rclpy(tmp_path):
    code = ('import sys; from prospective_repair.bag.reader import open_bag; '
            'from prospective_repair.bag.writer import BagWriter; '
            f'b = open_bag({str(SAMPLE_BAG)!r}); list(b.decoded(["episode_stats"])); '
            "sys.exit(1 if 'rclpy' in sys.modules else 0)")
    assert subprocess.run([sys.executable, '-c', code], timeout=60).returncode == 0
