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

import mmap
import os
import struct
import time

from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray, Int32MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from .cpus import CPUS_PARAM, pin_threads
from .markers import cell_point, color
from .messages import BadMessage, Command, decode_command, observation_fields, observation_values
from .params import (declare_learning_config, declare_params, LEARNING_CONFIG_PARAM,
                     learning_params, load_base_learning_config, Param)
from .qos import (LATCHED_QOS, LOCKSTEP_DEPTH, LOCKSTEP_DEPTH_PARAM_DOC, lockstep_pub_qos,
                  LOCKSTEP_QOS, REPORT_QOS)
from .reports import json_msg, write_json
from .runtime import BadInputLog, run_node, SubscriberWait, wait_acked
from std_msgs.msg import String
from .wire import ActionReader, WireFormat
from .sim_lane import warm_up, WorldStepLane
from ..core import paths
from ..core.config import ConfigError
from ..core.curriculum import load_curriculum
from ..core.gridmap import BUTTON_CHARS, GridMap, load_map, MapError
from ..core.seeding import LAYOUT, stream
from ..core.world import draw_indicators, GridWorld, Percept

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

class SimState:
    """The simulator's place in a run, in a 32-byte file mapped into memory: a magic, then as
    float64 the ``seq`` and ``episode`` of the latest observation (copied from its bytes before
    it is published) and 1.0 once that episode's statistics are published. Each write is a
    store into the shared mapping, which the kernel keeps when the process is killed."""

    MAGIC = b'PRSIMST1'
    SIZE = 32

    def __init__(self, path: str):
        self.path = path
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            if os.fstat(fd).st_size != self.SIZE:
                os.ftruncate(fd, self.SIZE)
            self.mm = mmap.mmap(fd, self.SIZE)
        finally:
            os.close(fd)

    @classmethod
    def read(cls, path: str) -> tuple[int, int, bool]:
        """``(seq, episode, stats_out)`` of a state file; ConfigError naming what is wrong."""
        try:
            with open(path, 'rb') as fh:
                blob = fh.read(cls.SIZE + 1)
        except FileNotFoundError:
            raise ConfigError(f'state_file {path}: no such file, nothing to resume') from None
        except OSError as exc:
            raise ConfigError(f'state_file {path}: cannot read it ({exc.strerror})') from None
        if len(blob) != cls.SIZE or not blob.startswith(cls.MAGIC):
            raise ConfigError(f'state_file {path}: not a simulator state file ({len(blob)} '
                              f'bytes, expected {cls.SIZE} starting with {cls.MAGIC!r})')
        seq, episode, out = struct.unpack_from('<3d', blob, 8)
        if not (seq >= 0 and episode >= 0 and seq == int(seq) and episode == int(episode)
                and out in (0.0, 1.0)):
            raise ConfigError(f'state_file {path}: damaged (seq {seq}, episode {episode}, '
                              f'stats flag {out})')
        return int(seq), int(episode), out == 1.0

    def start(self) -> None:
        self.mm[0:8] = self.MAGIC

    def note(self, obs: bytes, at: int) -> None:
        """The observation about to go out: its seq and episode, as its own bytes."""
        self.mm[8:24] = obs[at:at + 16]
        self.mm[24:32] = b'\0' * 8

    def stats_out(self) -> None:
        self.mm[24:32] = struct.pack('<d', 1.0)

    def close(self) -> None:
        self.mm.close()


WAITING_PEERS, WAITING_COMMAND, RUNNING, STOPPED = 'waiting_peers', 'waiting_command', \
    'running', 'stopped'


def all_params() -> list[Param]:
    base = load_base_learning_config('')
    return [*PARAMS, LEARNING_CONFIG_PARAM, *learning_params(base, WORLD_SECTIONS)]


