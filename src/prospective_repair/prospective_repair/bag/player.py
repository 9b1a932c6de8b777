"""``bag_player``: republish a recorded bag onto its topics, to watch a run again in Foxglove or
RViz, or to feed it to a second recorder.

    bag_player bags/sample_small.mcap                  # recorded timing
    bag_player BAG --rate 4                           # four times as fast
    bag_player BAG --fast                             # as fast as possible
    bag_player BAG --topics map world_markers policy_markers

The messages go out as they were recorded (serialized CDR, in the bag's order), each topic
with the QoS its publishers offered (``offered_qos_profiles``: reliability and durability;
depth ``--queue-depth``, as discovery does not record it). Before the first message the player
waits up to ``--wait`` seconds until every topic has a subscriber, and at the end until every
reliable message is acknowledged. An unfinished bag plays up to its last complete chunk. A bag
it cannot play (``bag.reader``'s checks, an unknown topic, a type not installed) gets one line
and exit code 2. SIGINT or SIGTERM stops it cleanly.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from . import BagError
from .reader import Bag, open_bag, Topic

PROG = 'bag_player'
NODE_NAME = 'bag_player'
DEFAULT_MAX_RATE = 8000.0
SETTLE_S = 0.3  # after the subscribers showed up, before the first message
_RELIABILITY = {'reliable': ReliabilityPolicy.RELIABLE,
                'best_effort': ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {'transient_local': DurabilityPolicy.TRANSIENT_LOCAL,
               'volatile': DurabilityPolicy.VOLATILE}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description='Republish a recorded bag (MCAP) onto '
                                'its topics. ROS arguments go after --ros-args.')
    p.add_argument('bag', metavar='BAG', help='the bag (.mcap) to play')
    p.add_argument('--rate', type=float, default=1.0,
                   help='speed factor on the recorded timing (default 1)')
    p.add_argument('--fast', action='store_true', help='publish as fast as possible')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', default=None,
                   help='play only these topics (default: all)')
    p.add_argument('--wait', type=float, default=2.0, metavar='SEC',
                   help='seconds to wait for subscribers before playing (default 2)')
    p.add_argument('--max-rate', type=float, default=DEFAULT_MAX_RATE, metavar='N',
                   help='at most N messages a second, whatever --rate or --fast say; a '
                        'reliable subscriber in another process loses or reorders messages in '
                        f'longer bursts (default {DEFAULT_MAX_RATE:g}; 0 = no limit)')
    p.add_argument('--queue-depth', type=int, default=1000, metavar='N',
                   help='history depth of each publisher (default 1000)')
    return p


def msg_class(type_name: str) -> type:
    """The installed Python class of ``pkg/msg/Type``; BagError when it is not installed."""
    package, kind, name = type_name.split('/')
    try:
        return getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ImportError, AttributeError):
        raise BagError(f'type {type_name} is not installed here, so its topic cannot be '
                       'played (leave it out with --topics)') from None


def recorded_qos(topic: Topic, depth: int) -> QoSProfile:
    """What the recorded publishers offered: rosbag2's rule, the first profile when they all
    agree on reliability and durability, else reliable and volatile."""
    profiles = topic.offered_qos
    rel = {p.get('reliability') for p in profiles}
    dur = {p.get('durability') for p in profiles}
    reliability = _RELIABILITY.get(rel.pop(), ReliabilityPolicy.RELIABLE) if len(rel) == 1 \
        else ReliabilityPolicy.RELIABLE
    durability = _DURABILITY.get(dur.pop(), DurabilityPolicy.VOLATILE) if len(dur) == 1 \
        else DurabilityPolicy.VOLATILE
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability,
                      durability=durability)


def select_topics(bag: Bag, names: list[str] | None) -> list[Topic]:
    if names is None:
        return list(bag.topics.values())
    out = []
    for n in names:
        t = bag.topic(n)
        if t is None:
            raise BagError(f'{bag.path}: no topic {n!r} in the bag (it has: '
                           f'{", ".join(bag.topics) or "none"})')
        out.append(t)
    return out


class BagPlayer(Node):
    """Publishers for the chosen topics of a bag, and the playing loop."""

    def __init__(self, bag: Bag, topics: list[Topic], depth: int, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.bag = bag
        self.pubs = {}
        for t in topics:
            # A fully qualified name plays onto the same topic whatever the namespace.
            self.pubs[t.name] = self.create_publisher(msg_class(t.type_name), t.name,
                                                      recorded_qos(t, depth))
        self.counts = dict.fromkeys(self.pubs, 0)

    def wait_for_subscribers(self, timeout: float) -> None:
        t0 = time.monotonic()
        while self.context.ok() and time.monotonic() - t0 < timeout:
            if all(p.get_subscription_count() > 0 for p in self.pubs.values()):
                break
            time.sleep(0.02)
        missing = [n for n, p in self.pubs.items() if p.get_subscription_count() == 0]
        if missing:
            self.get_logger().info(f'no subscriber yet on {", ".join(missing)}; playing anyway')
        # A publisher sees a subscriber before the subscriber has matched it; what goes out
        # in between is lost to a volatile subscriber.
        time.sleep(SETTLE_S)

    def play(self, rate: float, fast: bool, max_rate: float = 0.0) -> int:
        """Publish the messages with their recorded timing scaled by ``rate`` (or at once with
        ``fast``), never more than ``max_rate`` a second (0: no limit); returns how many were
        published."""
        t_wall = t_log0 = None
        gap = 1.0 / max_rate if max_rate > 0 else 0.0
        t_next = 0.0  # the earliest time the next message may go out (max_rate)
        n = 0
        for m in self.bag.messages(list(self.pubs)):
            if not self.context.ok():
                break
            target = t_next
            if not fast:
                if t_wall is None:
                    t_wall, t_log0 = time.monotonic(), m.log_time
                target = max(target, t_wall + (m.log_time - t_log0) / 1e9 / rate)
            if not self._wait_until(target):
                break
            self.pubs[m.topic].publish(m.data)
            self.counts[m.topic] += 1
            n += 1
            if gap:
                t_next = max(target, time.monotonic() - 10 * gap) + gap
        return n

    def _wait_until(self, target: float) -> bool:
        """Sleep (or, for the last half millisecond, spin) until ``target``; False when the
        context was shut down meanwhile."""
        while self.context.ok():
            delay = target - time.monotonic()
            if delay <= 0:
                return True
            if delay > 5e-4:
                time.sleep(min(delay - 2e-4, 0.1))
        return False

    def wait_acked(self, timeout: float = 5.0) -> bool:
        """Wait, ``timeout`` seconds in all, until the subscribers acknowledged every
        reliable message; False if some did not."""
        deadline = time.monotonic() + timeout
        ok = True
        for p in self.pubs.values():
            if p.qos_profile.reliability == ReliabilityPolicy.RELIABLE and self.context.ok():
                left = max(0.01, deadline - time.monotonic())
                ok = p.wait_for_all_acked(Duration(seconds=left)) and ok
        return ok


def main(args: list[str] | None = None) -> int:
    argv = sys.argv if args is None else [PROG, *args]
    opts = build_parser().parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    if opts.rate <= 0 or opts.queue_depth < 1 or opts.wait < 0 or opts.max_rate < 0:
        print(f'{PROG}: --rate must be > 0, --queue-depth >= 1, --wait and --max-rate >= 0',
              file=sys.stderr)
        return 2
    try:
        bag = open_bag(opts.bag)
        topics = select_topics(bag, opts.topics)
        for t in topics:
            msg_class(t.type_name)
    except BagError as exc:
        print(f'{PROG}: {exc}', file=sys.stderr)
        return 2
    for note in bag.notes:
        print(f'{PROG}: note: {note}', file=sys.stderr)
    rclpy.init(args=argv)
    node = None
    try:
        node = BagPlayer(bag, topics, opts.queue_depth)
        total = sum(t.count for t in topics)
        node.get_logger().info(
            f'playing {total} messages on {len(topics)} topics from {bag.path} '
            + ('as fast as possible' if opts.fast else f'at rate {opts.rate:g}'))
        if opts.wait > 0:
            node.wait_for_subscribers(opts.wait)
        t0 = time.monotonic()
        n = node.play(opts.rate, opts.fast, opts.max_rate)
        acked = node.wait_acked()
        node.get_logger().info(
            f'published {n} messages in {time.monotonic() - t0:.2f} s'
            + ('' if acked else ' (not all acknowledged)') + '; per topic: '
            + ', '.join(f'{k} {v}' for k, v in node.counts.items()))
    except BagError as exc:
        print(f'{PROG}: {exc}', file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
