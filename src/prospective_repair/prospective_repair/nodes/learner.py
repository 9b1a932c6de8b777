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
restarted simulator's, and is answered for itself; gaps and repeats are logged and counted
(``learner_session.LearnerSession``, which this node feeds). Learner events go to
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
used it refuses to start with one line saying why and exits with code 2. Parameters:
``learner_params``.
"""

from __future__ import annotations

import os
import time
from typing import Any, TYPE_CHECKING

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray, Int32MultiArray, String
from visualization_msgs.msg import MarkerArray

from .cpus import pin_threads
from .learner_lane import warm_up
from .learner_params import all_params, DESCRIPTION, LEARNING_SECTIONS, NODE_NAME, PARAMS
from .learner_session import LearnerSession
from .markers import policy_markers
from .params import declare_learning_config, declare_params
from .qos import EVENTS_QOS, LATCHED_QOS, lockstep_pub_qos, LOCKSTEP_QOS
from .reports import json_msg, write_json
from .runtime import BadInputLog, run_node, SubscriberWait, wait_acked
from ..core.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from ..core.config import ConfigError
from ..core.results import atomic_write
from ..core.seeding import AGENT, stream

if TYPE_CHECKING:
    from ..core.repair import ProspectiveLearner

class LearnerNode(Node):
    """The learner node: parameters, topics and timers around a ``LearnerSession``. It runs
    until shut down."""

    def __init__(self, **kwargs: Any) -> None:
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
        # wire.WireFormat): the same standard messages, at about half the CPU per step.
        self.obs_sub = self.create_subscription(Float64MultiArray, prm['observation_topic'],
                                                self._on_observation, LOCKSTEP_QOS, raw=True)
        self.action_pub = self.create_publisher(Int32MultiArray, prm['action_topic'],
                                                lockstep_pub_qos(prm['lockstep_depth']))
        self.events_pub = self.create_publisher(String, prm['events_topic'], EVENTS_QOS)
        self.policy_pub = self.create_publisher(MarkerArray, prm['policy_topic'], LATCHED_QOS)
        self.bad = BadInputLog(self.get_logger())
        if prm['compiled_steps']:
            warm_up()
        self.session = LearnerSession(self.cfg, self.rng, self.get_logger(), self.bad,
                                      prm['compiled_steps'])
        self.resumed: dict | None = None
        self.checkpoints = 0
        if prm['resume']:
            self._resume()
        self.subscriber_wait: SubscriberWait | None = None if not \
            prm['wait_for_subscriber'] else SubscriberWait(
                self, prm['wait_for_subscriber'], (self.action_pub, self.events_pub))
        self.t_idle_log = 0.0
        self.t_policy = 0.0
        self.t_log = self.session.t_obs
        self.timer = self.create_timer(0.5, self._tick)
        self.get_logger().info(f'seed {prm["seed"]} trial {prm["trial"]}; waiting for '
                               f'observations on {self.obs_sub.topic_name!r}')

    @property
    def learner(self) -> ProspectiveLearner | None:
        return self.session.learner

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
        lr = ck.learner
        self.session.resume(lr, int(ck.extra.get('events_sent', len(lr.events))),
                            ck.extra.get('visited', ()))
        self.resumed = {'path': str(ck.path), 'episode': int(lr.episode),
                        'stage': int(lr.stage), 'mode': lr.mode,
                        'contingencies': len(lr.contingencies), 'refused': list(ck.refused)}
        self.get_logger().info(f'resumed from {ck.path}: episode {lr.episode}, stage '
                               f'{lr.stage}, mode {lr.mode}, {len(lr.contingencies)} '
                               'contingencies')

    def save_checkpoint(self) -> None:
        """Save the learner to checkpoint_path (atomically); a failure is logged, not fatal."""
        path = self.prm['checkpoint_path']
        if not path or self.learner is None:
            return
        s = self.session
        s.settle()
        try:
            save_checkpoint(s.learner, path, extra={'events_sent': s.events_sent,
                                                    'visited': sorted(s.visited)})
        except OSError as exc:
            self.get_logger().error(f'could not write the checkpoint {path}: {exc}')
            return
        self.checkpoints += 1

    def _apply_params(self, changed: list[Parameter]) -> None:
        for p in changed:
            if p.name == 'policy_marker_period':
                self.policy_period = float(p.value)
            elif p.name == 'log_period':
                self.log_period = float(p.value)
            elif p.name == 'idle_log_period':
                self.idle_period = float(p.value)

    # -- the lock step (LearnerSession) -----------------------------------------------------
    def _on_observation(self, msg: bytes) -> None:
        if self.subscriber_wait is not None and not self._may_answer():
            return
        out = self.session.on_observation(msg)
        if out.__class__ is bytes:
            self.action_pub.publish(out)
        elif out is not None:  # an episode ended: its report
            self.events_pub.publish(json_msg(out))
            every = self.prm['checkpoint_every']
            if every and (self.learner.episode + 1) % every == 0:
                self.save_checkpoint()
            self._maybe_publish_policy()

    def _may_answer(self) -> bool:
        """Whether ``wait_for_subscriber`` subscribes to the actions and reports yet."""
        if self.subscriber_wait.ready():
            self.get_logger().info(f'answering from now on ({self.subscriber_wait.name} '
                                   'subscribes, or the wait timed out)')
            self.subscriber_wait = None
            return True
        return False

    def _tick(self) -> None:
        now = time.monotonic()
        idle = now - self.session.t_obs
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
                                   f'{self.session.counts["actions"]} actions')

    def _maybe_publish_policy(self) -> None:
        if not self.policy_period:
            return
        now = time.monotonic()
        if now - self.t_policy >= self.policy_period:
            self.t_policy = now
            self.policy_pub.publish(self.policy_markers())

    def policy_markers(self) -> MarkerArray:
        self.session.settle()
        width, height, _ = self.session.shape
        return policy_markers(self.learner, self.session.visited, width, height,
                              self.prm['frame_id'], self.get_clock().now().to_msg())

    # -- end of run -------------------------------------------------------------------------
    def report(self) -> dict:
        s = self.session
        s.settle()
        lr = s.learner
        return {'node': NODE_NAME, 'seed': self.prm['seed'], 'trial': self.prm['trial'],
                **s.counts, 'bad_messages': dict(self.bad.counts),
                'summary': None if lr is None else lr.summary(),
                'events': [] if lr is None else lr.events,
                'stage': None if lr is None else lr.stage,
                'resumed': self.resumed, 'checkpoints_written': self.checkpoints,
                **s.cpu_report()}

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
            atomic_write(os.path.join(out, 'learner_policy.npz'),
                         lambda tmp: np.savez_compressed(tmp, **arrays))


def main(args: list[str] | None = None) -> int:
    return run_node(args, NODE_NAME, DESCRIPTION, all_params, LearnerNode, (ConfigError,))


if __name__ == '__main__':
    raise SystemExit(main())
