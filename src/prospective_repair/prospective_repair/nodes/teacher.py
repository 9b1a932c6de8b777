"""``teacher``: the curriculum as a ROS 2 node (SPEC section 3).

It sends one ``command`` per episode (stage index, doors closed at the start, whether buttons
work). After each episode it waits for two messages: the simulator's ``episode_stats`` (steps,
success, reward) and the learner's ``learner_events`` report (the events the episode raised:
failure detected, tree learned, contingency added, general policy acquired, ...). It then
decides with the same ``core.curriculum.Teacher.record`` the batch runner calls, on the same
inputs, so the stages advance at the same episodes, and sends the next command. Random stages
draw their doors from the trial's door stream (``seeding.DOORS``).

When the episode budget is spent it writes ``teacher.json`` (per-episode reward, steps,
success and stage; stage starts; events) to ``out_dir``, prints a per-stage summary and exits.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import Int32MultiArray, String

from . import common
from .common import BadMessage, Param
from ..core import paths
from ..core.config import ConfigError
from ..core.curriculum import load_curriculum, Teacher
from ..core.gridmap import load_map, MapError
from ..core.seeding import DOORS, stream

NODE_NAME = 'teacher'
DESCRIPTION = ('The teacher: sends each episode its curriculum command and advances the stage '
               'when the episode statistics say the stage has settled.')

PARAMS = [
    Param('map_file', '', "map text file (for its doors); '' = the shipped paper map"),
    Param('curriculum_file', '', "curriculum YAML; '' = derived from the map "
          '(config/curriculum/derived.yaml)'),
    Param('seed', 0, 'root seed; random stages draw doors from its trial stream DOORS', 0, None),
    Param('trial', 0, 'trial index of the seed streams', 0, None),
    Param('episodes', 0, "episode budget; 0 = the curriculum's 'episodes'", 0, None),
    Param('exit_when_done', True, 'exit once the budget is spent (false: keep running, idle)'),
    Param('out_dir', '', "folder for teacher.json at the end; '' = none"),
    Param('log_period', 10.0, 'seconds between progress lines (0 = none)', 0.0, None,
          read_only=False),
    Param('report_timeout', 10.0, "seconds to wait for the learner's report of an episode "
          'whose statistics are in; then the episode is recorded without learner events (a '
          'learner killed between its last step and its report), with a warning', 0.1, None,
          read_only=False),
    Param('command_topic', 'command', 'curriculum commands out (Int32MultiArray, latched)'),
    Param('stats_topic', 'episode_stats', 'per-episode statistics in (String, JSON)'),
    Param('events_topic', 'learner_events', 'learner event reports in (String, JSON, one per '
          'episode)'),
    Param('status_topic', 'curriculum_status', 'current stage out (String, JSON, latched)'),
    common.CPUS_PARAM,
]


def all_params() -> list[Param]:
    return list(PARAMS)


class TeacherNode(Node):
    """The teacher node. ``done`` completes when the episode budget is spent."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.done = Future()
        prm = self.prm = common.declare_params(self, PARAMS)
        self.cpus = common.pin_threads(prm['cpus'])
        self.log_period = prm['log_period']
        self.add_post_set_parameters_callback(self._apply_params)
        self.gmap = load_map(prm['map_file'] or paths.default_map())
        self.curriculum = load_curriculum(prm['curriculum_file'] or paths.default_curriculum(),
                                          self.gmap)
        self.stage_names = [s.name for s in self.curriculum.stages]
        self.teacher = Teacher(self.curriculum, self.gmap.n_doors,
                               stream(prm['seed'], prm['trial'], DOORS))
        self.budget = prm['episodes'] or self.curriculum.total_episode_cap()
        self.cmd_pub = self.create_publisher(Int32MultiArray, prm['command_topic'],
                                             common.HISTORY_QOS)
        self.status_pub = self.create_publisher(String, prm['status_topic'], common.HISTORY_QOS)
        self.stats_sub = self.create_subscription(String, prm['stats_topic'], self._on_stats,
                                                  common.REPORT_QOS)
        self.events_sub = self.create_subscription(String, prm['events_topic'],
                                                   self._on_report, common.EVENTS_QOS)
        self.bad = common.BadInputLog(self.get_logger())
        self.reward = np.zeros(self.budget)
        self.steps = np.zeros(self.budget, dtype=np.int64)
        self.success = np.zeros(self.budget, dtype=bool)
        self.stage = np.zeros(self.budget, dtype=np.int16)
        self.events: list[dict] = []
        self.counts = {'stats': 0, 'duplicate_stats': 0, 'missed_stats': 0, 'reports': 0,
                       'events': 0, 'stage_mismatch': 0, 'missing_reports': 0}
        self.report_timeout = prm['report_timeout']
        self.pending_stats: common.EpisodeStats | None = None  # of episode ``expected``
        self.reports: dict[int, list[dict]] = {}  # learner events by episode, not yet used
        self.expected = 0  # the episode whose statistics come next
        self.last_command: tuple[int, Int32MultiArray] | None = None
        self.finished = False
        self.t0 = time.monotonic()
        self.t_log = self.t_stats = self.t0
        self.t_pending = self.t0  # when the statistics of episode ``expected`` came in
        self.t_wait_log = 0.0
        self.timer = self.create_timer(0.5, self._tick)
        self.get_logger().info(
            f'curriculum {self.curriculum.name} ({len(self.stage_names)} stages: '
            f'{", ".join(self.stage_names)}), {self.budget} episodes, seed {prm["seed"]} trial '
            f'{prm["trial"]}')
        self._publish_status()
        self._send_command(0)

    def _apply_params(self, changed) -> None:
        for p in changed:
            if p.name == 'log_period':
                self.log_period = float(p.value)
            elif p.name == 'report_timeout':
                self.report_timeout = float(p.value)

    def _send_command(self, episode: int) -> None:
        """The next episode's doors, in the order the batch runner draws them."""
        mask, live = self.teacher.episode_config()
        doors = [int(self.gmap.door_labels[k]) for k in range(self.gmap.n_doors)
                 if (mask >> k) & 1]
        stage = self.teacher.stage_index
        self.stage[episode] = stage
        msg = Int32MultiArray(layout=common.labelled_layout(common.command_fields(len(doors))),
                              data=common.encode_command(episode, stage, live, doors))
        self.last_command = (episode, msg)
        self.cmd_pub.publish(msg)

    def _on_stats(self, msg: String) -> None:
        self.counts['stats'] += 1
        self.t_stats = time.monotonic()
        try:
            st = common.decode_episode_stats(msg, len(self.stage_names))
        except BadMessage as exc:
            self.bad('episode_stats', str(exc))
            return
        if self.finished or st.episode < self.expected:
            # A repeat: the simulator did not get our command; send it again.
            self.counts['duplicate_stats'] += 1
            if (not self.finished and self.last_command is not None
                    and st.episode == self.expected - 1):
                self.cmd_pub.publish(self.last_command[1])
            return
        if st.episode > self.expected:
            self.counts['missed_stats'] += st.episode - self.expected
            self.bad('episode_stats', f'for episode {st.episode}, but those of episode '
                     f'{self.expected} come next (another simulator on this domain?)')
            return
        if self.pending_stats is None:  # the first copy (the simulator re-sends it)
            self.t_pending = time.monotonic()
        self.pending_stats = st
        self._decide()

    def _on_report(self, msg: String) -> None:
        self.counts['reports'] += 1
        try:
            episode, events = common.decode_learner_report(msg)
        except BadMessage as exc:
            self.bad('learner_events', str(exc))
            return
        if episode < self.expected or episode in self.reports:
            return  # kept for late joiners (transient local), already used
        if len(self.reports) >= 1000:
            self.bad('learner_events', f'for episode {episode}: 1000 reports pending')
            return
        self.reports[episode] = events
        for ev in events:
            self.counts['events'] += 1
            self.events.append(ev)
            if ev['event'] not in ('failure', 'greedy_probe'):
                self.get_logger().info(f'learner: {ev["event"]} ' + ', '.join(
                    f'{k}={v}' for k, v in ev.items() if k != 'event'))
        self._decide()

    def _decide(self) -> None:
        """Once episode ``expected`` has both its statistics (simulator) and its events
        (learner), record it, exactly as the batch runner does, and send the next command."""
        st = self.pending_stats
        e = self.expected
        if st is None or st.episode != e or e not in self.reports:
            return
        events = self.reports.pop(e)
        self.pending_stats = None
        if st.stage != self.stage[e]:
            self.counts['stage_mismatch'] += 1
            self.get_logger().warning(f'episode {e} ran in stage {st.stage}, but the command '
                                      f'said {self.stage[e]} (a command by hand?)')
        self.reward[e], self.steps[e], self.success[e] = st.reward, st.steps, st.success
        before = self.teacher.stage_index
        advanced = self.teacher.record(st.steps, st.success, [ev['event'] for ev in events])
        self.expected = e + 1
        if advanced:
            self.get_logger().info(
                f'episode {e}: stage {self.stage_names[before]} settled after '
                f'{e + 1 - self.teacher.stage_starts[-2]} episodes; next: '
                f'{self.stage_names[self.teacher.stage_index]}')
            self._publish_status()
        if self.expected >= self.budget:
            self._finish()
        else:
            self._send_command(self.expected)

    def _publish_status(self) -> None:
        i = self.teacher.stage_index
        self.status_pub.publish(common.json_msg({
            'stage': i, 'stage_name': self.stage_names[i],
            'stage_start': self.teacher.stage_starts[-1], 'episode': self.expected,
            'budget': self.budget, 'finished_curriculum': self.teacher.finished,
            'done': self.finished}))

    def _tick(self) -> None:
        now = time.monotonic()
        if self.finished:
            return
        since = now - (self.t_stats if self.pending_stats is None else self.t_pending)
        if self.pending_stats is not None and since > self.report_timeout:
            e = self.expected  # its learner report is lost (its learner died before sending)
            self.counts['missing_reports'] += 1
            self.get_logger().warning(
                f"episode {e}: no learner report {since:.1f} s after its statistics "
                f'(report_timeout); recording it without learner events')
            self.reports[e] = []
            self._decide()
            return
        if since > 5.0 and now - self.t_wait_log > 5.0:
            self.t_wait_log = now
            sims = self.cmd_pub.get_subscription_count()
            learners = self.events_sub.get_publisher_count()
            missing = ("the simulator's episode_stats" if self.pending_stats is None
                       else "the learner's event report")
            self.get_logger().info(
                f'episode {self.expected}: waiting {since:.0f} s for {missing} '
                f'({sims} simulator(s) on {self.cmd_pub.topic_name!r}, {learners} learner(s) on '
                f'{self.events_sub.topic_name!r})')
        if self.log_period and now - self.t_log >= self.log_period and self.expected > 0:
            self.t_log = now
            lo = max(0, self.expected - 100)
            recent = self.reward[lo:self.expected]
            self.get_logger().info(
                f'episode {self.expected}/{self.budget}, stage '
                f'{self.stage_names[self.teacher.stage_index]}; mean reward of the last '
                f'{len(recent)}: {recent.mean() if len(recent) else float("nan"):.3f}')

    # -- the end --------------------------------------------------------------------------------
    def per_stage(self) -> list[dict]:
        """Episodes, mean reward, mean steps, success rate and learner events of each stage."""
        n = self.expected
        starts = self.teacher.stage_starts
        out = []
        for i, start in enumerate(starts):
            end = starts[i + 1] if i + 1 < len(starts) else n
            sl = slice(start, end)
            evs = [ev for ev in self.events if ev.get('stage') == i]
            row = {'stage': self.stage_names[i], 'first_episode': start, 'episodes': end - start,
                   'mean_reward': float(self.reward[sl].mean()) if end > start else None,
                   'mean_steps': float(self.steps[sl].mean()) if end > start else None,
                   'success_rate': float(self.success[sl].mean()) if end > start else None,
                   'agent_steps': int(self.steps[sl].sum())}
            kinds: dict[str, int] = {}
            for ev in evs:
                kinds[ev['event']] = kinds.get(ev['event'], 0) + 1
            row['events'] = kinds
            out.append(row)
        return out

    def result(self) -> dict:
        n = self.expected
        return {
            'node': NODE_NAME, 'map': self.gmap.name, 'curriculum': self.curriculum.source,
            'seed': self.prm['seed'], 'trial': self.prm['trial'], 'budget': self.budget,
            'episodes': n, 'stages': self.stage_names,
            'stage_starts': list(self.teacher.stage_starts),
            'curriculum_finished': self.teacher.finished,
            'wall_s': time.monotonic() - self.t0, 'agent_steps': int(self.steps[:n].sum()),
            'per_stage': self.per_stage(), 'counts': self.counts,
            'bad_messages': dict(self.bad.counts),
            'reward': self.reward[:n], 'steps': self.steps[:n], 'success': self.success[:n],
            'stage': self.stage[:n], 'events': self.events,
        }

    def close(self) -> None:
        """Before the process ends: wait (up to 2 s each) until every subscriber has the last
        status and command, so that a recorder does not lose the final 'finished' status to the
        exit (it did, now and then, on a loaded machine). After a SIGINT or SIGTERM the context
        is already shut down and nothing more can be delivered: no wait."""
        if not self.context.ok():
            return
        for pub in (self.status_pub, self.cmd_pub):
            pub.wait_for_all_acked(Duration(seconds=2.0))

    def _finish(self) -> None:
        self.finished = True
        self._publish_status()
        res = self.result()
        out = self.prm['out_dir']
        if out:
            os.makedirs(out, exist_ok=True)
            common.write_json(os.path.join(out, 'teacher.json'), res)
        sys.stdout.write(summary_table(res) + '\n')
        sys.stdout.flush()
        self.get_logger().info(f'{self.budget} episodes done in {res["wall_s"]:.1f} s'
                               + (f'; wrote {out}/teacher.json' if out else ''))
        if self.prm['exit_when_done'] and not self.done.done():
            self.done.set_result(True)


