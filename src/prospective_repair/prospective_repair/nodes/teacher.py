"""``teacher``: the curriculum as a ROS 2 node (SPEC section 3).

It sends one ``command`` per episode (stage index, doors closed at the start, whether buttons
work). After each episode it waits for two messages: the simulator's ``episode_stats`` (steps,
success, reward) and the learner's ``learner_events`` report (the events the episode raised:
failure detected, tree learned, contingency added, general policy acquired, ...). It then
decides with the same ``core.curriculum.Teacher.record`` the batch runner calls, on the same
inputs, so the stages advance at the same episodes, and sends the next command. Random stages
draw their doors from the trial's door stream (``seeding.DOORS``).

The lock step (joining each episode's statistics with its report, repeats, the report timeout,
the journal ``checkpoint_path`` and its replay with ``resume:=true``) is
``teacher_session.TeacherSession``; this node gives it what arrives and publishes what it
returns. When the episode budget is spent it writes ``teacher.json`` (per-episode reward,
steps, success and stage; stage starts; events) to ``out_dir``, prints a per-stage summary and
exits. An unusable checkpoint is refused with one line naming the file, line and what is wrong
(exit code 2). Parameters: ``teacher_params``.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from std_msgs.msg import Int32MultiArray, String

from .cpus import pin_threads
from .params import declare_params
from .qos import EVENTS_QOS, HISTORY_QOS, REPORT_QOS
from .reports import json_msg, write_json
from .runtime import BadInputLog, run_node, SubscriberWait, wait_acked
from .teacher_params import all_params, DESCRIPTION, NODE_NAME, PARAMS
from .teacher_session import summary_table, TeacherJournal, TeacherSession
from ..core import paths
from ..core.config import ConfigError
from ..core.curriculum import load_curriculum
from ..core.gridmap import load_map, MapError
from ..core.seeding import DOORS, stream


class TeacherNode(Node):
    """The teacher node: parameters, topics and timers around a ``TeacherSession``. ``done``
    completes when the episode budget is spent."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.done = Future()
        prm = self.prm = declare_params(self, PARAMS)
        self.cpus = pin_threads(prm['cpus'])
        self.log_period = prm['log_period']
        self.report_timeout = prm['report_timeout']
        self.add_post_set_parameters_callback(self._apply_params)
        gmap = load_map(prm['map_file'] or paths.default_map())
        curriculum = load_curriculum(prm['curriculum_file'] or paths.default_curriculum(), gmap)
        self.cmd_pub = self.create_publisher(Int32MultiArray, prm['command_topic'],
                                             HISTORY_QOS)
        self.status_pub = self.create_publisher(String, prm['status_topic'], HISTORY_QOS)
        self.stats_sub = self.create_subscription(String, prm['stats_topic'], self._on_stats,
                                                  REPORT_QOS)
        self.events_sub = self.create_subscription(String, prm['events_topic'],
                                                   self._on_report, EVENTS_QOS)
        self.bad = BadInputLog(self.get_logger())
        s = self.session = TeacherSession(
            curriculum, gmap, stream(prm['seed'], prm['trial'], DOORS), self.get_logger(),
            self.bad, episodes=prm['episodes'], seed=prm['seed'], trial=prm['trial'])
        path = prm['checkpoint_path']
        if path:
            s.journal = (TeacherJournal.resume if prm['resume'] else TeacherJournal.start)(
                path, s, self.get_logger())
        elif prm['resume']:
            raise ConfigError('resume is true but checkpoint_path is empty')
        self.t_log = self.t_start_wait = time.monotonic()
        self.t_wait_log = 0.0
        self.done_sent = False  # whether the end (teacher.json, the summary) is out
        self.timer = self.create_timer(0.5, self._tick)
        self.get_logger().info(
            f'curriculum {curriculum.name} ({len(s.stage_names)} stages: '
            f'{", ".join(s.stage_names)}), {s.budget} episodes, seed {prm["seed"]} trial '
            f'{prm["trial"]}')
        self.start_timer = None
        self.subscriber_wait = SubscriberWait(self, prm['wait_for_subscriber'],
                                              (self.cmd_pub, self.status_pub))
        if prm['wait_for_subscriber']:
            self.start_timer = self.create_timer(0.02, self._start_when_subscribed)
        else:
            self._send(s.start())

    def _start_when_subscribed(self) -> None:
        if self.subscriber_wait.ready():
            self.destroy_timer(self.start_timer)
            self.start_timer = None
            self._send(self.session.start())
        elif time.monotonic() - self.t_start_wait > 5.0:
            self.t_start_wait = time.monotonic()
            self.get_logger().info(f'waiting for {self.prm["wait_for_subscriber"]} to subscribe '
                                   f'to {self.cmd_pub.topic_name} and '
                                   f'{self.status_pub.topic_name}')

    def _apply_params(self, changed: list[Parameter]) -> None:
        for p in changed:
            if p.name == 'log_period':
                self.log_period = float(p.value)
            elif p.name == 'report_timeout':
                self.report_timeout = float(p.value)

    # -- the lock step (TeacherSession) ---------------------------------------------------------
    def _send(self, out: list) -> None:
        """Publish what the session returned, in order: commands and status messages; at the
        end, the results."""
        for m in out:
            if m.__class__ is Int32MultiArray:
                self.cmd_pub.publish(m)
            else:
                self.status_pub.publish(json_msg(m))
        if self.session.finished and not self.done_sent:
            self._finish()

    def _on_stats(self, msg: String) -> None:
        self._send(self.session.on_stats(msg))

    def _on_report(self, msg: String) -> None:
        self._send(self.session.on_report(msg))

    def _tick(self) -> None:
        now = time.monotonic()
        s = self.session
        if s.finished:
            return
        out = s.report_overdue(now, self.report_timeout)
        if out is not None:
            self._send(out)
            return
        since = s.waited(now)
        if since > 5.0 and now - self.t_wait_log > 5.0:
            self.t_wait_log = now
            sims = self.cmd_pub.get_subscription_count()
            learners = self.events_sub.get_publisher_count()
            self.get_logger().info(
                f'episode {s.expected}: waiting {since:.0f} s for {s.missing()} '
                f'({sims} simulator(s) on {self.cmd_pub.topic_name!r}, {learners} learner(s) on '
                f'{self.events_sub.topic_name!r})')
        if self.log_period and now - self.t_log >= self.log_period and s.expected > 0:
            self.t_log = now
            self.get_logger().info(s.progress())

    # -- the end --------------------------------------------------------------------------------
    def result(self) -> dict:
        return self.session.result(NODE_NAME, dict(self.bad.counts))

    def close(self) -> None:
        """Before the process ends: wait (up to 2 s each) until every subscriber has the last
        status and command, so that a recorder does not lose the final 'finished' status to the
        exit (it did, now and then, on a loaded machine)."""
        if self.session.journal is not None:
            self.session.journal.close()
        wait_acked(self, (self.status_pub, self.cmd_pub), 2.0)

    def _finish(self) -> None:
        self.done_sent = True
        res = self.result()
        out = self.prm['out_dir']
        if out:
            os.makedirs(out, exist_ok=True)
            write_json(os.path.join(out, 'teacher.json'), res)
        sys.stdout.write(summary_table(res) + '\n')
        sys.stdout.flush()
        self.get_logger().info(f'{res["budget"]} episodes done in {res["wall_s"]:.1f} s'
                               + (f'; wrote {out}/teacher.json' if out else ''))
        if self.prm['exit_when_done'] and not self.done.done():
            self.done.set_result(True)


def main(args: list[str] | None = None) -> int:
    return run_node(args, NODE_NAME, DESCRIPTION, all_params, TeacherNode,
                    (ConfigError, MapError))


if __name__ == '__main__':
    raise SystemExit(main())
