"""``gridworld_sim``: the grid world as a ROS 2 node, in lock step with the learner.

It owns the world (``core.world.GridWorld``) and its hidden state, and publishes only percepts
on ``observation``: one for each ``action`` it receives, plus one at each episode start. Each
episode starts with the doors of the curriculum ``command`` addressed to it (the teacher sends
one per episode; ``send_command`` sends one by hand). After an episode it publishes its
``episode_stats``. The map is published once (latched) as ``nav_msgs/OccupancyGrid`` and the
doors, buttons and robot as ``visualization_msgs/MarkerArray``, for RViz or Foxglove; a copy of
the observation goes to ``observation_sampled`` at most ``observation_sample_rate`` times a
second, so that a viewer (``foxglove_view``) never adds a reader to the lock step.

The indicator layout comes from the trial's layout stream (``seeding.LAYOUT``), exactly as in
``core.prospective.run_prospective_trial``, so a run with the same seed is the same run.

The lock step itself (sequence numbers, repeats, the re-sent observation or statistics after
``resend_timeout``, the command queue, the compiled lane of ``compiled_steps``, the place kept
in ``state_file`` for ``resume:=true``) is ``sim_session.SimSession``; this node gives it what
arrives, publishes what it returns and logs the waits. Parameters: ``gridworld_sim_params``.
"""

from __future__ import annotations

import os
import time
from typing import Any

from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray, Int32MultiArray, String
from visualization_msgs.msg import MarkerArray

from .cpus import pin_threads
from .gridworld_sim_params import all_params, DESCRIPTION, NODE_NAME, PARAMS, WORLD_SECTIONS
from .messages import observation_fields
from .params import declare_learning_config, declare_params
from .qos import LATCHED_QOS, lockstep_pub_qos, LOCKSTEP_QOS, REPORT_QOS
from .reports import json_msg, write_json
from .runtime import BadInputLog, run_node, SubscriberWait, wait_acked
from .sim_lane import warm_up
from .sim_session import RUNNING, SimSession, SimState, STOPPED, WAITING_PEERS
from .wire import WireFormat
from .world_markers import occupancy_grid, world_markers
from ..core import paths
from ..core.config import ConfigError
from ..core.curriculum import load_curriculum
from ..core.gridmap import GridMap, load_map, MapError
from ..core.seeding import LAYOUT, stream
from ..core.world import draw_indicators, GridWorld