def summary_table(res: dict) -> str:
    """The per-stage summary as text."""
    lines = [f'{"stage":<16}{"first":>7}{"episodes":>9}{"reward":>9}{"steps":>9}'
             f'{"success":>9}  learner events']
    for r in res['per_stage']:
        evs = ', '.join(f'{k} {v}' for k, v in r['events'].items())
        lines.append(f'{r["stage"]:<16}{r["first_episode"]:>7}{r["episodes"]:>9}'
                     f'{_fmt(r["mean_reward"], 3):>9}{_fmt(r["mean_steps"], 1):>9}'
                     f'{_fmt(r["success_rate"], 2):>9}  {evs}')
    finished = 'finished' if res['curriculum_finished'] else 'not finished'
    lines.append(f'{res["episodes"]} episodes, {res["agent_steps"]} agent steps, '
                 f'{res["wall_s"]:.1f} s ({res["agent_steps"] / max(res["wall_s"], 1e-9):.0f} '
                 f'steps/s); curriculum {finished}')
    return '\n'.join(lines)


def _fmt(v: float | None, digits: int) -> str:
    return '-' if v is None else f'{v:.{digits}f}'


def main(args: list[str] | None = None) -> int:
    return common.run_node(args, NODE_NAME, DESCRIPTION, all_params, TeacherNode,
                           (ConfigError, MapError))


if __name__ == '__main__':
    raise SystemExit(main())
