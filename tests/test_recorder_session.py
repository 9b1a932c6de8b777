"""RecorderSession without ROS: the parameters checked, taken messages handed over in the order
received (the last millisecond held back), channels registered once, back-pressure, the ready
line, what the middleware reports, stopping, and the writer thread."""

from __future__ import annotations

from pathlib import Path

import pytest

from prospective_repair.bag.reader import open_bag
from prospective_repair.bag.writer import BagWriter
from prospective_repair.core.config import ConfigError
from prospective_repair.nodes.recorder_params import PARAMS
from prospective_repair.nodes.recorder_session import RecorderSession, WriterThread

from ros_support import Log


DEFAULTS = {p.name: p.default for p in PARAMS}


def make(tmp_path: Path, **prm) -> RecorderSession:
    log = Log()
    s = RecorderSession({**DEFAULTS, 'output': str(tmp_path / 'b.mcap'), **prm}, log)
    s.test_log = log
    return s


def channel(topic: str) -> tuple:
    return ('topic', topic, 'std_msgs/msg/String', [])


@pytest.mark.parametrize('prm, says', [
    ({'compression': 'lz5'}, 'parameter compression'),
    ({'topics': 'observation,odom'}, "unknown topic 'odom'"),
    ({'topics': ' , '}, 'no topic to record'),
    ({'topics': 'map', 'ready_topics': 'action'}, "'action' is not a recorded topic"),
    ({'output': '', 'run_id': 'a/b'}, "run_id: 'a/b' is not a file name"),
])
def test_bad_parameters_are_refused_naming_them(tmp_path, prm, says):
    with pytest.raises(ConfigError, match=says):
        make(tmp_path, **prm)


def test_the_bag_is_named_after_the_run(tmp_path):
    s = make(tmp_path, output='', run_id='r7', bags_dir=str(tmp_path), part=2,
             topics='map, map,action')
    assert s.path == tmp_path / 'r7.mcap' and s.run_id == 'r7' and s.names == ['map', 'action']
    assert make(tmp_path).run_id == 'b'  # the output file's stem
    meta = s.metadata()
    assert (meta['run_id'], meta['part'], meta['finished']) == ('r7', '2', 'false')


def test_messages_go_over_in_the_order_received_the_last_millisecond_held(tmp_path):
    s = make(tmp_path)
    s.subscribed(['/a', '/b'])
    s.held += [(30, 0, '/b', b'3', 30), (10, 1, '/a', b'1', 9), (20, 2, '/b', b'22', 20)]
    items, nbytes = s.hand_over(False, 20, channel)
    assert items == [channel('/a'), (10, '/a', b'1', 9), channel('/b'), (20, '/b', b'22', 20)]
    assert nbytes == 3 and s.taken == 2 and [h[0] for h in s.held] == [30]
    s.held.append((25, 1, '/a', b'x', 25))
    items, _ = s.hand_over(True, 0, channel)  # the last take: everything, in order
    assert items == [(25, '/a', b'x', 25), (30, '/b', b'3', 30)] and not s.held
    assert s.hand_over(True, 0, channel) == ([], 0)
    # a channel appears once, at its first message or its first publisher
    s.subscribed(['/a', '/b', '/c'])
    assert s.new_channels(lambda t: t != '/b', channel) == [channel('/a'), channel('/c')]
    assert s.new_channels(lambda t: True, channel) == [channel('/b')]
    assert s.new_channels(lambda t: True, channel) == []


def test_nothing_is_taken_while_the_disk_is_behind(tmp_path):
    s = make(tmp_path, max_queue_mb=1.0)
    assert not s.behind(2 ** 20, 100.0)
    assert s.behind(2 ** 20 + 1, 100.0) and s.behind(2 ** 20 + 1, 101.0)
    assert len(s.test_log.lines) == 1  # one warning per 5 s
    assert s.behind(2 ** 21, 106.0) and len(s.test_log.lines) == 2


def test_the_ready_line_comes_once_every_ready_topic_has_a_publisher(tmp_path):
    s = make(tmp_path, topics='map,observation,action', ready_topics='observation,action')
    s.subscribed(['/map', '/observation', '/action'])
    assert s.waiting_for == ['/observation', '/action']
    s.check_ready(lambda t: t == '/observation')
    assert s.waiting_for and not s.test_log.lines
    s.check_ready(lambda t: True)
    s.check_ready(lambda t: True)
    assert s.waiting_for == [] and s.test_log.lines == [
        ('info', 'ready: publishers matched on /observation, /action')]


def test_what_the_middleware_reports_goes_into_the_final_metadata(tmp_path):
    s = make(tmp_path)
    s.subscribed(['/a', '/b'])
    s.on_event('/a', 'lost', 3)
    s.on_event('/a', 'lost', 2)
    s.on_event('/b', 'incompatible_qos', 1, 'DURABILITY')
    meta = s.metadata(final=True)
    assert (meta['finished'], meta['lost'], meta['incompatible_qos']) == ('true', '/a=5',
                                                                          '/b=1')
    assert [k for k, _ in s.test_log.lines] == ['warning'] * 3
    assert 'DURABILITY' in s.test_log.lines[-1][1]


def test_a_stop_drains_until_the_topics_are_quiet(tmp_path):
    s = make(tmp_path, drain_time=0.3)
    assert not s.drained(1e9)  # no request yet
    assert s.request_stop('SIGTERM') is False
    t = s.stop_requested
    s.t_msg = t + 0.2  # a message came after the request
    assert not s.drained(t + 0.4) and s.drained(t + 0.6)
    s.t_msg = t + 10  # messages keep coming: at most 1 s (2 x drain_time is less)
    assert not s.drained(t + 0.9) and s.drained(t + 1.0)
    assert s.request_stop('SIGINT') is True  # a second request: at once
    assert make(tmp_path).request_stop('a write error', at_once=True) is True


def test_the_writer_thread_writes_in_order_and_says_why_it_stopped(tmp_path):
    path = tmp_path / 'w.mcap'
    writer = BagWriter(path)
    out = WriterThread(writer, 0.0)
    out.put([channel('/a'), (10, '/a', b'\x00\x01\x00\x00\x02\x00\x00\x00x\x00', 10)], 10)
    out.stop()
    assert out.failed is None and out.queued_bytes == 0 and out.max_queued_bytes == 10
    s = make(tmp_path)
    s.subscribed(['/a', '/b'])
    assert s.counts(writer) == {'/a': 1, '/b': 0}
    writer.close()
    assert 'wrote ' in s.summary(writer, out.max_queued_bytes)
    assert [m.topic for m in open_bag(path).messages()] == ['/a']

    class Broken:
        def add_topic(self, *args):
            raise OSError('disk full')

    out = WriterThread(Broken(), 1.0)
    out.put([channel('/a')], 0)
    out.thread.join(5.0)
    assert out.failed == 'disk full'
