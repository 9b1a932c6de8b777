"""``recorder``: the project's topics recorded to a bag (MCAP, rosbag2 layout; ``bag.writer``).

It subscribes to each topic with its serialized bytes and writes them as they are, with the
middleware's receive time as log time and the publisher's source time as publish time (what
rosbag2 records). Each subscription is reliable, KEEP_ALL (``queue_depth`` 0; a reader that
keeps all never drops a message it has not handed over) and of the durability of the nodes'
publishers, so the latched map, markers, commands and learner events published before it
joined are recorded too.

The subscriptions live in a second node, ``<name>_tap``, that no executor spins: a timer of the
recorder takes what they hold every ``poll_period`` seconds (``take_message``, as rclpy's own
executors do) and writes it in the order it was received. One callback per message through the
EventsExecutor costs about three times the CPU here (SPEC section 6: 2 cores), and that CPU is
taken from the simulator and the learner.

The bag goes to ``output``, or ``<bags_dir>/<run_id>.mcap``. A chunk is written to the file
when it holds ``chunk_size`` bytes of messages or is ``flush_period`` seconds old, so a SIGKILL
loses at most the open chunk. On SIGINT or SIGTERM the recorder keeps taking what is still in
flight until its topics are quiet for ``drain_time`` seconds (at most 1 s, or 2 x drain_time),
then writes the summary section and logs the count of every topic; a second signal stops it
at once (the bag is still finished).

What is decided (the order, channels, back-pressure, ready, stopping, the metadata) is
``recorder_session.RecorderSession``; parameters: ``recorder_params``.
"""

from __future__ import annotations

import importlib
import signal
import time
from typing import Any, TYPE_CHECKING

import rclpy
from rclpy.event_handler import (QoSSubscriptionEventType, SubscriptionEventCallbacks,
                                 UnsupportedEventTypeError)
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from .cpus import pin_threads
from .params import declare_params, handle_cli
from .qos import recorder_qos
from .recorder_params import all_params, DESCRIPTION, NODE_NAME, PARAMS
from .recorder_session import qos_dict, RecorderSession, WriterThread
from .runtime import make_executor, spin_until
from ..bag import BagError, PROJECT_TOPICS, RECORDING_METADATA
from ..bag.writer import BagWriter
from ..core.config import ConfigError

if TYPE_CHECKING:
    from types import FrameType

def _msg_class(type_name: str):
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


