"""``recorder``: the project's topics recorded to a bag (MCAP, rosbag2 layout; ``bag.writer``).

It subscribes to each topic with its serialized bytes and writes them as they are, with the
middleware's receive time as log time and the publisher's source time as publish time (what
rosbag2 records). Each subscription is reliable, KEEP_ALL (``queue_depth`` 0; a reader that
keeps all never drops a message it has not handed over) and of the durability of the nodes'
publishers, so the latched map, markers, commands and learner events published before it
joined are recorded too.

Nothing is lost when the recorder falls behind (other load on the cores, a disk that stalls):
the executor thread only takes messages from the middleware and hands them to a writer thread
through an in-memory queue (up to ``max_queue_mb``), so it never waits on the disk; if the
queue is full it stops taking, the subscriptions keep what they hold, and the publishers keep
what is not acknowledged yet (the lock-step publishers a history of ``LOCKSTEP_DEPTH``
messages, the per-episode ones 1,000 episodes) and repair the recorder from it once it takes
again. Whatever the middleware still reports lost (``message_lost`` on a subscription), or a
publisher whose QoS does not match (``requested_incompatible_qos``), is logged as a warning and
counted in the bag's ``prospective_repair_recording`` metadata (``lost``, ``incompatible_qos``). A topic's channel is created at its first
message or when a publisher of it is discovered, with the QoS profiles its publishers offer
(rosbag2's ``offered_qos_profiles``).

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

A run may be recorded in several files (the recorder was restarted, see ``run_stack.sh``):
``run_id`` and ``part`` go into the ``prospective_repair_recording`` metadata record at the
start of each file, so ``bag.reader.open_run`` reads them as one run.
"""

from __future__ import annotations

import collections
import datetime
import importlib
import os
from pathlib import Path
import signal
import threading
import time

import rclpy
from rclpy.event_handler import (QoSSubscriptionEventType, SubscriptionEventCallbacks,
                                 UnsupportedEventTypeError)
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from .cpus import CPUS_PARAM, pin_threads
from .params import declare_params, handle_cli, Param
from .qos import EVENTS_QOS, LATCHED_QOS, LOCKSTEP_QOS, REPORT_QOS
from .runtime import make_executor, spin_until
from ..bag import BagError, PROJECT_TOPICS, RECORDING_METADATA
from ..bag.writer import BagWriter, COMPRESSIONS, DEFAULT_CHUNK_SIZE, qos_profile
from ..core import paths
from ..core.config import ConfigError

NODE_NAME = 'recorder'
DESCRIPTION = ("Records the project's topics to an MCAP bag in the rosbag2 layout "
               '(bags/<run_id>.mcap); SIGINT or SIGTERM finishes the bag.')

# The durability each topic's publishers offer (nodes/qos.py): a subscription asking for
# transient local would not match a volatile publisher, one asking for volatile would miss
# what a latched publisher sent before it joined.
TOPIC_QOS = {
    'observation': LOCKSTEP_QOS, 'action': LOCKSTEP_QOS,
    'command': LATCHED_QOS, 'episode_stats': REPORT_QOS,
    'learner_events': EVENTS_QOS, 'curriculum_status': LATCHED_QOS,
    'map': LATCHED_QOS, 'world_markers': LATCHED_QOS,
    'policy_markers': LATCHED_QOS,
}