class GridworldSim(Node):
    """The simulator node: parameters, topics and timers around a ``SimSession``. ``done``
    completes when ``stop_after_steps`` is reached."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.done = Future()
        prm = self.prm = declare_params(self, PARAMS)
        self.cpus = pin_threads(prm['cpus'])
        self.cfg = declare_learning_config(self, WORLD_SECTIONS)
        self.gmap: GridMap = load_map(prm['map_file'] or paths.default_map())
        stage_names = None
        if prm['curriculum_file']:
            stage_names = [s.name for s in load_curriculum(prm['curriculum_file'],
                                                           self.gmap).stages]
        indicators = draw_indicators(self.gmap, stream(prm['seed'], prm['trial'], LAYOUT),
                                     self.cfg.world.indicators_per_cell)
        self.world = GridWorld(self.gmap, indicators, self.cfg.world)
        self.resend_timeout = prm['resend_timeout']
        self.marker_period = 1.0 / prm['marker_rate'] if prm['marker_rate'] > 0 else None
        self.sample_period = (1.0 / prm['observation_sample_rate']
                              if prm['observation_sample_rate'] > 0 else None)
        self.log_period = prm['log_period']
        self.add_post_set_parameters_callback(self._apply_params)
        # Observations go out serialized by hand and actions come in as raw bytes (see
        # wire.WireFormat): the same standard messages, at about half the CPU per step.
        obs_wire = WireFormat(Float64MultiArray, observation_fields(self.world.n_indicators))
        self.obs_at = len(obs_wire.prefix)  # where an observation's values start
        if prm['compiled_steps']:
            warm_up()
        self.bad = BadInputLog(self.get_logger())
        self.session = SimSession(self.world, obs_wire, self.get_logger(), self.bad,
                                  stage_names=stage_names,
                                  wait_for_command=prm['wait_for_command'],
                                  buttons_live=prm['buttons_live'],
                                  compiled=prm['compiled_steps'])
        self.stop_at = prm['stop_after_steps'] or float('inf')
        self.obs_pub = self.create_publisher(Float64MultiArray, prm['observation_topic'],
                                             lockstep_pub_qos(prm['lockstep_depth']))
        self.stats_pub = self.create_publisher(String, prm['stats_topic'], REPORT_QOS)
        self.map_pub = self.create_publisher(OccupancyGrid, prm['map_topic'], LATCHED_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, prm['markers_topic'], LATCHED_QOS)
        self.sample_pub = self.create_publisher(Float64MultiArray,
                                                prm['observation_sample_topic'], LATCHED_QOS)
        self.action_sub = self.create_subscription(Int32MultiArray, prm['action_topic'],
                                                   self._on_action, LOCKSTEP_QOS, raw=True)
        self.command_sub = self.create_subscription(Int32MultiArray, prm['command_topic'],
                                                    self._on_command, LATCHED_QOS)
        self.subscriber_wait = SubscriberWait(self, prm['wait_for_subscriber'],
                                              (self.obs_pub, self.stats_pub))
        self.sim_state, self.resumed = SimState.open(prm['state_file'], prm['resume'],
                                                     self.session)
        self.t_waiting_log = 0.0
        self.t_log, self.log_steps = time.monotonic(), 0
        self.t_markers = self.t_sample = 0.0
        self.map_pub.publish(occupancy_grid(self.gmap, prm['frame_id'],
                                            self.get_clock().now().to_msg()))
        self.timer = self.create_timer(0.05, self._tick)
        self.get_logger().info(
            f'map {self.gmap.name} ({self.gmap.width} x {self.gmap.height}, doors '
            f'{",".join(self.gmap.door_labels) or "none"}), seed {prm["seed"]} trial '
            f'{prm["trial"]}, step cap {self.cfg.world.step_cap}; waiting for a learner on '
            f'{self.obs_pub.topic_name!r}')

    def _apply_params(self, changed: list[Parameter]) -> None:
        for p in changed:
            if p.name == 'resend_timeout':
                self.resend_timeout = float(p.value)
            elif p.name == 'marker_rate':
                self.marker_period = 1.0 / p.value if p.value > 0 else None
            elif p.name == 'observation_sample_rate':
                self.sample_period = 1.0 / p.value if p.value > 0 else None
            elif p.name == 'log_period':
                self.log_period = float(p.value)

    # -- the lock step (SimSession) -------------------------------------------------------------
    def _send(self, out: list) -> None:
        """Publish what the session returned, in order: observations (each noted in the state
        file first) and episode statistics (noted as out after they are published)."""
        for m in out:
            if m.__class__ is bytes:
                if self.sim_state is not None:
                    self.sim_state.note(m, self.obs_at)
                self.obs_pub.publish(m)
                now = time.monotonic()
                if self.sample_period is not None and now - self.t_sample >= self.sample_period:
                    self.t_sample = now
                    self.sample_pub.publish(m)
            else:
                self.stats_pub.publish(json_msg(m))
                if self.sim_state is not None:
                    self.sim_state.stats_out()
        if out:
            self._publish_markers()
        if self.session.to_arm:
            self.session.arm()

    def _on_action(self, msg: bytes) -> None:
        out = self.session.on_action(msg)
        self._send(out)
        if out and self.session.counts['steps'] >= self.stop_at:
            self._check_stop()

    def _on_command(self, msg: Int32MultiArray) -> None:
        self._send(self.session.on_command(msg))

    def _check_stop(self) -> None:
        if self.session.state == STOPPED:
            return
        self.session.stop()
        self.get_logger().info(f'{self.session.counts["steps"]} steps done (stop_after_steps); '
                               'stopping')
        if not self.done.done():
            self.done.set_result(True)

    # -- housekeeping: peers, resends, progress -----------------------------------------------
    def _tick(self) -> None:
        now = time.monotonic()
        s = self.session
        if s.state == WAITING_PEERS:
            if self.obs_pub.get_subscription_count() > 0 \
                    and self.action_sub.get_publisher_count() > 0 \
                    and self.subscriber_wait.ready():
                self.get_logger().info('learner connected; starting')
                self._send(s.peers_ready())
            elif now - self.t_waiting_log > 5.0:
                self.t_waiting_log = now
                self.get_logger().info(f'waiting for a learner (subscriber on '
                                       f'{self.obs_pub.topic_name!r}, publisher on '
                                       f'{self.action_sub.topic_name!r})'
                                       + (f' and {self.prm["wait_for_subscriber"]}'
                                          if self.prm['wait_for_subscriber'] else ''))
        else:
            waited = now - s.t_sent
            out = s.resend(now, self.resend_timeout)
            if out is not None and now - self.t_waiting_log > 5.0:
                self.t_waiting_log = now
                self._log_wait(s.state == RUNNING, waited)
            for m in out or ():  # as sent before: no sample, no markers, no state to note
                if m.__class__ is bytes:
                    self.obs_pub.publish(m)
                else:
                    self.stats_pub.publish(json_msg(m))
        if self.log_period and now - self.t_log >= self.log_period:
            n = s.counts['steps']
            rate = (n - self.log_steps) / (now - self.t_log)
            self.t_log, self.log_steps = now, n
            if s.state != WAITING_PEERS:
                self.get_logger().info(f'episode {s.next_episode - 1}, stage '
                                       f'{s.stage_name(s.current.stage)}: {n} steps, '
                                       f'{rate:.0f} steps/s')

    def _log_wait(self, running: bool, waited: float) -> None:
        if running:
            gone = self.obs_pub.get_subscription_count() == 0
            self.get_logger().warning(
                f'no action for observation seq {self.session.seq} for {waited:.1f} s'
                f'{" (no learner subscribed)" if gone else ""}; waiting, re-sending it')
        else:
            self.get_logger().warning(
                f'waiting for the command for episode {self.session.next_episode} on '
                f'{self.command_sub.topic_name!r} ({self.command_sub.get_publisher_count()} '
                'publishers)')

    def _publish_markers(self) -> None:
        """The whole marker set, at most ``marker_rate`` times a second (about 1.3 ms each
        here): a viewer sees the world as it is at that rate, a late joiner gets all of it."""
        if self.marker_period is None:
            return
        now = time.monotonic()
        if now - self.t_markers < self.marker_period:
            return
        self.session.settle()
        self.t_markers = now
        s = self.session
        self.marker_pub.publish(world_markers(
            self.gmap, self.world.hidden_state(), s.stage_name(s.current.stage),
            self.prm['frame_id'], self.get_clock().now().to_msg()))

    # -- end of run ---------------------------------------------------------------------------
    def report(self) -> dict:
        """Counters and speed, for sim.json and the benches."""
        speed = self.session.speed()
        return {'node': NODE_NAME, 'map': self.gmap.name, 'seed': self.prm['seed'],
                'trial': self.prm['trial'], 'step_cap': self.cfg.world.step_cap,
                **self.session.counts, 'bad_messages': dict(self.bad.counts), **speed,
                'resumed': self.resumed}

    def close(self) -> None:
        wait_acked(self, (self.obs_pub, self.stats_pub))
        if self.sim_state is not None:
            self.sim_state.close()
        out = self.prm['out_dir']
        if out:
            os.makedirs(out, exist_ok=True)
            write_json(os.path.join(out, 'sim.json'), self.report())


def main(args: list[str] | None = None) -> int:
    return run_node(args, NODE_NAME, DESCRIPTION, all_params, GridworldSim,
                    (ConfigError, MapError))


if __name__ == '__main__':
    raise SystemExit(main())
