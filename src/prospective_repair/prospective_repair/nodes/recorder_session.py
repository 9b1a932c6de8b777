"""The recorder's bookkeeping, without rclpy: what ``recorder`` records, in which order, and
what it reports.

``RecorderSession`` checks the parameters (``topics``, ``ready_topics``, ``compression``, the
bag's path and ``run_id``) and keeps, per recorded topic, what the middleware reported lost or
incompatible. It decides:

- the order: what the subscriptions held is written in the order it was received; a message
  received in the last millisecond waits for the next take (unless it is the last take), so
  that one taken later from another topic cannot have been received before it (``hand_over``);
- channels: a topic's channel is created at its first message or when a publisher of it is
  discovered, once, with the QoS profiles its publishers offer (rosbag2's
  ``offered_qos_profiles``);
- back-pressure: nothing is lost when the recorder falls behind (other load on the cores, a
  disk that stalls): the executor thread only takes messages from the middleware and hands them
  to the ``WriterThread`` through an in-memory queue, so it never waits on the disk; while more
  than ``max_queue_mb`` waits it stops taking, with a warning at most every 5 s (``behind``):
  the subscriptions keep what they hold, and the publishers keep what is not acknowledged yet
  (the lock-step publishers a history of ``LOCKSTEP_DEPTH`` messages, the per-episode ones
  1,000 episodes) and repair the recorder from it once it takes again;
- losses: whatever the middleware still reports lost (``message_lost`` on a subscription), or a
  publisher whose QoS does not match (``requested_incompatible_qos``), is logged as a warning
  and counted in the bag's metadata (``lost``, ``incompatible_qos``; ``on_event``);
- ready: one ``ready: ...`` line once every ``ready_topics`` topic has a publisher;
- stopping: after a stop request, once the topics are quiet for ``drain_time`` (at least
  0.05 s after the request, at most 1 s or 2 x drain_time); a second request stops at once;
- the ``prospective_repair_recording`` metadata at the start of each file: a run may be
  recorded in several files (the recorder was restarted, see ``run_stack.sh``), and ``run_id``
  and ``part`` let ``bag.reader.open_run`` read them as one run; at the end, what was lost;
- the log lines (progress, the bag's final counts).

``WriterThread`` writes what the executor took, so that the executor never waits on the disk.
"""

from __future__ import annotations

import collections
import datetime
import os
from pathlib import Path
import threading
import time
from typing import TYPE_CHECKING

from ..bag import BagError, PROJECT_TOPICS
from ..bag.writer import BagWriter, COMPRESSIONS, qos_profile
from ..core import paths
from ..core.config import ConfigError

if TYPE_CHECKING:
    from collections.abc import Callable

    from rclpy.duration import Duration
    from rclpy.impl.rcutils_logger import RcutilsLogger
    from rclpy.qos import QoSProfile


def qos_dict(q: QoSProfile) -> dict:
    """An rclpy QoSProfile (as discovery reports it) in rosbag2's recorded form."""
    def dur(d: Duration) -> dict:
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


def bag_path(output: str, run_id: str, bags_dir: str) -> Path:
    """``output``, or ``<bags_dir>/<run_id>.mcap`` (``run_id`` '' = the time now)."""
    if output:
        return Path(output)
    run_id = run_id or datetime.datetime.now().strftime('run_%Y_%m_%d-%H_%M_%S')
    if os.sep in run_id or run_id in ('.', '..'):
        raise ConfigError(f'parameter run_id: {run_id!r} is not a file name')
    folder = Path(bags_dir) if bags_dir else default_bags_dir()
    return folder / f'{run_id}.mcap'


