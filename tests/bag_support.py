"""Helpers of the bag tests (plain functions, no ROS runtime): a fake run of the messages the
nodes send, a bag written from it, the rosbag2 MCAP layout checked with the plain ``mcap``
reader, and bad bags of each kind."""

from __future__ import annotations

from array import array
import json
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import OccupancyGrid
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, Int32MultiArray, String
from visualization_msgs.msg import Marker, MarkerArray
import yaml

from prospective_repair.bag import PROJECT_TOPICS
from prospective_repair.bag import writer as bw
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
