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
If the learner stops answering, the last observation is re-sent every ``resend_timeout``
seconds (the learner answers a repeat with its cached action); if the teacher's command does not
come, the last ``episode_stats`` is re-sent. Both waits are logged.

The lock step itself (sequence numbers, repeats, the command queue) is
``sim_session.SimSession``; this node gives it what arrives and publishes what it returns.
With ``compiled_steps`` (the default), the steps that do not end an episode are made by
``sim_lane.WorldStepLane``, one compiled call from the action's bytes to the observation's, with
the same checks and results as the Python path, which takes the world back for everything else.

With ``state_file`` set, the simulator keeps its place in that small file (``SimState``: the
``seq`` and episode of the observation it is about to publish, and whether that episode's
statistics are out), written through a shared memory map before each observation goes out, so
it survives a SIGKILL at any moment. Started again with ``resume:=true``, it goes on from there:
the next observation is ``seq + 1`` (the run's sequence has no gap and no repeat) and the
episode that was cut restarts from step 0 with its command, which the teacher's latched history
still holds. The cut episode's steps are repeated; ``sim.json: resumed`` says which.
"""

from __future__ import annotations

import os
import time

from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray, Int32MultiArray, String
from visualization_msgs.msg import MarkerArray

from .cpus import CPUS_PARAM, pin_threads
from .messages import observation_fields
from .params import (declare_learning_config, declare_params, LEARNING_CONFIG_PARAM,
                     learning_params, load_base_learning_config, Param)
from .qos import (LATCHED_QOS, LOCKSTEP_DEPTH, LOCKSTEP_DEPTH_PARAM_DOC, lockstep_pub_qos,
                  LOCKSTEP_QOS, REPORT_QOS)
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

NODE_NAME = 'gridworld_sim'
DESCRIPTION = ('The grid-world simulator: publishes percepts on observation, one per action, '
               'and applies the curriculum command at each episode start.')

PARAMS = [
    Param('map_file', '', "map text file; '' = the shipped paper map"),
    Param('curriculum_file', '',
          "curriculum YAML; names the stages and bounds a command's stage index; '' = any "
          'stage index >= 0 is accepted'),
    Param('seed', 0, 'root seed; the indicator layout is its trial stream LAYOUT', 0, None),
    Param('trial', 0, 'trial index of the seed streams', 0, None),
    Param('wait_for_command', True,
          'true: each episode waits for its command (the teacher); false: episodes start with '
          'the last command, at first all doors open'),
    Param('buttons_live', False, 'whether buttons work before any command (wait_for_command '
          'false)'),
    Param('resend_timeout', 1.0, 'seconds without an answer before the last observation (or '
          'episode_stats) is re-sent', 0.01, None, read_only=False),
    Param('marker_rate', 10.0, 'world_markers per second at most (0 = never)', 0.0, None,
          read_only=False),
    Param('observation_sample_rate', 10.0, 'copies of the observation on '
          'observation_sample_topic per second at most (0 = never): for viewers such as '
          'foxglove_view, which then need not read the lock step', 0.0, None, read_only=False),
    Param('log_period', 10.0, 'seconds between progress lines (0 = none)', 0.0, None,
          read_only=False),
    Param('stop_after_steps', 0, 'exit after this many agent steps (0 = never; for benches)',
          0, None),
    Param('out_dir', '', "folder for sim.json (counters, speed) at exit; '' = none"),
    Param('frame_id', 'map', 'frame of the map and the markers'),
    Param('observation_topic', 'observation', 'percepts out (Float64MultiArray)'),
    Param('action_topic', 'action', 'actions in (Int32MultiArray)'),
    Param('command_topic', 'command', 'curriculum commands in (Int32MultiArray)'),
    Param('stats_topic', 'episode_stats', 'per-episode statistics out (String, JSON)'),
    Param('map_topic', 'map', 'the map out (OccupancyGrid, latched)'),
    Param('markers_topic', 'world_markers', 'doors, buttons, robot out (MarkerArray)'),
    Param('observation_sample_topic', 'observation_sampled',
          'observations out, at most observation_sample_rate a second (Float64MultiArray)'),
    Param('compiled_steps', True, 'make the world steps that do not end an episode in one '
          'compiled call (sim_lane): the same results, a fraction of the CPU; false = the '
          'Python path for every step'),
    Param('lockstep_depth', LOCKSTEP_DEPTH, LOCKSTEP_DEPTH_PARAM_DOC, 1, 10 ** 7),
    Param('wait_for_subscriber', '', "a node (e.g. recorder_tap, the recorder's) that must "
          'subscribe to observation and episode_stats before the first observation goes out, '
          "so that it misses none (run_stack.sh sets it when it records); '' = no wait"),
    Param('state_file', '', "file where the simulator keeps its place (seq, episode) for a "
          "restart with resume; '' = none"),
    Param('resume', False, 'go on from state_file: the next seq, the cut episode restarted '
          'from step 0 with its command (refuse to start if the file is unusable)'),
    CPUS_PARAM,
]
WORLD_SECTIONS = ('world',)


def all_params() -> list[Param]:
    base = load_base_learning_config('')
    return [*PARAMS, LEARNING_CONFIG_PARAM, *learning_params(base, WORLD_SECTIONS)]


class GridworldSim(Node):
    """The simulator node: parameters, topics and timers around a ``SimSession``. ``done``
    completes when ``stop_after_steps`` is reached."""

    def __init__(self, **kwargs):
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
        self.resumed: dict | None = None
        if prm['resume']:
            if not prm['state_file']:
                raise ConfigError('resume is true but state_file is empty')
            r = self.resumed = {'state_file': prm['state_file'],
                                **self.session.resume(*SimState.read(prm['state_file']))}
        self.sim_state: SimState | None = None
        if prm['state_file']:
            try:
                self.sim_state = SimState(prm['state_file'])
            except OSError as exc:
                raise ConfigError(f'state_file {prm["state_file"]}: {exc.strerror}') from None
            self.sim_state.start()
        self.t_waiting_log = 0.0
        self.t_log, self.log_steps = time.monotonic(), 0
        self.t_markers = self.t_sample = 0.0
        if self.resumed is not None:
            self.get_logger().warning(
                f'resumed from {r["state_file"]}: the last observation was seq {r["last_seq"]}; '
                f'episode {r["episode"]} starts '
                + ('again from step 0 (it was cut)' if r['cut_episode'] else 'next')
                + f', at seq {r["last_seq"] + 1}')
        self.map_pub.publish(occupancy_grid(self.gmap, prm['frame_id'],
                                            self.get_clock().now().to_msg()))
        self.timer = self.create_timer(0.05, self._tick)
        self.get_logger().info(
            f'map {self.gmap.name} ({self.gmap.width} x {self.gmap.height}, doors '
            f'{",".join(self.gmap.door_labels) or "none"}), seed {prm["seed"]} trial '
            f'{prm["trial"]}, step cap {self.cfg.world.step_cap}; waiting for a learner on '
            f'{self.obs_pub.topic_name!r}')

    def _apply_params(self, changed) -> None:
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