PARAMS = [
    Param('output', '', "bag file to write; '' = <bags_dir>/<run_id>.mcap"),
    Param('bags_dir', '', "folder for the bag when output is ''; '' = the checkout's bags/ "
          '(else ./bags)'),
    Param('run_id', '', "the run this bag records (in its metadata) and its name when output "
          "is ''; '' = run_YYYY_MM_DD-HH_MM_SS"),
    Param('part', 0, 'which file of the run this is (0 = the first; run_stack.sh counts up '
          'when it restarts a recorder)', 0, 10 ** 6),
    Param('topics', ','.join(PROJECT_TOPICS),
          'comma-separated topics to record, relative names, any of: '
          + ', '.join(PROJECT_TOPICS)),
    Param('chunk_size', DEFAULT_CHUNK_SIZE,
          'bytes of (uncompressed) messages per chunk; a SIGKILL loses at most one chunk',
          1024, 2 ** 30),
    Param('compression', 'zstd', 'chunk compression: ' + ', '.join(COMPRESSIONS)),
    Param('flush_period', 1.0, 'seconds after which a chunk that is not full is written anyway '
          '(0 = only full chunks); with chunk_size it bounds what a SIGKILL loses', 0.0, None),
    Param('queue_depth', 0, 'messages each subscription queues between two takes: 0 = KEEP_ALL '
          '(nothing dropped by the recorder\'s side), N = KEEP_LAST N', 0, 10 ** 6),
    Param('max_queue_mb', 256.0, 'MiB of messages taken but not yet written (the disk is behind) '
          'before the recorder stops taking until it catches up (the middleware then keeps '
          'them)', 1.0, None),
    Param('poll_period', 0.005, 'seconds between two takes of what the subscriptions hold',
          0.0005, 0.1),
    Param('overwrite', False, 'replace an existing bag file (false: refuse to start)'),
    Param('drain_time', 0.3, 'after SIGINT/SIGTERM, stop once no message came for this long '
          '(s)', 0.0, 10.0),
    Param('log_period', 10.0, 'seconds between progress lines (0 = none)', 0.0, None,
          read_only=False),
    Param('ready_topics', '', "comma-separated recorded topics that must each have a "
          "publisher before the recorder logs 'ready: ...' (once); run_stack.sh waits for that "
          "line before it starts the teacher, so the run's first messages reach the bag; '' = "
          'no such line'),
    CPUS_PARAM,
]

def _msg_class(type_name: str):
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


def all_params() -> list[Param]:
    return list(PARAMS)


def qos_dict(q) -> dict:
    """An rclpy QoSProfile (as discovery reports it) in rosbag2's recorded form."""
    def dur(d) -> dict:
        sec, nsec = divmod(int(d.nanoseconds), 10 ** 9)
        return {'sec': sec, 'nsec': nsec}

    return qos_profile(history=q.history.name.lower(), depth=q.depth,
                       reliability=q.reliability.name.lower(),
                       durability=q.durability.name.lower(), deadline=dur(q.deadline),
                       lifespan=dur(q.lifespan), liveliness=q.liveliness.name.lower(),
                       liveliness_lease_duration=dur(q.liveliness_lease_duration),
                       avoid_ros_namespace_conventions=q.avoid_ros_namespace_conventions)


def default_bags_dir() -> Path:
    """The checkout's ``bags/`` beside ``config/``, else ``./bags``."""
    candidate = paths.config_dir().parent / 'bags'
    return candidate if candidate.is_dir() else Path.cwd() / 'bags'


def parse_topics(text: str) -> list[str]:
    names = [t.strip() for t in text.split(',') if t.strip()]
    unknown = [t for t in names if t not in PROJECT_TOPICS]
    if unknown:
        raise ConfigError(f'parameter topics: unknown topic {unknown[0]!r} (known: '
                          f'{", ".join(PROJECT_TOPICS)})')
    if not names:
        raise ConfigError('parameter topics: no topic to record')
    return list(dict.fromkeys(names))