class GridworldSim(Node):
    """The simulator node. ``done`` completes when ``stop_after_steps`` is reached."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.done = Future()
        prm = declare_params(self, PARAMS)
        self.cpus = pin_threads(prm['cpus'])
        self.cfg = declare_learning_config(self, WORLD_SECTIONS)
        self.prm = prm
        self.gmap: GridMap = load_map(prm['map_file'] or paths.default_map())
        self.stage_names: list[str] | None = None
        if prm['curriculum_file']:
            cur = load_curriculum(prm['curriculum_file'], self.gmap)
            self.stage_names = [s.name for s in cur.stages]
        indicators = draw_indicators(self.gmap, stream(prm['seed'], prm['trial'], LAYOUT),
                                     self.cfg.world.indicators_per_cell)
        self.world = GridWorld(self.gmap, indicators, self.cfg.world)
        self.n_indicators = self.world.n_indicators
        self.resend_timeout = prm['resend_timeout']
        self.marker_period = 1.0 / prm['marker_rate'] if prm['marker_rate'] > 0 else None
        self.sample_period = (1.0 / prm['observation_sample_rate']
                              if prm['observation_sample_rate'] > 0 else None)
        self.log_period = prm['log_period']
        self.add_post_set_parameters_callback(self._apply_params)

        # Observations go out serialized by hand and actions come in as raw bytes (see
        # WireFormat): the same standard messages, at about half the CPU per step.
        self.obs_wire = WireFormat(Float64MultiArray,
                                   observation_fields(self.n_indicators))
        self.obs_bytes = b''
        self.read_action = ActionReader(self.gmap.width, self.gmap.height,
                                        self.n_indicators)
        self.lane: WorldStepLane | None = None
        if prm['compiled_steps']:
            warm_up()
            self.lane = WorldStepLane(self.world, self.obs_wire)
        self.step_reward = self.cfg.world.step_reward
        self.stop_at = prm['stop_after_steps'] or float('inf')
        self.obs_pub = self.create_publisher(Float64MultiArray, prm['observation_topic'],
                                             lockstep_pub_qos(prm['lockstep_depth']))
        self.stats_pub = self.create_publisher(String, prm['stats_topic'],
                                               REPORT_QOS)
        self.map_pub = self.create_publisher(OccupancyGrid, prm['map_topic'], LATCHED_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, prm['markers_topic'],
                                                LATCHED_QOS)
        self.sample_pub = self.create_publisher(Float64MultiArray,
                                                prm['observation_sample_topic'],
                                                LATCHED_QOS)
        self.action_sub = self.create_subscription(Int32MultiArray, prm['action_topic'],
                                                   self._on_action, LOCKSTEP_QOS,
                                                   raw=True)
        self.command_sub = self.create_subscription(Int32MultiArray, prm['command_topic'],
                                                    self._on_command, LATCHED_QOS)
        self.bad = BadInputLog(self.get_logger())
        self.subscriber_wait = SubscriberWait(self, prm['wait_for_subscriber'],
                                              (self.obs_pub, self.stats_pub))

        self.state = WAITING_PEERS
        self.seq = -1  # sequence number of the last observation published
        self.next_episode = 0
        self.resumed: dict | None = None
        if prm['resume']:
            if not prm['state_file']:
                raise ConfigError('resume is true but state_file is empty')
            seq, episode, out = SimState.read(prm['state_file'])
            self.seq = seq
            self.next_episode = episode + 1 if out else episode
            self.world.hidden_state().episode = self.next_episode - 1  # reset() counts on
            self.resumed = {'state_file': prm['state_file'], 'last_seq': seq,
                            'episode': self.next_episode, 'cut_episode': not out}
        self.obs_at = len(self.obs_wire.prefix)  # where an observation's values start
        self.sim_state: SimState | None = None
        if prm['state_file']:
            try:
                self.sim_state = SimState(prm['state_file'])
            except OSError as exc:
                raise ConfigError(f'state_file {prm["state_file"]}: {exc.strerror}') from None
            self.sim_state.start()
        self.pending: dict[int, Command] = {}  # teacher commands by episode
        self.hand: Command | None = None  # the latest episode -1 command not yet applied
        self.current = Command(-1, 0, prm['buttons_live'], 0, ())  # applied at the last start
        self.ret = 0.0
        self.ep_first_seq = 0
        self.ep_t0 = 0.0
        self.last_stats_msg = None
        self.t_sent = time.monotonic()
        self.t_waiting_log = 0.0
        self.counts = {'actions': 0, 'steps': 0, 'episodes': 0, 'commands': 0,
                       'duplicate_actions': 0, 'stale_commands': 0, 'resent_observations': 0,
                       'resent_stats': 0, 'compiled_steps': 0}
        self.t_first_step: float | None = None
        self.t_last_step = 0.0
        # steps, time, process CPU, this thread's CPU at warm-up (step 1,000)
        self.t_warm: tuple[int, float, float, float] | None = None
        self.t_log, self.log_steps = time.monotonic(), 0
        self.t_markers = self.t_sample = 0.0
        if self.resumed is not None:
            r = self.resumed
            self.get_logger().warning(
                f'resumed from {r["state_file"]}: the last observation was seq {r["last_seq"]}; '
                f'episode {r["episode"]} starts '
                + ('again from step 0 (it was cut)' if r['cut_episode'] else 'next')
                + f', at seq {r["last_seq"] + 1}')
        self.map_pub.publish(self._occupancy_grid())
        self.timer = self.create_timer(0.05, self._tick)
        self.get_logger().info(
            f'map {self.gmap.name} ({self.gmap.width} x {self.gmap.height}, doors '
            f'{",".join(self.gmap.door_labels) or "none"}), seed {prm["seed"]} trial '
            f'{prm["trial"]}, step cap {self.cfg.world.step_cap}; waiting for a learner on '
            f'{self.obs_pub.topic_name!r}')

    # -- parameters ---------------------------------------------------------------------------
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

    # -- episodes -----------------------------------------------------------------------------
    def _try_start_episode(self) -> None:
        """Start the next episode if its command is here (or no command is needed)."""
        e = self.next_episode
        cmd = self.pending.pop(e, None)
        if self.hand is not None:  # a command by hand wins at the next start
            cmd, self.hand = self.hand, None
        if cmd is None:
            if self.prm['wait_for_command']:
                if self.state != WAITING_COMMAND:
                    self.state = WAITING_COMMAND
                    self.t_sent = time.monotonic()
                return
            cmd = self.current
        self.current = cmd
        p = self.world.reset(cmd.closed_mask, cmd.buttons_live)
        self.next_episode = p.episode + 1
        self.ret = 0.0
        self.ep_t0 = time.monotonic()
        self.state = RUNNING
        self._publish_observation(p)
        self.ep_first_seq = self.seq
        self._publish_markers()
        if self.lane is not None:
            self.lane.arm(self.seq, cmd.stage)

    def _publish_observation(self, p: Percept) -> None:
        self.seq += 1
        self.obs_bytes = self.obs_wire.encode(observation_values(
            self.seq, self.current.stage, self.gmap.width, self.gmap.height, p))
        now = self.t_sent = time.monotonic()
        if self.sim_state is not None:
            self.sim_state.note(self.obs_bytes, self.obs_at)
        self.obs_pub.publish(self.obs_bytes)
        if self.sample_period is not None and now - self.t_sample >= self.sample_period:
            self.t_sample = now
            self.sample_pub.publish(self.obs_bytes)

    def _on_action(self, msg: bytes) -> None:
        self.counts['actions'] += 1
        lane = self.lane
        if lane is not None and lane.armed:
            out = lane.step(msg)
            if out is not None:  # a step within the episode, made by the lane
                now = time.monotonic()
                if self.t_first_step is None:
                    self.t_first_step = now
                self.t_last_step = self.t_sent = now
                self.ret += self.step_reward
                n = self.counts['steps'] = self.counts['steps'] + 1
                self.counts['compiled_steps'] += 1
                if n == 1000:
                    self.t_warm = (n, now, time.process_time(), time.thread_time())
                self.obs_bytes = out
                if self.sim_state is not None:
                    self.sim_state.note(out, self.obs_at)
                self.obs_pub.publish(out)
                if self.sample_period is not None and now - self.t_sample >= self.sample_period:
                    self.t_sample = now
                    self.sample_pub.publish(out)
                if self.marker_period is not None and now - self.t_markers >= self.marker_period:
                    self._publish_markers()  # reads the world: takes it back from the lane
                if n >= self.stop_at:
                    self._check_stop(n)
                return
            self.settle()
        try:
            a = self.read_action(msg)
        except BadMessage as exc:
            self.bad('action', str(exc))
            return
        if self.state != RUNNING or a.seq < self.seq:
            self.counts['duplicate_actions'] += 1  # an answer to a re-sent observation
            return
        if a.seq > self.seq:
            self.bad('action', f'answers observation seq {a.seq}, but the last one sent is '
                     f'seq {self.seq}')
            return
        h = self.world.hidden_state()
        if a.episode != h.episode or a.step != h.step:
            self.bad('action', f'is for episode {a.episode} step {a.step}, but the world is at '
                     f'episode {h.episode} step {h.step}')
            return
        p = self.world.step(a.action, a.watch)
        now = time.monotonic()
        if self.t_first_step is None:
            self.t_first_step = now
        self.t_last_step = now
        self.ret += p.reward
        n = self.counts['steps'] = self.counts['steps'] + 1
        if n == 1000:
            self.t_warm = (n, now, time.process_time(), time.thread_time())
        self._publish_observation(p)
        self._publish_markers()
        if p.episode_end:
            self._end_episode(p)
        elif lane is not None:
            lane.arm(self.seq, self.current.stage)
        self._check_stop(n)

    def settle(self) -> None:
        """Bring the world and ``seq`` up to date (the lane's steps), before reading them."""
        if self.lane is not None and self.lane.armed:
            self.seq = self.lane.take_back()

    def _check_stop(self, n: int) -> None:
        stop = self.prm['stop_after_steps']
        if stop and n >= stop:
            self.settle()
            self.state = STOPPED
            self.get_logger().info(f'{n} steps done (stop_after_steps); stopping')
            if not self.done.done():
                self.done.set_result(True)

    def _end_episode(self, p: Percept) -> None:
        self.counts['episodes'] += 1
        wall = time.monotonic() - self.ep_t0
        cmd = self.current
        stats = {
            'episode': p.episode, 'stage': cmd.stage, 'steps': p.step, 'reward': self.ret,
            'success': p.reached_goal, 'capped': not p.reached_goal,
            'closed_doors': list(cmd.closed_doors), 'buttons_live': cmd.buttons_live,
            'seq_first': self.ep_first_seq, 'seq_last': self.seq, 'wall_s': round(wall, 6),
        }
        if self.stage_names is not None:
            stats['stage_name'] = self.stage_names[cmd.stage]
        self.last_stats_msg = json_msg(stats)
        self.stats_pub.publish(self.last_stats_msg)
        if self.sim_state is not None:
            self.sim_state.stats_out()
        self.state = WAITING_COMMAND
        self.t_sent = time.monotonic()
        self._try_start_episode()

    def _on_command(self, msg: Int32MultiArray) -> None:
        self.counts['commands'] += 1
        n_stages = None if self.stage_names is None else len(self.stage_names)
        try:
            cmd = decode_command(msg, self.gmap.door_labels, n_stages)
        except BadMessage as exc:
            self.bad('command', str(exc))
            return
        if cmd.episode == -1:
            self.hand = cmd
            live = 'live' if cmd.buttons_live else 'inert'
            self.get_logger().info(
                f'command by hand: stage {cmd.stage}, closed doors '
                f'{list(cmd.closed_doors) or "none"}, buttons {live}, from episode '
                f'{self.next_episode}')
        elif cmd.episode < self.next_episode:
            self.counts['stale_commands'] += 1  # a repeat of one already applied
            return
        elif len(self.pending) >= 100:
            self.bad('command', f'for episode {cmd.episode}: 100 commands already pending')
            return
        else:
            self.pending[cmd.episode] = cmd
        if self.state == WAITING_COMMAND:
            self._try_start_episode()

    # -- housekeeping: peers, resends, progress -----------------------------------------------
    def _tick(self) -> None:
        now = time.monotonic()
        if self.state == WAITING_PEERS:
            if self.obs_pub.get_subscription_count() > 0 \
                    and self.action_sub.get_publisher_count() > 0 \
                    and self.subscriber_wait.ready():
                self.get_logger().info('learner connected; starting')
                self.state = WAITING_COMMAND
                self.t_sent = now
                self._try_start_episode()
            elif now - self.t_waiting_log > 5.0:
                self.t_waiting_log = now
                self.get_logger().info(f'waiting for a learner (subscriber on '
                                       f'{self.obs_pub.topic_name!r}, publisher on '
                                       f'{self.action_sub.topic_name!r})'
                                       + (f' and {self.prm["wait_for_subscriber"]}'
                                          if self.prm['wait_for_subscriber'] else ''))
        elif self.state == RUNNING and now - self.t_sent > self.resend_timeout:
            self.settle()
            self.counts['resent_observations'] += 1
            if now - self.t_waiting_log > 5.0:
                self.t_waiting_log = now
                gone = self.obs_pub.get_subscription_count() == 0
                self.get_logger().warning(
                    f'no action for observation seq {self.seq} for {now - self.t_sent:.1f} s'
                    f'{" (no learner subscribed)" if gone else ""}; waiting, re-sending it')
            self.t_sent = now
            self.obs_pub.publish(self.obs_bytes)
        elif (self.state == WAITING_COMMAND and self.prm['wait_for_command']
              and now - self.t_sent > self.resend_timeout):
            if now - self.t_waiting_log > 5.0:
                self.t_waiting_log = now
                self.get_logger().warning(
                    f'waiting for the command for episode {self.next_episode} on '
                    f'{self.command_sub.topic_name!r} ({self.command_sub.get_publisher_count()} '
                    'publishers)')
            self.t_sent = now
            if self.last_stats_msg is not None:
                self.counts['resent_stats'] += 1
                self.stats_pub.publish(self.last_stats_msg)
        if self.log_period and now - self.t_log >= self.log_period:
            n = self.counts['steps']
            rate = (n - self.log_steps) / (now - self.t_log)
            self.t_log, self.log_steps = now, n
            if self.state != WAITING_PEERS:
                self.get_logger().info(f'episode {self.next_episode - 1}, stage '
                                       f'{self._stage_name(self.current.stage)}: {n} steps, '
                                       f'{rate:.0f} steps/s')

    def _stage_name(self, stage: int) -> str:
        return str(stage) if self.stage_names is None else self.stage_names[stage]

    # -- map and markers ----------------------------------------------------------------------
    def _occupancy_grid(self) -> OccupancyGrid:
        g = self.gmap
        msg = OccupancyGrid()
        msg.header.frame_id = self.prm['frame_id']
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.info.resolution = 1.0
        msg.info.width, msg.info.height = g.width, g.height
        msg.info.origin.orientation.w = 1.0
        data = []
        for row in reversed(g.rows):  # row 0 of the grid is the bottom of the text
            data.extend(100 if ch == '#' else 0 for ch in row)
        msg.data = data
        return msg

    def _publish_markers(self) -> None:
        """The whole marker set, at most ``marker_rate`` times a second (about 1.3 ms each
        here): a viewer sees the world as it is at that rate, a late joiner gets all of it."""
        if self.marker_period is None:
            return
        now = time.monotonic()
        if now - self.t_markers < self.marker_period:
            return
        self.settle()
        self.t_markers = now
        self.marker_pub.publish(self.world_markers())

    def world_markers(self) -> MarkerArray:
        """Doors (red closed, green open), buttons, start, goal, the robot and the stage."""
        g, h = self.gmap, self.world.hidden_state()
        stamp = self.get_clock().now().to_msg()
        out = []

        def marker(ns: str, i: int, kind: int, cell: int, scale: tuple[float, float, float],
                   rgba: tuple[float, ...], z: float = 0.0, text: str = '') -> Marker:
            m = Marker(ns=ns, id=i, type=kind, action=Marker.ADD, text=text)
            m.header.frame_id = self.prm['frame_id']
            m.header.stamp = stamp
            x, y = g.xy(cell)
            m.pose.position = cell_point(x, y, g.height, z)
            m.pose.orientation.w = 1.0
            m.scale.x, m.scale.y, m.scale.z = scale
            m.color = color(*rgba)
            out.append(m)
            return m

        for k, cell in enumerate(g.door_cells):
            closed = (h.closed_mask >> k) & 1
            marker('doors', k, Marker.CUBE, cell, (1.0, 1.0, 1.0 if closed else 0.1),
                   (0.8, 0.1, 0.1, 0.9) if closed else (0.1, 0.8, 0.1, 0.5), 0.5 if closed else 0)
            marker('door_labels', k, Marker.TEXT_VIEW_FACING, cell, (0.0, 0.0, 0.6),
                   (1.0, 1.0, 1.0, 1.0), 1.2, g.door_labels[k])
        for k, cell in enumerate(g.button_cells):
            marker('buttons', k, Marker.CYLINDER, cell, (0.6, 0.6, 0.2),
                   (0.9, 0.7, 0.1, 1.0) if h.buttons_live else (0.5, 0.5, 0.5, 1.0), 0.1)
            label = BUTTON_CHARS['123456789'.index(g.door_labels[k])]
            marker('button_labels', k, Marker.TEXT_VIEW_FACING, cell, (0.0, 0.0, 0.6),
                   (1.0, 1.0, 1.0, 1.0), 0.8, label)
        marker('start', 0, Marker.CUBE, g.start, (0.9, 0.9, 0.05), (0.2, 0.4, 1.0, 0.6))
        marker('goal', 0, Marker.CUBE, g.goal, (0.9, 0.9, 0.05), (1.0, 0.8, 0.0, 0.9))
        marker('robot', 0, Marker.SPHERE, h.cell, (0.7, 0.7, 0.7), (0.1, 0.3, 1.0, 1.0), 0.35)
        marker('status', 0, Marker.TEXT_VIEW_FACING, g.goal, (0.0, 0.0, 0.8),
               (1.0, 1.0, 1.0, 1.0), 2.0,
               f'stage {self._stage_name(self.current.stage)}  episode {h.episode}  '
               f'step {h.step}')
        return MarkerArray(markers=out)

    # -- end of run ---------------------------------------------------------------------------
    def report(self) -> dict:
        """Counters and speed, for sim.json and the benches."""
        self.settle()
        n = self.counts['steps']
        span = (self.t_last_step - self.t_first_step) if self.t_first_step else 0.0
        warm = cpu = main_cpu = None
        if self.t_warm is not None and self.t_last_step > self.t_warm[1]:
            n0, t0, cpu0, main0 = self.t_warm
            warm = (n - n0) / (self.t_last_step - t0)
            cpu = (time.process_time() - cpu0) / (n - n0) * 1e6
            main_cpu = (time.thread_time() - main0) / (n - n0) * 1e6
        return {'node': NODE_NAME, 'map': self.gmap.name, 'seed': self.prm['seed'],
                'trial': self.prm['trial'], 'step_cap': self.cfg.world.step_cap,
                **self.counts, 'bad_messages': dict(self.bad.counts),
                'last_seq': self.seq, 'stepping_wall_s': span,
                'steps_per_s': n / span if span > 0 else None,
                'steps_per_s_after_warmup': warm, 'cpu_us_per_step_after_warmup': cpu,
                'main_thread_cpu_us_per_step_after_warmup': main_cpu, 'resumed': self.resumed}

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
