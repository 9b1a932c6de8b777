"""``foxglove_view``: the running stack, live in Foxglove (a ``foxglove_bridge`` for this stack).

It serves the Foxglove WebSocket protocol (the ``foxglove-sdk`` package's server) on
``host:port`` (default ``127.0.0.1:8765``) and streams, under their ROS names and types, what a
viewer needs and the recorder also records, so one Foxglove layout (``config/
foxglove_layout.json``) shows a live run and a recorded bag alike:

- ``map`` (``nav_msgs/msg/OccupancyGrid``), ``world_markers`` and ``policy_markers``
  (``visualization_msgs/msg/MarkerArray``) and ``curriculum_status`` (``std_msgs/msg/String``):
  latched topics, each re-sent when a client subscribes, so a viewer that connects late sees
  them at once;
- ``observation`` (``std_msgs/msg/Float64MultiArray``): the learner's percepts, at most
  ``observation_rate`` per second (the lock step makes thousands a second). They come from the
  simulator's ``observation_sampled`` copy (``observation_sample_rate``, 10 a second), not from
  ``observation`` itself: a reader of the lock-step topic, even a best-effort one, cost the lock
  step about a third of its steps per second here;
- ``learning_curve`` (JSON): one message per episode with its ``episode``, ``reward``,
  ``steps``, ``success``, ``stage`` and ``stage_name``, from ``episode_stats`` (a re-sent
  ``episode_stats`` is not counted twice); the whole curve so far is re-sent when a client
  subscribes.

ROS messages are forwarded as the CDR bytes they arrived in, with ``ros2msg`` schemas (the full
definition text, as the recorder writes it: ``bag.writer.message_definition``), which is what
Foxglove decodes from ``foxglove_bridge`` and from rosbag2 files. The node only subscribes, and
only to low-rate topics; ``launch_scripts/bench_foxglove.sh`` measures what it costs the lock
step.

A port in use or a bad parameter stops the node at start with one line naming it (exit 2).
Parameters: ``foxglove_view_params``; the learning curve's message: ``reports``.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from typing import Any

import foxglove
from foxglove import Channel, Schema
from foxglove.websocket import ChannelView, Client, ServerListener
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray, String
from visualization_msgs.msg import MarkerArray

from .cpus import pin_threads
from .foxglove_view_params import all_params, DESCRIPTION, NODE_NAME, PARAMS
from .messages import BadMessage
from .params import declare_params
from .qos import REPORT_QOS
from .reports import decode_json, LEARNING_CURVE_SCHEMA, learning_curve_point
from .runtime import BadInputLog, run_node
from ..bag.writer import message_definition
from ..core.config import ConfigError

# What a latched topic's late subscriber needs: the publisher's last sample (the sampled
# observations are published that way too).
LATCHED_IN_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)

def ros_schema(type_name: str) -> Schema:
    """A ``ros2msg`` schema with the type's full definition (what rosbag2 writes)."""
    return Schema(name=type_name, encoding='ros2msg',
                  data=message_definition(type_name).encode('utf-8'))


class _Replay(ServerListener):
    """On a client's subscription: re-send what a late viewer would otherwise miss."""

    def __init__(self, view: FoxgloveView) -> None:
        self.view = view

    # The server may call on_subscribe before the new subscription receives what is logged (a
    # client then got none of the backlog, seen about once in five runs on a loaded machine):
    # the backlog is sent at once and again a moment later. Clients tell messages apart by their
    # content (episode numbers, the latched samples are the same message).
    AGAIN_AFTER_S = 0.5

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.view.replay(channel.id)
        again = threading.Timer(self.AGAIN_AFTER_S, self.view.replay, args=(channel.id,))
        again.daemon = True
        again.start()


