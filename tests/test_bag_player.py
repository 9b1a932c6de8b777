"""``bag_player`` with real rclpy: the sample bag replayed while a second recorder runs gives a
bag with the same messages in the same order; ``--rate`` scales the recorded timing and
``--topics`` chooses topics; each topic is published with its recorded QoS; SIGINT stops it;
a bag it cannot play gets one line and exit code 2. Its own ROS_DOMAIN_ID per test."""

from __future__ import annotations

import signal
import time

import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from prospective_repair.bag import player
from prospective_repair.bag.reader import open_bag, Topic
from prospective_repair.bag.writer import BagWriter, qos_profile
from prospective_repair.nodes.recorder import Recorder

from bag_support import SAMPLE_BAG, T0
from conftest import PYTHON
from recorder_support import reserved_domain, Ros, ros_env


PLAYER = [PYTHON, '-m', 'prospective_repair.bag.player']


# The player waits this long for the recorder to match (it plays as soon as it has): under
# load (the suite runs on every core) discovery can take longer than the player's default 2 s,
# and what it publishes before then is lost to the volatile subscriber.
WAIT = '30'


def record_while(ros: Ros, rec: Recorder, proc, timeout: float) -> None:
    """Spin the recorder until ``proc`` exits, then let it drain and finish its bag."""
    deadline = time.monotonic() + timeout
    while proc.poll() is None:
        assert time.monotonic() < deadline, 'the player did not finish'
        ros.executor.spin_once(timeout_sec=0.01)
    rec.request_stop('the player finished')
    ros.spin_until(rec.done.done, 10, 'the recorder to drain')
    rec.close()
    ros.executor.remove_node(rec)
    ros.nodes.remove(rec)
    rec.destroy_node()


def new_recorder(ros: Ros, out, **params) -> Recorder:
    overrides = [Parameter('output', value=str(out)), Parameter('log_period', value=0.0)]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(Recorder(context=ros.context, parameter_overrides=overrides))


# Several processes on 2 shared cores: a run starved by other load may time out; retry once.
@pytest.mark.flaky(reruns=1)
def test_replay_rerecorded_equals_the_original(tmp_path, procs):  # noqa: F811
    out = tmp_path / 'replay.mcap'
    with reserved_domain(10) as domain:
        ros = Ros(domain)
        try:
            rec = new_recorder(ros, out)
            p = procs.start([*PLAYER, str(SAMPLE_BAG), '--fast', '--wait', WAIT],
                            tmp_path / 'player.log', ros_env(domain))
            record_while(ros, rec, p, 120)
        finally:
            ros.close()
    assert p.returncode == 0, (tmp_path / 'player.log').read_text()[-2000:]
    original = [(m.topic, m.data) for m in open_bag(SAMPLE_BAG).messages()]
    again = open_bag(out)
    assert again.complete
    assert [(m.topic, m.data) for m in again.messages()] == original
    # Published with the recorded QoS: the latched topics are transient local again.
    for name, t in open_bag(SAMPLE_BAG).topics.items():
        assert again.topics[name].offered_qos[0]['durability'] == t.offered_qos[0]['durability']
        assert again.topics[name].offered_qos[0]['reliability'] == 'reliable'
    log = (tmp_path / 'player.log').read_text()
    assert f'published {len(original)} messages' in log


def timed_bag(path) -> None:
    """21 episode_stats 50 ms apart (1 s) and 3 curriculum_status."""
    w = BagWriter(path)
    w.add_topic('/episode_stats', 'std_msgs/msg/String', [qos_profile()])
    w.add_topic('/curriculum_status', 'std_msgs/msg/String',
                [qos_profile(durability='transient_local')])
    for i in range(21):
        w.write('/episode_stats', serialize_message(String(data=f'{{"episode": {i}}}')),
                T0 + i * 50_000_000)
        if i % 10 == 0:
            w.write('/curriculum_status', serialize_message(String(data='{}')),
                    T0 + i * 50_000_000 + 1)
    w.close()