class Recorder(Node):
    """The recorder node: the tap's subscriptions, the bag and a timer around a
    ``RecorderSession``. ``done`` completes after ``request_stop`` once the topics are quiet;
    ``close`` finishes the bag."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.done = Future()
        prm = self.prm = declare_params(self, PARAMS)
        self.cpus = pin_threads(prm['cpus'])
        self.log_period = prm['log_period']
        self.add_post_set_parameters_callback(self._apply_params)
        s = self.session = RecorderSession(prm, self.get_logger())
        self.path, self.run_id = s.path, s.run_id
        self.writer = BagWriter(self.path, chunk_size=prm['chunk_size'],
                                compression=prm['compression'], overwrite=prm['overwrite'])
        self.writer.add_metadata(RECORDING_METADATA, s.metadata())
        tap_name = f'{self.get_name()}_tap'
        self.tap = Node(tap_name, context=self.context, namespace=self.get_namespace(),
                        cli_args=['-r', f'__node:={tap_name}'], start_parameter_services=False,
                        enable_rosout=False)
        self.types: dict[str, str] = {}  # fully qualified topic -> type
        self.subs = []
        depth = prm['queue_depth']
        for rel in s.names:
            type_name = PROJECT_TOPICS[rel]
            sub = self.tap.create_subscription(
                _msg_class(type_name), rel, _never_called, recorder_qos(rel, depth), raw=True,
                event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
            self.subs.append(sub)
            self.types[sub.topic_name] = type_name
        self.topic_names = [sub.topic_name for sub in self.subs]
        s.subscribed(self.topic_names)
        self.by_topic = dict(zip(self.topic_names, self.subs))
        # What the middleware reports per subscription, polled by the timer (the tap node is
        # not spun, so rclpy's event callbacks would never run).
        self.events = []  # (topic, kind, EventHandle)
        for sub in self.subs:
            for kind, etype in (('lost', QoSSubscriptionEventType.RCL_SUBSCRIPTION_MESSAGE_LOST),
                                ('incompatible_qos', QoSSubscriptionEventType
                                 .RCL_SUBSCRIPTION_REQUESTED_INCOMPATIBLE_QOS)):
                try:
                    with sub.handle:
                        self.events.append((sub.topic_name, kind,
                                            _rclpy.EventHandle(sub.handle, etype)))
                except UnsupportedEventTypeError:
                    self.get_logger().warning(f'this middleware does not report {kind} events '
                                              f'on {sub.topic_name}')
        self.out = WriterThread(self.writer, prm['flush_period'])
        self.failed: str | None = None
        self.t_log, self.log_count = time.monotonic(), 0
        self.t_graph = 0.0
        self.timer = self.create_timer(prm['poll_period'], self._tick)
        self.get_logger().info(
            f'recording {len(self.subs)} topics ({", ".join(self.topic_names)}) to {self.path} '
            f'(run {self.run_id}, part {prm["part"]}); chunks of {prm["chunk_size"]} bytes, '
            f'{prm["compression"]}, written at least every {prm["flush_period"]} s')

    def _apply_params(self, changed: list[Parameter]) -> None:
        for p in changed:
            if p.name == 'log_period':
                self.log_period = float(p.value)

    # -- messages ---------------------------------------------------------------------------------
    def _take(self, final: bool = False) -> None:
        """Take what every subscription holds and hand it to the writer in the order it was
        received (``RecorderSession.hand_over``)."""
        if not final and self.session.behind(self.out.queued_bytes, time.monotonic()):
            return
        cut = time.time_ns() - 1_000_000
        batch = self.session.held
        for topic, sub in zip(self.topic_names, self.subs):
            with sub.handle:
                while True:
                    taken = sub.handle.take_message(sub.msg_type, True)
                    if taken is None:
                        break
                    data, info = taken
                    received = info.get('received_timestamp') or time.time_ns()
                    batch.append((received, len(batch), topic, data,
                                  info.get('source_timestamp') or received))
        items, nbytes = self.session.hand_over(final, cut, self._topic_item)
        if items:
            self.out.put(items, nbytes)

    def _topic_item(self, topic: str) -> tuple:
        offered = [qos_dict(i.qos_profile) for i in self.get_publishers_info_by_topic(topic)]
        return ('topic', topic, self.types[topic], offered)

    def _poll_events(self) -> None:
        """Log what the middleware reports lost or incompatible since the last poll."""
        for topic, kind, ev in self.events:
            with ev:
                st = ev.take_event()
            change = 0 if st is None else st.total_count_change
            if change:
                self.session.on_event(topic, kind, change,
                                      None if kind == 'lost' else st.last_policy_kind)

    # -- housekeeping -----------------------------------------------------------------------------
    def _tick(self) -> None:
        now = time.monotonic()
        s = self.session
        if self.failed is None and self.out.failed is not None:
            self.failed = self.out.failed
            self.get_logger().error(f'cannot write {self.path}: {self.failed}; stopping')
            self.request_stop('a write error', at_once=True)
        if self.failed is None and not self.writer.closed:
            self._take()
            if now - self.t_graph >= 0.2:  # a topic appears when a publisher does
                self.t_graph = now
                new = s.new_channels(self.count_publishers, self._topic_item)
                if new:
                    self.out.put(new, 0)
                s.check_ready(lambda t: self.by_topic[t].get_publisher_count())
                self._poll_events()
        if s.drained(now) and not self.done.done():
            self.done.set_result(True)
        if self.log_period and now - self.t_log >= self.log_period:
            n = self.writer.message_count
            rate = (n - self.log_count) / (now - self.t_log)
            self.get_logger().info(s.progress(n, rate, self.writer, self.out.queued_bytes))
            self.t_log, self.log_count = now, n

    def request_stop(self, why: str = 'a request', at_once: bool = False) -> None:
        """Stop after draining (or ``at_once``); a second request stops at once."""
        if self.session.request_stop(why, at_once) and not self.done.done():
            self.done.set_result(True)

    def counts(self) -> dict[str, int]:
        """Messages recorded per topic (every subscribed topic, 0 when none came)."""
        return self.session.counts(self.writer)

    def close(self) -> None:
        """Take what is left, finish the bag (summary section) and log what it holds."""
        if self.writer.closed:
            return
        if self.failed is None:
            self._take(final=True)
            self._poll_events()
        self.out.stop()
        self.failed = self.failed or self.out.failed
        try:
            if self.failed is None:
                self.writer.add_metadata(RECORDING_METADATA, self.session.metadata(final=True))
            self.writer.close()
        except (BagError, OSError) as exc:
            self.get_logger().error(f'cannot finish {self.path}: {exc}')
            return
        self.get_logger().info(self.session.summary(self.writer, self.out.max_queued_bytes))

    def destroy_node(self) -> None:
        for _, _, ev in self.events:
            ev.destroy_when_not_in_use()
        self.events = []
        self.tap.destroy_node()
        super().destroy_node()


def _never_called(_msg: bytes) -> None:  # the tap node is not spun: its messages are taken
    raise AssertionError('the recorder takes its messages; no executor spins its tap node')


def _install_stop_handlers(node: Recorder) -> None:
    """SIGINT and SIGTERM ask the node to stop after draining (rclpy's own handlers would shut
    the context down at once and drop what is in flight); a second signal stops at once."""
    def handler(signum: int, _frame: FrameType | None) -> None:
        node.request_stop(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def main(args: list[str] | None = None) -> int:
    code = handle_cli(args, NODE_NAME, DESCRIPTION, all_params)
    if code is not None:
        return code
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = Recorder()
        _install_stop_handlers(node)
        executor = make_executor()
        executor.add_node(node)
        spin_until(executor, node.done)
    except (ConfigError, BagError) as exc:
        rclpy.logging.get_logger(NODE_NAME).fatal(f'refusing to start: {exc}')
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 1 if node is not None and node.failed else 0


if __name__ == '__main__':
    raise SystemExit(main())