class _WriterThread:
    """Writes what the executor thread took, so that the executor never waits on the disk.
    ``put`` hands over ``(received, topic, data, sent)`` messages and ``('topic', name, type,
    offered)`` registrations in order; ``queued_bytes`` is what waits; ``failed`` says why the
    writing stopped, if it did."""

    def __init__(self, writer: BagWriter, flush_period: float):
        self.writer = writer
        self.flush_period = flush_period or float('inf')
        self.items: collections.deque = collections.deque()
        self.cv = threading.Condition()
        self.queued_bytes = 0
        self.max_queued_bytes = 0
        self.stopping = False
        self.failed: str | None = None
        self.thread = threading.Thread(target=self._run, name='bag_writer', daemon=True)
        self.thread.start()

    def put(self, items: list, nbytes: int) -> None:
        with self.cv:
            self.items.extend(items)
            self.queued_bytes += nbytes
            self.max_queued_bytes = max(self.max_queued_bytes, self.queued_bytes)
            self.cv.notify()

    def _run(self) -> None:
        wait = min(self.flush_period, 0.5)
        while True:
            with self.cv:
                if not self.items and not self.stopping:
                    self.cv.wait(wait)
                batch = list(self.items)
                self.items.clear()
                stopping = self.stopping
            done = 0
            try:
                for item in batch:
                    if item[0] == 'topic':
                        self.writer.add_topic(item[1], item[2], item[3])
                    else:
                        received, topic, data, sent = item
                        self.writer.write(topic, data, received, sent)
                        done += len(data)
                    if done >= 1 << 20:  # let the executor see the queue shrink
                        with self.cv:
                            self.queued_bytes -= done
                        done = 0
                self.writer.flush_if_older(self.flush_period)
            except (BagError, OSError) as exc:
                self.failed = str(exc)
                return
            finally:
                with self.cv:
                    self.queued_bytes -= done
            if stopping and not batch:
                return

    def stop(self) -> None:
        """Write what is queued, then end the thread."""
        with self.cv:
            self.stopping = True
            self.cv.notify()
        self.thread.join()


