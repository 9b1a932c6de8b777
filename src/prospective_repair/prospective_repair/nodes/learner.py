"""``learner``: prospective repair (``core.repair.ProspectiveLearner``) as a ROS 2 node.

Its only input is the ``observation`` topic: percepts, decoded into ``core.world.Percept``
objects and handed to the learner. It has no map parameter and subscribes to nothing else, so
the world's hidden state (door states, which door an indicator shows, where doors and buttons
are) cannot reach it. The teacher's context changes arrive as the ``stage`` field of the first
observation of an episode (the fact of a change is all ``set_stage`` uses).

For each observation it publishes one ``action`` (none after the last observation of an
episode) carrying the observation's sequence number. A repeated observation (the simulator
re-sends when an answer is late: the same seq, episode and step) is answered with the cached
action, so nothing is learned or drawn twice; an episode start at a seq already seen is a
restarted simulator's, and is answered for itself; gaps and repeats are logged and counted. Learner events go to
``learner_events``, one message per episode, and, throttled, the greedy policy pi and the
contingencies to ``policy_markers``. At exit it writes ``learner.json`` and
``learner_policy.npz`` to ``out_dir``.

With ``compiled_steps`` (the default), pi's plain steps in the first context are answered by
``learner_lane.PlainStepLane``, one compiled call per observation with the same checks and the
same results as the Python path below, which takes over for everything else.

Checkpoints (``core.checkpoint``): with ``checkpoint_path`` set, the learner's schema (Q tables,
contingencies, stage, RNG state, ...) is saved atomically every ``checkpoint_every`` episodes,
after that episode's report, and at shutdown; the file it replaces is kept as
``<checkpoint_path>.prev``. With ``resume:=true`` the node starts from the checkpoint (or, if
that one is truncated or corrupt, from the ``.prev`` one, with a warning); if neither can be
used it refuses to start with one line saying why and exits with code 2.
"""

from __future__ import annotations

import os
import time

import numpy as np
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray, Int32MultiArray, String
from visualization_msgs.msg import Marker, MarkerArray

from .cpus import CPUS_PARAM, pin_threads
from .markers import cell_point, color
from .messages import ACTION_FIELDS, BadMessage
from .params import (declare_learning_config, declare_params, LEARNING_CONFIG_PARAM,
                     learning_params, load_base_learning_config, Param)
from .qos import (EVENTS_QOS, LATCHED_QOS, LOCKSTEP_DEPTH, LOCKSTEP_DEPTH_PARAM_DOC,
                  lockstep_pub_qos, LOCKSTEP_QOS)
from .reports import json_msg, write_json
from .runtime import BadInputLog, run_node, SubscriberWait, wait_acked
from .wire import ObservationReader, WireFormat
from .learner_lane import PlainStepLane, warm_up
from ..core.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from ..core.config import ConfigError
from ..core.gridmap import ACTION_DELTAS
from ..core.repair import ProspectiveLearner
from ..core.seeding import AGENT, stream

NODE_NAME = 'learner'
DESCRIPTION = ('The prospective-repair learner: answers each observation (percepts only) with '
               'an action, and publishes its events and policy.')

PARAMS = [
    Param('seed', 0, 'root seed; Q initialisation and exploration use its trial stream AGENT',
          0, None),
    Param('trial', 0, 'trial index of the seed streams', 0, None),
    Param('out_dir', '', "folder for learner.json and learner_policy.npz at exit; '' = none"),
    Param('policy_marker_period', 2.0, 'seconds between policy_markers (0 = never)', 0.0, None,
          read_only=False),
    Param('log_period', 10.0, 'seconds between progress lines (0 = none)', 0.0, None,
          read_only=False),
    Param('idle_log_period', 5.0, 'log "waiting for the simulator" after this many seconds '
          'without an observation', 0.1, None, read_only=False),
    Param('frame_id', 'map', 'frame of the policy markers'),
    Param('observation_topic', 'observation', 'percepts in (Float64MultiArray)'),
    Param('action_topic', 'action', 'actions out (Int32MultiArray)'),
    Param('events_topic', 'learner_events', 'events out (String, JSON)'),
    Param('policy_topic', 'policy_markers', 'pi and contingencies out (MarkerArray, latched)'),
    Param('checkpoint_path', '', "learner checkpoint file, saved atomically (the one it "
          "replaces kept as <file>.prev); '' = no checkpoints"),
    Param('checkpoint_every', 0, 'save the checkpoint every this many episodes (after the '
          "episode's report) and at shutdown; 0 = only at shutdown", 0, None),
    Param('resume', False, 'start from checkpoint_path (or its .prev if it is truncated or '
          'corrupt); refuse to start (exit 2) if neither can be used'),
    Param('compiled_steps', True, "answer pi's plain steps (the first context) with one "
          'compiled call (learner_lane): the same results, a fraction of the CPU; false = the '
          'Python path for every step'),
    Param('lockstep_depth', LOCKSTEP_DEPTH, LOCKSTEP_DEPTH_PARAM_DOC, 1, 10 ** 7),
    Param('wait_for_subscriber', '', "a node (e.g. recorder_tap, the recorder's) that must "
          'subscribe to action and learner_events before the first action goes out (until '
          "then observations are left unanswered; the simulator re-sends them); '' = no wait"),
    CPUS_PARAM,
]
LEARNING_SECTIONS = ('world', 'q_learning', 'repair')