class RecorderSession:
    """The recorder's decisions. ``prm`` holds the node's parameters (``recorder_params``);
    ``log`` has ``info`` and ``warning``. ``subscribed`` names the topics as subscribed
    (fully qualified, in the order of ``names``)."""

    def __init__(self, prm: dict, log: RcutilsLogger) -> None:
        self.prm, self.log = prm, log
        if prm['compression'] not in COMPRESSIONS:
            raise ConfigError(f'parameter compression: {prm["compression"]!r} (expected one of '
                              f'{", ".join(COMPRESSIONS)})')
        self.names = parse_topics(prm['topics'])
        self.ready_names = list(dict.fromkeys(t.strip() for t in prm['ready_topics'].split(',')
                                              if t.strip()))
        missing = [t for t in self.ready_names if t not in self.names]
        if missing:
            raise ConfigError(f'parameter ready_topics: {missing[0]!r} is not a recorded topic '
                              f'(topics: {", ".join(self.names)})')
        self.path = bag_path(prm['output'], prm['run_id'], prm['bags_dir'])
        self.run_id = prm['run_id'] or self.path.stem
        self.max_queue = int(prm['max_queue_mb'] * 2 ** 20)
        self.started_ns = time.time_ns()
        self.subscribed([])
        self.held: list[tuple[int, int, str, bytes, int]] = []  # taken, not yet written
        self.taken = 0  # messages handed to the writer thread
        self.stop_requested: float | None = None
        self.t_msg = time.monotonic()  # when the latest message was taken
        self.t_behind_log = 0.0

    def subscribed(self, topic_names: list[str]) -> None:
        self.topic_names = list(topic_names)
        self.lost = dict.fromkeys(self.topic_names, 0)
        self.incompatible = dict.fromkeys(self.topic_names, 0)
        self.added: set[str] = set()  # topics whose channel is registered
        self.waiting_for = [self.topic_names[self.names.index(t)] for t in self.ready_names] \
            if self.topic_names else []  # ready_topics without a publisher yet

    def metadata(self, final: bool = False) -> dict[str, str]:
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

    # -- messages -----------------------------------------------------------------------------
    def behind(self, queued_bytes: int, now: float) -> bool:
        """Whether the disk is behind (too much waits): then leave the messages to the
        middleware."""
        if queued_bytes <= self.max_queue:
            return False
        if now - self.t_behind_log > 5.0:
            self.t_behind_log = now
            self.log.warning(f'the disk is behind: {queued_bytes / 2 ** 20:.0f} MiB taken and '
                             'not written yet; taking again once it catches up')
        return True

    def hand_over(self, final: bool, cut_ns: int,
                  topic_item: Callable[[str], tuple]) -> tuple[list, int]:
        """What of ``held`` (``(received, index, topic, data, sent)``, just taken) goes to the
        writer now, in the order received: ``(items, bytes)``; ``topic_item(topic)`` is the
        registration of a topic's channel, put before its first message."""
        batch = self.held
        if not batch:
            return [], 0
        self.t_msg = time.monotonic()
        batch.sort()
        n = len(batch) if final else sum(1 for b in batch if b[0] <= cut_ns)
        self.held = batch[n:]
        items, nbytes = [], 0
        for received, _, topic, data, sent in batch[:n]:
            if topic not in self.added:
                items.append(self.channel(topic, topic_item))
            items.append((received, topic, data, sent))
            nbytes += len(data)
        self.taken += n
        return items, nbytes

    def channel(self, topic: str, topic_item: Callable[[str], tuple]) -> tuple:
        self.added.add(topic)
        return topic_item(topic)

    def new_channels(self, has_publisher: Callable[[str], int],
                     topic_item: Callable[[str], tuple]) -> list:
        """The channels of topics whose first publisher was discovered since the last call."""
        return [self.channel(t, topic_item) for t in self.topic_names
                if t not in self.added and has_publisher(t)]

    def on_event(self, topic: str, kind: str, change: int,
                 policy: int | str | None = None) -> None:
        """What the middleware reported on a subscription (``lost`` or ``incompatible_qos``)."""
        if kind == 'lost':
            self.lost[topic] += change
            self.log.warning(f'the middleware reports {change} message(s) lost on {topic} '
                             f'({self.lost[topic]} so far): the bag will miss them')
        else:
            self.incompatible[topic] += change
            self.log.warning(f'a publisher on {topic} offers a QoS this subscription cannot '
                             f'match (policy {policy}); nothing it sends is recorded')

    def check_ready(self, has_publisher: Callable[[str], int]) -> None:
        """Once every ``ready_topics`` topic has a publisher: one 'ready' line."""
        if self.waiting_for and all(has_publisher(t) for t in self.waiting_for):
            self.log.info(f'ready: publishers matched on {", ".join(self.waiting_for)}')
            self.waiting_for = []

    # -- stopping -----------------------------------------------------------------------------
    def request_stop(self, why: str, at_once: bool = False) -> bool:
        """A stop request; whether to stop at once (``at_once``, or a second request)."""
        if self.stop_requested is not None or at_once:
            return True
        self.stop_requested = time.monotonic()
        self.log.info(f'stopping on {why}: taking what is still in flight')
        return False

    def drained(self, now: float) -> bool:
        """After a stop request: whether the topics are quiet (or the wait is over)."""
        if self.stop_requested is None:
            return False
        since = now - self.stop_requested
        drain = self.prm['drain_time']
        return (now - self.t_msg >= drain and since >= 0.05) or since >= max(1.0, 2 * drain)

    # -- log lines ----------------------------------------------------------------------------
    def progress(self, n: int, rate: float, writer: BagWriter, queued_bytes: int) -> str:
        return (f'{n} messages ({rate:.0f}/s), {writer.bytes_written} bytes in {writer.chunks} '
                f'chunks, {queued_bytes / 2 ** 20:.1f} MiB waiting for the disk, '
                f'{sum(self.lost.values())} reported lost')

    def counts(self, writer: BagWriter) -> dict[str, int]:
        """Messages recorded per topic (every subscribed topic, 0 when none came)."""
        return {t: (writer.topics[t].count if t in writer.topics else 0)
                for t in self.topic_names}

    def summary(self, writer: BagWriter, max_queued_bytes: int) -> str:
        counts = self.counts(writer)
        lost = sum(self.lost.values())
        return (f'wrote {self.path}: {sum(counts.values())} messages, {writer.bytes_written} '
                f'bytes, {writer.chunks} chunks; per topic: '
                + ', '.join(f'{t} {n}' for t, n in counts.items())
                + f'; the middleware reported {lost} lost'
                + (' (' + ', '.join(f'{t} {n}' for t, n in self.lost.items() if n) + ')'
                   if lost else '')
                + f'; at most {max_queued_bytes / 2 ** 20:.1f} MiB waited for the disk')


class WriterThread:
    """Writes what the executor thread took, so that the executor never waits on the disk.
    ``put`` hands over ``(received, topic, data, sent)`` messages and ``('topic', name, type,
    offered)`` registrations in order; ``queued_bytes`` is what waits; ``failed`` says why the
    writing stopped, if it did."""

    def __init__(self, writer: BagWriter, flush_period: float) -> None:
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