class Recorder(Node):
    """The recorder node. ``done`` completes after ``request_stop`` once the topics are quiet;
    ``close`` finishes the bag."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.done = Future()
        prm = self.prm = declare_params(self, PARAMS)
        self.cpus = pin_threads(prm['cpus'])
        self.log_period = prm['log_period']
        self.add_post_set_parameters_callback(self._apply_params)
        if prm['compression'] not in COMPRESSIONS:
            raise ConfigError(f'parameter compression: {prm["compression"]!r} (expected one of '
                              f'{", ".join(COMPRESSIONS)})')
        names = parse_topics(prm['topics'])
        ready = list(dict.fromkeys(t.strip() for t in prm['ready_topics'].split(',')
                                   if t.strip()))
        missing = [t for t in ready if t not in names]
        if missing:
            raise ConfigError(f'parameter ready_topics: {missing[0]!r} is not a recorded topic '
                              f'(topics: {", ".join(names)})')
        self.path = self._bag_path()
        self.run_id = prm['run_id'] or self.path.stem
        self.writer = BagWriter(self.path, chunk_size=prm['chunk_size'],
                                compression=prm['compression'], overwrite=prm['overwrite'])
        self.started_ns = time.time_ns()
        self.writer.add_metadata(RECORDING_METADATA, self._recording_metadata())
        tap_name = f'{self.get_name()}_tap'
        self.tap = Node(tap_name, context=self.context, namespace=self.get_namespace(),
                        cli_args=['-r', f'__node:={tap_name}'], start_parameter_services=False,
                        enable_rosout=False)
        self.types: dict[str, str] = {}  # fully qualified topic -> type
        self.subs = []
        depth = prm['queue_depth']
        for rel in names:
            type_name = PROJECT_TOPICS[rel]
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST if depth else HistoryPolicy.KEEP_ALL,
                             depth=depth or 1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=TOPIC_QOS[rel].durability)
            sub = self.tap.create_subscription(
                _msg_class(type_name), rel, _never_called, qos, raw=True,
                event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
            self.subs.append(sub)
            self.types[sub.topic_name] = type_name
        self.topic_names = [s.topic_name for s in self.subs]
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
        self.lost = dict.fromkeys(self.topic_names, 0)
        self.incompatible = dict.fromkeys(self.topic_names, 0)
        self.added: set[str] = set()
        self.taken = 0  # messages handed to the writer thread
        self.max_queue = int(prm['max_queue_mb'] * 2 ** 20)
        self.t_behind_log = 0.0
        self.out = _WriterThread(self.writer, prm['flush_period'])
        self.waiting_for = [self.subs[names.index(t)] for t in ready]
        self.held: list[tuple[int, int, str, bytes, int]] = []  # taken, not yet written
        self.failed: str | None = None
        self.stop_requested: float | None = None
        self.t_msg = time.monotonic()
        self.t_log, self.log_count = self.t_msg, 0
        self.t_graph = self.t_events = 0.0
        self.timer = self.create_timer(prm['poll_period'], self._tick)
        self.get_logger().info(
            f'recording {len(self.subs)} topics ({", ".join(self.topic_names)}) to {self.path} '
            f'(run {self.run_id}, part {prm["part"]}); chunks of {prm["chunk_size"]} bytes, '
            f'{prm["compression"]}, written at least every {prm["flush_period"]} s')

    def _recording_metadata(self, final: bool = False) -> dict[str, str]:
        """What the reader needs to put the run's files together and to judge them: the run,
        this file's part, and at the end what the middleware reported lost."""
        meta = {'run_id': self.run_id, 'part': str(self.prm['part']),
                'started_ns': str(self.started_ns), 'finished': 'true' if final else 'false'}
        if final:
            meta['finished_ns'] = str(time.time_ns())
            meta['lost'] = ','.join(f'{t}={n}' for t, n in self.lost.items() if n)
            meta['incompatible_qos'] = ','.join(f'{t}={n}' for t, n in self.incompatible.items()
                                                if n)
        return meta

    def _bag_path(self) -> Path:
        prm = self.prm
        if prm['output']:
            return Path(prm['output'])
        run_id = prm['run_id'] or datetime.datetime.now().strftime('run_%Y_%m_%d-%H_%M_%S')
        if os.sep in run_id or run_id in ('.', '..'):
            raise ConfigError(f'parameter run_id: {run_id!r} is not a file name')
        folder = Path(prm['bags_dir']) if prm['bags_dir'] else default_bags_dir()
        return folder / f'{run_id}.mcap'

    def _apply_params(self, changed) -> None:
        for p in changed:
            if p.name == 'log_period':
                self.log_period = float(p.value)

    # -- messages ---------------------------------------------------------------------------------
    def _take(self, final: bool = False) -> None:
        """Take what every subscription holds and write it in the order it was received. A
        message received in the last millisecond waits for the next take (unless ``final``),
        so that one taken later from another topic cannot have been received before it."""
        if self.out.queued_bytes > self.max_queue and not final:
            now = time.monotonic()  # the disk is behind: leave the messages to the middleware
            if now - self.t_behind_log > 5.0:
                self.t_behind_log = now
                self.get_logger().warning(
                    f'the disk is behind: {self.out.queued_bytes / 2 ** 20:.0f} MiB taken and not '
                    'written yet; taking again once it catches up')
            return
        cut = time.time_ns() - 1_000_000
        batch = self.held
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
        if not batch:
            return
        self.t_msg = time.monotonic()
        batch.sort()
        n = len(batch) if final else sum(1 for b in batch if b[0] <= cut)
        self.held = batch[n:]
        items, nbytes = [], 0
        for received, _, topic, data, sent in batch[:n]:
            if topic not in self.added:
                items.append(self._topic_item(topic))
            items.append((received, topic, data, sent))
            nbytes += len(data)
        if items:
            self.taken += n
            self.out.put(items, nbytes)

    def _topic_item(self, topic: str) -> tuple:
        self.added.add(topic)
        offered = [qos_dict(i.qos_profile) for i in self.get_publishers_info_by_topic(topic)]
        return ('topic', topic, self.types[topic], offered)

    def _poll_events(self) -> None:
        """Log what the middleware reports lost or incompatible since the last poll."""
        for topic, kind, ev in self.events:
            with ev:
                st = ev.take_event()
            change = 0 if st is None else st.total_count_change
            if not change:
                continue
            if kind == 'lost':
                self.lost[topic] += change
                self.get_logger().warning(
                    f'the middleware reports {change} message(s) lost on {topic} '
                    f'({self.lost[topic]} so far): the bag will miss them')
            else:
                self.incompatible[topic] += change
                self.get_logger().warning(
                    f'a publisher on {topic} offers a QoS this subscription cannot match (policy '
                    f'{st.last_policy_kind}); nothing it sends is recorded')

    # -- housekeeping -----------------------------------------------------------------------------
    def _log_ready(self) -> None:
        """Once every ``ready_topics`` subscription has matched a publisher: one 'ready' line."""
        if self.waiting_for and all(sub.get_publisher_count() for sub in self.waiting_for):
            names = ', '.join(sub.topic_name for sub in self.waiting_for)
            self.get_logger().info(f'ready: publishers matched on {names}')
            self.waiting_for = []

    def _tick(self) -> None:
        now = time.monotonic()
        if self.failed is None and self.out.failed is not None:
            self.failed = self.out.failed
            self.get_logger().error(f'cannot write {self.path}: {self.failed}; stopping')
            self.request_stop('a write error', at_once=True)
        if self.failed is None and not self.writer.closed:
            self._take()
            if now - self.t_graph >= 0.2:  # a topic appears when a publisher does
                self.t_graph = now
                new = [self._topic_item(t) for t in self.topic_names
                       if t not in self.added and self.count_publishers(t)]
                if new:
                    self.out.put(new, 0)
                self._log_ready()
                self._poll_events()
        if self.stop_requested is not None and not self.done.done():
            since = now - self.stop_requested
            drain = self.prm['drain_time']
            if (now - self.t_msg >= drain and since >= 0.05) or since >= max(1.0, 2 * drain):
                self.done.set_result(True)
        if self.log_period and now - self.t_log >= self.log_period:
            n = self.writer.message_count
            lost = sum(self.lost.values())
            self.get_logger().info(f'{n} messages ({(n - self.log_count) / (now - self.t_log):.0f}'
                                   f'/s), {self.writer.bytes_written} bytes in '
                                   f'{self.writer.chunks} chunks, '
                                   f'{self.out.queued_bytes / 2 ** 20:.1f} MiB waiting for the '
                                   f'disk, {lost} reported lost')
            self.t_log, self.log_count = now, n

    def request_stop(self, why: str = 'a request', at_once: bool = False) -> None:
        """Stop after draining (or ``at_once``); a second request stops at once."""
        if self.stop_requested is not None or at_once:
            if not self.done.done():
                self.done.set_result(True)
            return
        self.stop_requested = time.monotonic()
        self.get_logger().info(f'stopping on {why}: taking what is still in flight')

    def counts(self) -> dict[str, int]:
        """Messages recorded per topic (every subscribed topic, 0 when none came)."""
        return {t: (self.writer.topics[t].count if t in self.writer.topics else 0)
                for t in self.topic_names}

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
                self.writer.add_metadata(RECORDING_METADATA, self._recording_metadata(final=True))
            self.writer.close()
        except (BagError, OSError) as exc:
            self.get_logger().error(f'cannot finish {self.path}: {exc}')
            return
        counts = self.counts()
        lost = sum(self.lost.values())
        self.get_logger().info(
            f'wrote {self.path}: {sum(counts.values())} messages, {self.writer.bytes_written} '
            f'bytes, {self.writer.chunks} chunks; per topic: '
            + ', '.join(f'{t} {n}' for t, n in counts.items())
            + f'; the middleware reported {lost} lost'
            + (' (' + ', '.join(f'{t} {n}' for t, n in self.lost.items() if n) + ')'
               if lost else '')
            + f'; at most {self.out.max_queued_bytes / 2 ** 20:.1f} MiB waited for the disk')

    def destroy_node(self) -> None:
        for _, _, ev in self.events:
            ev.destroy_when_not_in_use()
        self.events = []
        self.tap.destroy_node()
        super().destroy_node()


def _never_called(_msg) -> None:  # the tap node is not spun: its messages are taken
    raise AssertionError('the recorder takes its messages; no executor spins its tap node')


def _install_stop_handlers(node: Recorder) -> None:
    """SIGINT and SIGTERM ask the node to stop after draining (rclpy's own handlers would shut
    the context down at once and drop what is in flight); a second signal stops at once."""
    def handler(signum, _frame) -> None:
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