def all_params() -> list[Param]:
    base = load_base_learning_config('')
    return [*PARAMS, LEARNING_CONFIG_PARAM,
            *learning_params(base, LEARNING_SECTIONS)]


class LearnerNode(Node):
    """The learner node. It runs until shut down."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.done = Future()
        prm = self.prm = declare_params(self, PARAMS)
        self.cpus = pin_threads(prm['cpus'])
        self.cfg = declare_learning_config(self, LEARNING_SECTIONS)
        self.rng = stream(prm['seed'], prm['trial'], AGENT)
        self.policy_period = prm['policy_marker_period']
        self.log_period = prm['log_period']
        self.idle_period = prm['idle_log_period']
        self.add_post_set_parameters_callback(self._apply_params)
        # Observations come in as raw bytes and actions go out serialized by hand (see
        # WireFormat): the same standard messages, at about half the CPU per step.
        self.obs_sub = self.create_subscription(Float64MultiArray, prm['observation_topic'],
                                                self._on_observation, LOCKSTEP_QOS,
                                                raw=True)
        self.action_pub = self.create_publisher(Int32MultiArray, prm['action_topic'],
                                                lockstep_pub_qos(prm['lockstep_depth']))
        self.events_pub = self.create_publisher(String, prm['events_topic'], EVENTS_QOS)
        self.policy_pub = self.create_publisher(MarkerArray, prm['policy_topic'],
                                                LATCHED_QOS)
        self.action_wire = WireFormat(Int32MultiArray, ACTION_FIELDS)
        self.read_observation = ObservationReader()
        self.action_bytes = b''
        self.answered = False  # whether action_bytes answers the last observation
        self.bad = BadInputLog(self.get_logger())
        self.learner: ProspectiveLearner | None = None  # made on the first episode start
        self.shape: tuple[int, int, int] | None = None  # width, height, indicator bits
        self.visited: set[int] = set()
        self.last_seq: int | None = None
        self.last_key: tuple[int, int] | None = None  # (episode, step) of that observation
        self.in_episode = False
        self.expect = (0, 0)  # (episode, step) of the next observation within an episode
        self.events_sent = 0
        self.resumed: dict | None = None
        self.checkpoints = 0
        self.lane: PlainStepLane | None = None  # made with the learner, if compiled_steps
        if prm['compiled_steps']:
            warm_up()
        if prm['resume']:
            self._resume()
        self.subscriber_wait: SubscriberWait | None = None if not \
            prm['wait_for_subscriber'] else SubscriberWait(
                self, prm['wait_for_subscriber'], (self.action_pub, self.events_pub))
        self.counts = {'observations': 0, 'actions': 0, 'episodes': 0, 'gaps': 0,
                       'missing_observations': 0, 'duplicates': 0, 'stale': 0,
                       'restarts': 0, 'cut_episodes': 0, 'late_joins': 0,
                       'compiled_steps': 0}
        self.t_obs = time.monotonic()
        # (observations, process CPU, thread CPU) at the 1,000th and at the latest 1,000th
        self.cpu_marks: list[tuple[int, float, float] | None] = [None, None]
        self.t_idle_log = 0.0
        self.t_policy = 0.0
        self.t_log = self.t_obs
        self.timer = self.create_timer(0.5, self._tick)
        self.get_logger().info(f'seed {prm["seed"]} trial {prm["trial"]}; waiting for '
                               f'observations on {self.obs_sub.topic_name!r}')

    def _resume(self) -> None:
        path = self.prm['checkpoint_path']
        if not path:
            raise ConfigError('resume is true but checkpoint_path is empty')
        try:
            ck = load_checkpoint(path, self.cfg, self.rng)
        except CheckpointError as exc:
            raise ConfigError(f'cannot resume: {exc}') from None
        for why in ck.refused:
            self.get_logger().warning(f'checkpoint refused: {why}; using {ck.path.name}')
        self.learner = ck.learner
        self.shape = (ck.learner.width, ck.learner.height, ck.learner.n_indicators)
        self._make_lane()
        self.events_sent = int(ck.extra.get('events_sent', len(ck.learner.events)))
        self.visited = set(ck.extra.get('visited', ()))
        self.resumed = {'path': str(ck.path), 'episode': int(ck.learner.episode),
                        'stage': int(ck.learner.stage), 'mode': ck.learner.mode,
                        'contingencies': len(ck.learner.contingencies),
                        'refused': list(ck.refused)}
        self.get_logger().info(f'resumed from {ck.path}: episode {ck.learner.episode}, stage '
                               f'{ck.learner.stage}, mode {ck.learner.mode}, '
                               f'{len(ck.learner.contingencies)} contingencies')

    def save_checkpoint(self) -> None:
        """Save the learner to checkpoint_path (atomically); a failure is logged, not fatal."""
        path = self.prm['checkpoint_path']
        if not path or self.learner is None:
            return
        self.settle()
        try:
            save_checkpoint(self.learner, path, extra={'events_sent': self.events_sent,
                                                       'visited': sorted(self.visited)})
        except OSError as exc:
            self.get_logger().error(f'could not write the checkpoint {path}: {exc}')
            return
        self.checkpoints += 1

    def _apply_params(self, changed) -> None:
        for p in changed:
            if p.name == 'policy_marker_period':
                self.policy_period = float(p.value)
            elif p.name == 'log_period':
                self.log_period = float(p.value)
            elif p.name == 'idle_log_period':
                self.idle_period = float(p.value)

    # -- the lock step --------------------------------------------------------------------------
    def _on_observation(self, msg: bytes) -> None:
        if self.subscriber_wait is not None and not self._may_answer():
            return
        n = self.counts['observations'] = self.counts['observations'] + 1
        if n % 1000 == 0:  # CPU marks for the report (process, this thread)
            self.cpu_marks[n > 1000] = (n, time.process_time(), time.thread_time())
        self.t_obs = time.monotonic()
        lane = self.lane
        if lane is not None and lane.armed:
            out = lane.step(msg)
            if out is not None:
                self.counts['actions'] += 1
                self.action_pub.publish(out)
                return
            self._take_back()
        try:
            obs = self.read_observation(msg)
        except BadMessage as exc:
            self.bad('observation', str(exc))
            return
        p = obs.percept
        if self.last_seq is not None and obs.seq <= self.last_seq:
            if obs.seq == self.last_seq and (p.episode, p.step) == self.last_key:
                self.counts['duplicates'] += 1  # re-sent: answer again, learn nothing
                if self.answered:
                    self.action_pub.publish(self.action_bytes)
                return
            # Not the observation answered last: a simulator restarted from a state saved
            # before its last observation starts the cut episode again, maybe at the same seq.
            if not p.episode_start:
                self.counts['stale'] += 1
                self.bad('observation', f'seq {obs.seq} is older than seq {self.last_seq}')
                return
            self.counts['restarts'] += 1
            self.get_logger().warning(f'observation seq went back from {self.last_seq} to '
                                      f'{obs.seq} at an episode start: simulator restarted?')
        shape = (obs.width, obs.height, len(p.indicators))
        if self.shape is not None and shape != self.shape:
            self.bad('observation', f'world of {shape[0]} x {shape[1]} with {shape[2]} '
                     f'indicators, but the learner was built for {self.shape}')
            return
        # An episode starts at its first observation, or wherever a learner joins (late, or
        # restarted while the simulator kept its episode).
        starts = p.episode_start or not self.in_episode
        if starts and p.episode_end:  # the last observation of an episode we did not see
            self.last_seq, self.last_key, self.answered = obs.seq, (p.episode, p.step), False
            return
        if starts:
            if self.in_episode:
                self.counts['cut_episodes'] += 1
                self.get_logger().warning(f'episode {self.expect[0]} ended without its last '
                                          'observation')
            elif not p.episode_start:
                self.counts['late_joins'] += 1
                self.get_logger().warning(f'joined episode {p.episode} at step {p.step}: '
                                          'starting from here')
            if self.learner is None:
                self._make_learner(shape)
            if obs.stage != self.learner.stage:
                self.learner.set_stage(obs.stage)
        elif (p.episode, p.step) != self.expect:
            self.bad('observation', f'seq {obs.seq} is episode {p.episode} step {p.step}, '
                     f'expected episode {self.expect[0]} step {self.expect[1]}')
            return
        if self.last_seq is not None and obs.seq > self.last_seq + 1:
            missed = obs.seq - self.last_seq - 1
            self.counts['gaps'] += 1
            self.counts['missing_observations'] += missed
            self.get_logger().warning(f'sequence gap: {missed} observations missing before '
                                      f'seq {obs.seq}')
        self.last_seq, self.last_key = obs.seq, (p.episode, p.step)
        self.visited.add(p.y * obs.width + p.x)
        d = self.learner.start_episode(p) if starts else self.learner.step(p)
        if d is None:
            self.in_episode = False
            self.answered = False
            self.counts['episodes'] += 1
            self._publish_report(p.episode)
            every = self.prm['checkpoint_every']
            if every and (self.learner.episode + 1) % every == 0:
                self.save_checkpoint()
            self._maybe_publish_policy()
            return
        self.in_episode = True
        self.expect = (p.episode, p.step + 1)
        w = d.watch
        self.action_bytes = self.action_wire.encode(
            (obs.seq, p.episode, p.step, d.action, -1, -1, -1) if w is None else
            (obs.seq, p.episode, p.step, d.action, w.x, w.y, w.bit))
        self.answered = True
        self.counts['actions'] += 1
        self.action_pub.publish(self.action_bytes)
        if self.lane is not None:  # (made at the first episode start, after `lane` was read)
            self.lane.arm(self.learner, self.last_seq, self.expect)

    def _may_answer(self) -> bool:
        """Whether ``wait_for_subscriber`` subscribes to the actions and reports yet."""
        if self.subscriber_wait.ready():
            self.get_logger().info(f'answering from now on ({self.subscriber_wait.name} '
                                   'subscribes, or the wait timed out)')
            self.subscriber_wait = None
            return True
        return False

    def _take_back(self) -> None:
        """The Python path is next: take the state back from the compiled lane."""
        back = self.lane.take_back()
        if back.steps:
            self.counts['compiled_steps'] += back.steps
            self.last_seq, self.expect = back.last_seq, back.expect
            self.last_key = (back.expect[0], back.expect[1] - 1)
            self.action_bytes, self.answered = back.action_bytes, True
            self.visited.update(back.visited)

    def settle(self) -> None:
        """Bring the node and the learner up to date (the lane's steps), before reading them."""
        if self.lane is not None and self.lane.armed:
            self._take_back()

    def _make_learner(self, shape: tuple[int, int, int]) -> None:
        width, height, k = shape
        self.shape = shape
        self.learner = ProspectiveLearner(width, height, k, self.cfg, self.rng)
        self.learner.set_stage(0)
        self._make_lane()
        self.get_logger().info(f'learning on a {width} x {height} world with {k} indicator '
                               'bits per cell')

    def _make_lane(self) -> None:
        if self.prm['compiled_steps']:
            self.lane = PlainStepLane(*self.shape)

    def _publish_report(self, episode: int) -> None:
        """One message per episode: the events since the last one (the teacher decides on
        them, as the batch runner's ``Teacher.record`` does), tagged with the stage."""
        lr = self.learner
        new = [{**ev, 'stage': lr.stage} for ev in lr.events[self.events_sent:]]
        self.events_sent = len(lr.events)
        for ev in new:
            if ev['event'] not in ('failure', 'greedy_probe'):
                self.get_logger().info(f'{ev["event"]} at episode {ev["episode"]}')
        self.events_pub.publish(json_msg({'episode': episode, 'stage': lr.stage,
                                          'mode': lr.mode, 'events': new}))

    def _tick(self) -> None:
        now = time.monotonic()
        idle = now - self.t_obs
        if idle > self.idle_period and now - self.t_idle_log > max(5.0, self.idle_period):
            self.t_idle_log = now
            peers = self.obs_sub.get_publisher_count()
            self.get_logger().info(f'no observation for {idle:.0f} s; waiting for the simulator '
                                   f'({peers} publisher{"s" if peers != 1 else ""} on '
                                   f'{self.obs_sub.topic_name!r})')
        if self.log_period and now - self.t_log >= self.log_period and self.learner is not None:
            self.t_log = now
            lr = self.learner
            self.get_logger().info(f'episode {lr.episode}, mode {lr.mode}, '
                                   f'{len(lr.contingencies)} contingencies, '
                                   f'{self.counts["actions"]} actions')

    # -- policy markers -------------------------------------------------------------------------
    def _maybe_publish_policy(self) -> None:
        if not self.policy_period:
            return
        now = time.monotonic()
        if now - self.t_policy >= self.policy_period:
            self.t_policy = now
            self.policy_pub.publish(self.policy_markers())

    def policy_markers(self) -> MarkerArray:
        """pi's greedy move in every visited cell (white lines from the centre), and for each
        contingency its zone (points) and trigger (a sphere), one colour per contingency."""
        self.settle()
        width, height, _ = self.shape
        stamp = self.get_clock().now().to_msg()
        palette = [(1.0, 0.5, 0.0), (0.0, 0.8, 1.0), (1.0, 0.0, 1.0), (0.6, 1.0, 0.0),
                   (1.0, 1.0, 0.0), (0.5, 0.5, 1.0), (1.0, 0.3, 0.3), (0.3, 1.0, 0.6)]

        def base(ns: str, i: int, kind: int) -> Marker:
            m = Marker(ns=ns, id=i, type=kind, action=Marker.ADD)
            m.header.frame_id = self.prm['frame_id']
            m.header.stamp = stamp
            m.pose.orientation.w = 1.0
            return m

        lines = base('pi', 0, Marker.LINE_LIST)
        lines.scale.x = 0.08
        lines.color = color(1.0, 1.0, 1.0, 0.8)
        greedy = np.argmax(self.learner.pi, axis=1)
        for cell in sorted(self.visited):
            x, y = cell % width, cell // width
            dx, dy = ACTION_DELTAS[int(greedy[cell])]
            lines.points.append(cell_point(x, y, height, 0.2))
            lines.points.append(cell_point(x + 0.4 * dx, y + 0.4 * dy, height, 0.2))
        out = [lines]
        for c in self.learner.contingencies:
            if c.retired:  # found not needed: no longer part of the schema
                continue
            rgb = palette[c.index % len(palette)]
            zone = base('contingency_zone', c.index, Marker.POINTS)
            zone.scale.x = zone.scale.y = 0.25
            zone.color = color(*rgb, 0.8)
            zone.points = [cell_point(cell % width, cell // width, height, 0.3)
                           for cell in sorted(c.zone)]
            trig = base('contingency_trigger', c.index, Marker.SPHERE)
            trig.pose.position = cell_point(c.trigger[0], c.trigger[1], height, 0.4)
            trig.scale.x = trig.scale.y = trig.scale.z = 0.6
            trig.color = color(*rgb, 1.0)
            out += [zone, trig]
        return MarkerArray(markers=out)

    # -- end of run -----------------------------------------------------------------------------
    def report(self) -> dict:
        self.settle()
        lr = self.learner
        return {'node': NODE_NAME, 'seed': self.prm['seed'], 'trial': self.prm['trial'],
                **self.counts, 'bad_messages': dict(self.bad.counts),
                'summary': None if lr is None else lr.summary(),
                'events': [] if lr is None else lr.events,
                'stage': None if lr is None else lr.stage,
                'resumed': self.resumed, 'checkpoints_written': self.checkpoints,
                **self._cpu_report()}

    def _cpu_report(self) -> dict:
        first, last = self.cpu_marks
        if first is None or last is None:
            return {'cpu_us_per_observation_after_warmup': None,
                    'main_thread_cpu_us_per_observation_after_warmup': None}
        n = last[0] - first[0]
        return {'cpu_us_per_observation_after_warmup': (last[1] - first[1]) / n * 1e6,
                'main_thread_cpu_us_per_observation_after_warmup': (last[2] - first[2]) / n * 1e6}

    def close(self) -> None:
        wait_acked(self, (self.action_pub, self.events_pub))
        self.save_checkpoint()
        out = self.prm['out_dir']
        if not out:
            return
        os.makedirs(out, exist_ok=True)
        write_json(os.path.join(out, 'learner.json'), self.report())
        if self.learner is not None:
            arrays = {'pi': self.learner.pi}
            for c in self.learner.contingencies:
                arrays[f'pi_g_{c.index}'] = c.q
            tmp = os.path.join(out, f'.learner_policy.npz.tmp-{os.getpid()}.npz')
            np.savez_compressed(tmp, **arrays)
            os.replace(tmp, os.path.join(out, 'learner_policy.npz'))


def main(args: list[str] | None = None) -> int:
    return run_node(args, NODE_NAME, DESCRIPTION, all_params, LearnerNode, (ConfigError,))


if __name__ == '__main__':
    raise SystemExit(main())