class FoxgloveView(Node):
    """The bridge node; ``done`` never completes (it serves until stopped)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.done = Future()
        prm = self.prm = declare_params(self, PARAMS)
        self.cpus = pin_threads(prm['cpus'])
        self._set_rate(prm['observation_rate'])
        self.add_post_set_parameters_callback(self._apply_params)
        self.fox = foxglove.Context()
        self.lock = threading.Lock()  # the executor's callbacks against the server's thread
        self.latched: dict[int, bytes] = {}  # channel id -> the last message
        self.curve: list[bytes] = []  # the learning curve so far, encoded
        self.counts = {'observations_sent': 0, 'episodes': 0, 'replays': 0}
        self.bad = BadInputLog(self.get_logger())
        self.t_obs = 0.0
        self.last_episode: int | None = None
        try:
            self.server = foxglove.start_server(
                name='prospective_repair', host=prm['host'], port=prm['port'],
                server_listener=_Replay(self), context=self.fox)
        except RuntimeError as exc:  # foxglove's FoxgloveError: bind failed, bad address
            raise ConfigError(f'parameters host/port: cannot serve on {prm["host"]}:'
                              f'{prm["port"]}: {exc}') from None
        self.channels: dict[int, Channel] = {}
        self.subs = []
        for param, type_name, msg_type, qos, latched in (
                ('map_topic', 'nav_msgs/msg/OccupancyGrid', OccupancyGrid, LATCHED_IN_QOS, True),
                ('markers_topic', 'visualization_msgs/msg/MarkerArray', MarkerArray,
                 LATCHED_IN_QOS, True),
                ('policy_topic', 'visualization_msgs/msg/MarkerArray', MarkerArray,
                 LATCHED_IN_QOS, True),
                ('status_topic', 'std_msgs/msg/String', String, LATCHED_IN_QOS, True),
                ('observation_topic', 'std_msgs/msg/Float64MultiArray', Float64MultiArray,
                 LATCHED_IN_QOS, False)):
            self._forward(prm[param], type_name, msg_type, qos, latched,
                          prm['observation_channel'] if param == 'observation_topic' else None)
        self.curve_channel = Channel(
            self.resolve_topic_name(prm['learning_curve_channel']),
            schema=LEARNING_CURVE_SCHEMA, context=self.fox)
        self.channels[self.curve_channel.id()] = self.curve_channel
        self.subs.append(self.create_subscription(String, prm['stats_topic'], self._on_stats,
                                                  REPORT_QOS))
        self.get_logger().info(
            f'serving the Foxglove WebSocket protocol on ws://{prm["host"]}:{self.server.port}'
            f' (channels: {", ".join(sorted(c.topic() for c in self.channels.values()))}); '
            'in Foxglove: Open connection > Foxglove WebSocket, then import '
            'config/foxglove_layout.json')

    # -- forwarding ---------------------------------------------------------------------------
    def _forward(self, topic: str, type_name: str, msg_type: type, qos: QoSProfile,
                 latched: bool, channel_name: str | None = None) -> None:
        """Subscribe to ``topic`` as raw bytes and log them on a Foxglove channel of the same
        type, named as the topic (or ``channel_name``)."""
        name = self.resolve_topic_name(channel_name or topic)
        channel = Channel(name, schema=ros_schema(type_name), message_encoding='cdr',
                          context=self.fox)
        self.channels[channel.id()] = channel
        cid = channel.id()
        if latched:
            def on_message(msg: bytes) -> None:
                with self.lock:
                    self.latched[cid] = msg
                    channel.log(msg)
        else:
            def on_message(msg: bytes) -> None:
                if self.obs_period is None:
                    return
                now = time.monotonic()
                if now - self.t_obs < self.obs_period:
                    return
                self.t_obs = now
                self.counts['observations_sent'] += 1
                channel.log(msg)
        self.subs.append(self.create_subscription(msg_type, topic, on_message, qos, raw=True))

    def _on_stats(self, msg: String) -> None:
        try:
            point = learning_curve_point(decode_json(msg))
        except BadMessage as exc:
            self.bad('episode_stats', str(exc))
            return
        if point['episode'] == self.last_episode:
            return  # the simulator re-sent the statistics of an episode (its resend_timeout)
        self.last_episode = point['episode']
        data = json.dumps(point, allow_nan=False).encode('utf-8')
        with self.lock:
            self.counts['episodes'] += 1
            self.curve.append(data)
            self.curve_channel.log(data)

    def replay(self, channel_id: int) -> None:
        """A client subscribed: send it the latched message, or the learning curve so far.
        (The server has no per-client send, so clients already subscribed get these again;
        they are the same messages.)"""
        with self.lock:
            channel = self.channels.get(channel_id)
            if channel is None:
                return
            if channel is self.curve_channel:
                backlog = list(self.curve)
            else:
                backlog = [self.latched[channel_id]] if channel_id in self.latched else []
            for data in backlog:
                channel.log(data)
            self.counts['replays'] += len(backlog)

    # -- parameters ---------------------------------------------------------------------------
    def _set_rate(self, rate: float) -> None:
        self.obs_period = 1.0 / rate if rate > 0 else None

    def _apply_params(self, changed: list[Parameter]) -> None:
        for p in changed:
            if p.name == 'observation_rate':
                self._set_rate(float(p.value))

    def close(self) -> None:
        server = getattr(self, 'server', None)
        if server is not None:
            server.stop()
            # stderr, not the ROS log: after a SIGTERM the context is shut down already.
            print(f'[foxglove_view] stopped: {self.counts["observations_sent"]} observations '
                  f'and {self.counts["episodes"]} episodes forwarded, '
                  f'{self.counts["replays"]} messages re-sent to new subscribers',
                  file=sys.stderr)


def main(args: list[str] | None = None) -> int:
    return run_node(args, NODE_NAME, DESCRIPTION, all_params, FoxgloveView,
                    (ConfigError,))


if __name__ == '__main__':
    raise SystemExit(main())
