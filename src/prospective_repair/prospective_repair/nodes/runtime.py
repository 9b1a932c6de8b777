"""Running a node: the Jazzy ``main``, spinning with a timeout, waiting for peers and for
acknowledgements, and logging bad input without flooding the log.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
import signal
import time
from typing import TYPE_CHECKING

import rclpy
from rclpy.duration import Duration
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from .params import handle_cli

if TYPE_CHECKING:
    from types import FrameType

    from rclpy.context import Context
    from rclpy.impl.rcutils_logger import RcutilsLogger
    from rclpy.node import Node
    from rclpy.publisher import Publisher
    from rclpy.task import Future

    from .params import Param

class BadInputLog:
    """Counts rejected messages per topic and logs each with what was wrong: the first ``full``
    of a topic as warnings, later ones at debug level plus a warning with the running count at
    most every ``period`` seconds, so a flood cannot drown the log."""

    def __init__(self, logger: RcutilsLogger, full: int = 20, period: float = 5.0) -> None:
        self.logger, self.full, self.period = logger, full, period
        self.counts: dict[str, int] = {}

    def __call__(self, topic: str, reason: str) -> None:
        n = self.counts[topic] = self.counts.get(topic, 0) + 1
        if n <= self.full:
            self.logger.warning(f'ignored a bad message on {topic!r}: {reason}')
        else:
            self.logger.debug(f'ignored a bad message on {topic!r}: {reason}')
            self.logger.warning(f'ignored {n} bad messages on {topic!r} so far; last: {reason}',
                                throttle_duration_sec=self.period)

    @property
    def total(self) -> int:
        return sum(self.counts.values())


SPIN_TIMEOUT_S = 0.2


def make_executor(context: Context | None = None) -> Executor:
    """The EventsExecutor (about 5x the default executor's round trips here, SPEC section 6),
    or the default one where the experimental executor is missing."""
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:  # pragma: no cover - other rclpy builds
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def spin_until(executor: Executor, done: Future, context: Context | None = None,
               stopped: Callable[[], bool] | None = None) -> None:
    """Spin until ``done`` (an rclpy Future) completes, ``stopped()`` is true or the context shuts
    down, always with a timeout: in this build ``EventsExecutor.spin()`` without one busy-loops
    and ignores SIGTERM."""
    ctx = context or rclpy.get_default_context()
    while ctx.ok() and not done.done() and not (stopped and stopped()):
        executor.spin_until_future_complete(done, timeout_sec=SPIN_TIMEOUT_S)


class SubscriberWait:
    """``wait_for_subscriber``: whether the node called ``name`` subscribes to every one of
    ``publishers``' topics yet (always, when ``name`` is empty). A node's name reaches the
    others separately from its endpoints (rmw's discovery info), and once in a loaded
    full-suite run it never reached a restarted simulator, which then waited for good: after
    ``timeout`` seconds (10) the wait ends with a warning (what the subscriber then misses, the
    bag's completeness check reports)."""

    TIMEOUT_S = 10.0

    def __init__(self, node: Node, name: str, publishers: Iterable[Publisher],
                 timeout: float = TIMEOUT_S) -> None:
        self.node, self.name, self.publishers = node, name, tuple(publishers)
        self.deadline = time.monotonic() + timeout
        self.done = not name

    def ready(self) -> bool:
        if self.done:
            return True
        if all(any(i.node_name == self.name for i in
                   self.node.get_subscriptions_info_by_topic(p.topic_name))
               for p in self.publishers):
            self.done = True
        elif time.monotonic() > self.deadline:
            self.done = True
            self.node.get_logger().warning(
                f'{self.name} has not been seen subscribing to '
                + ', '.join(p.topic_name for p in self.publishers)
                + f' after {SubscriberWait.TIMEOUT_S:.0f} s; going on without it')
        return self.done


def wait_acked(node: Node, publishers: Iterable[Publisher], seconds: float = 3.0) -> None:
    """Before a node ends: wait (``seconds`` at most each) until every reliable subscriber
    acknowledged what ``publishers`` sent, so that a reader that fell behind (the recorder)
    still gets the last messages from the publishers' history. Nothing to wait for once the
    context is shut down."""
    if not node.context.ok():
        return
    for pub in publishers:
        try:
            pub.wait_for_all_acked(Duration(seconds=seconds))
        except Exception:  # noqa: BLE001 - a publisher already gone: nothing to wait for
            pass


def run_node(args: list[str] | None, name: str, description: str,
             params_fn: Callable[[], list[Param]], make_node: Callable[[], Node],
             refuse: tuple[type[BaseException], ...]) -> int:
    """The Jazzy ``main`` (ros2/demos ``talker.py``) shared by the nodes: init, build, spin with a
    timeout until the node is done, then ``close()`` (if it has one), destroy and shut down. An
    exception of a ``refuse`` type while building is a bad input: one fatal line, exit 2."""
    code = handle_cli(args, name, description, params_fn)
    if code is not None:
        return code
    # SIGINT and SIGTERM end the spinning and leave the context up, so that ``close`` can still
    # wait for the subscribers' acknowledgements (``wait_acked``); a second signal shuts the
    # context down at once.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signals = []

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        signals.append(signum)
        if len(signals) > 1:
            rclpy.try_shutdown()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    node = None
    try:
        node = make_node()
        executor = make_executor()
        executor.add_node(node)
        spin_until(executor, node.done, stopped=lambda: bool(signals))
    except refuse as exc:
        rclpy.logging.get_logger(name).fatal(f'refusing to start: {exc}')
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # A signal shut the context down while the node was starting: a clean stop too.
    finally:
        if node is not None:
            if hasattr(node, 'close'):
                node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