def test_rate_scales_the_recorded_timing_and_topics_choose(tmp_path, procs):  # noqa: F811
    bag = tmp_path / 'timed.mcap'
    timed_bag(bag)
    out = tmp_path / 'again.mcap'
    with reserved_domain(11) as domain:
        ros = Ros(domain)
        try:
            rec = new_recorder(ros, out, topics='episode_stats,curriculum_status')
            p = procs.start([*PLAYER, str(bag), '--rate', '2', '--topics', 'episode_stats',
                             '--wait', WAIT], tmp_path / 'player.log', ros_env(domain))
            record_while(ros, rec, p, 60)
            assert p.returncode == 0, (tmp_path / 'player.log').read_text()
            # SIGINT while it waits for the next message: a clean stop.
            slow = procs.start([*PLAYER, str(bag), '--rate', '0.02'], tmp_path / 'slow.log',
                               ros_env(domain))
            # (Started, under load, it may take longer than the wait below to come up: a
            # SIGINT while Python is still importing is not the stop this checks.)
            t_end = time.monotonic() + 60
            while ('playing ' not in (tmp_path / 'slow.log').read_text()
                   and slow.poll() is None and time.monotonic() < t_end):
                ros.spin_for(0.1)
            ros.spin_for(2.5)
            assert procs.stop(slow, signal.SIGINT, timeout=10) == 0, \
                (tmp_path / 'slow.log').read_text()
        finally:
            ros.close()
    again = open_bag(out)
    assert set(again.topics) == {'/episode_stats'}
    times = [m.log_time for m in again.messages(['episode_stats'])]
    assert len(times) == 21
    span = (times[-1] - times[0]) / 1e9
    assert 0.4 < span < 0.8, span  # 1 s recorded, played at rate 2
    assert 'Traceback' not in (tmp_path / 'slow.log').read_text()


def test_recorded_qos_is_used():
    def topic(*profiles) -> Topic:
        return Topic('/x', 'std_msgs/msg/String', 1, list(profiles), '', '')

    q = player.recorded_qos(topic(qos_profile(durability='transient_local')), 50)
    assert q.durability == DurabilityPolicy.TRANSIENT_LOCAL and q.depth == 50
    assert q.reliability == ReliabilityPolicy.RELIABLE
    q = player.recorded_qos(topic(qos_profile(reliability='best_effort')), 10)
    assert q.reliability == ReliabilityPolicy.BEST_EFFORT
    mixed = topic(qos_profile(durability='transient_local'), qos_profile(durability='volatile'))
    assert player.recorded_qos(mixed, 10).durability == DurabilityPolicy.VOLATILE
    assert player.recorded_qos(topic(), 10).durability == DurabilityPolicy.VOLATILE


def test_bags_it_cannot_play_get_one_line(tmp_path, capsys):
    text = tmp_path / 'notes.mcap'
    text.write_text('not a bag')
    foreign = tmp_path / 'foreign.mcap'
    with BagWriter(foreign) as w:
        w.add_topic('/odd', 'foo_msgs/msg/Bar', definition='int32 x')
        w.write('/odd', b'\x00\x01\x00\x00\x01\x00\x00\x00', T0)
    cases = [([str(text)], 'not an MCAP file'),
             ([str(tmp_path / 'missing.mcap')], 'no such file'),
             ([str(SAMPLE_BAG), '--topics', 'nope'], "no topic 'nope' in the bag"),
             ([str(foreign)], 'type foo_msgs/msg/Bar is not installed'),
             ([str(SAMPLE_BAG), '--rate', '0'], '--rate must be > 0')]
    for args, message in cases:
        assert player.main(args) == 2
        err = capsys.readouterr().err
        assert message in err and err.count('\n') == 1 and err.startswith('bag_player: ')
