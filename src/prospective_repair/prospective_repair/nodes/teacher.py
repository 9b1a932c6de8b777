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

Checkpoint (``checkpoint_path``): a journal, one JSON line per decided episode (its steps,
success, reward, stage, the doors its command closed and the learner's events) after a header
line naming the run (seed, trial, curriculum, map, budget). Each line is appended with one
``write`` before the next command goes out, so a teacher killed at any moment leaves every
decision it published. With ``resume:=true`` a new teacher replays the journal through
``Teacher.record`` and the door draws in the order the live teacher made them, which rebuilds
its stage, episode and history exactly (each line's stage and doors are checked against the
replay), then sends the command of the next episode again. A last line cut short by the kill
is dropped with a warning (that episode is decided again: the simulator re-sends its
statistics and the learner's report is latched); anything else wrong with the file is refused
with one line naming the file, line and what is wrong (exit code 2).
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import Int32MultiArray, String

from .cpus import CPUS_PARAM, pin_threads
from .messages import BadMessage, command_fields, encode_command, labelled_layout
from .params import declare_params, Param
from .qos import EVENTS_QOS, HISTORY_QOS, REPORT_QOS
from .reports import (decode_episode_stats, decode_learner_report, EpisodeStats, json_msg,
                      jsonable, write_json)
from .runtime import BadInputLog, run_node, SubscriberWait, wait_acked
from ..core import paths
from ..core.config import ConfigError
from ..core.curriculum import load_curriculum, Teacher
from ..core.gridmap import load_map, MapError
from ..core.results import write_text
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
    Param('wait_for_subscriber', '', "a node (e.g. recorder_tap, the recorder's) that must "
          'subscribe to command and curriculum_status before the first command goes out, so '
          "that it gets all of them even from a short run (a late match after the teacher's "
          "exit gets nothing); '' = no wait"),
    Param('checkpoint_path', '', "journal of the decided episodes (one line each, appended "
          "before the next command goes out) to resume from; '' = none"),
    Param('resume', False, 'rebuild stage, episode and history from checkpoint_path and go on '
          'from there (refuse to start if it is unusable); false: start a new journal'),
    CPUS_PARAM,
]


JOURNAL_FORMAT = 'prospective_repair teacher checkpoint 1'


def all_params() -> list[Param]:
    return list(PARAMS)


class TeacherNode(Node):
    """The teacher node. ``done`` completes when the episode budget is spent."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.done = Future()
        prm = self.prm = declare_params(self, PARAMS)
        self.cpus = pin_threads(prm['cpus'])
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
                                             HISTORY_QOS)
        self.status_pub = self.create_publisher(String, prm['status_topic'], HISTORY_QOS)
        self.stats_sub = self.create_subscription(String, prm['stats_topic'], self._on_stats,
                                                  REPORT_QOS)
        self.events_sub = self.create_subscription(String, prm['events_topic'],
                                                   self._on_report, EVENTS_QOS)
        self.bad = BadInputLog(self.get_logger())
        self.reward = np.zeros(self.budget)
        self.steps = np.zeros(self.budget, dtype=np.int64)
        self.success = np.zeros(self.budget, dtype=bool)
        self.stage = np.zeros(self.budget, dtype=np.int16)
        self.events: list[dict] = []
        self.counts = {'stats': 0, 'duplicate_stats': 0, 'missed_stats': 0, 'reports': 0,
                       'events': 0, 'stage_mismatch': 0, 'missing_reports': 0}
        self.report_timeout = prm['report_timeout']
        self.pending_stats: EpisodeStats | None = None  # of episode ``expected``
        self.reports: dict[int, list[dict]] = {}  # learner events by episode, not yet used
        self.expected = 0  # the episode whose statistics come next
        self.last_command: tuple[int, Int32MultiArray] | None = None
        self.finished = False
        self.t0 = time.monotonic()
        self.t_log = self.t_stats = self.t0
        self.t_pending = self.t0  # when the statistics of episode ``expected`` came in
        self.t_wait_log = 0.0
        self.masks = np.zeros(self.budget, dtype=np.int64)  # doors closed by each command
        self.resumed: dict | None = None
        self.journal: int | None = None  # the checkpoint's file descriptor
        if prm['checkpoint_path']:
            self._open_journal(prm['checkpoint_path'], prm['resume'])
        elif prm['resume']:
            raise ConfigError('resume is true but checkpoint_path is empty')
        self.timer = self.create_timer(0.5, self._tick)
        self.get_logger().info(
            f'curriculum {self.curriculum.name} ({len(self.stage_names)} stages: '
            f'{", ".join(self.stage_names)}), {self.budget} episodes, seed {prm["seed"]} trial '
            f'{prm["trial"]}')
        self.t_start_wait = time.monotonic()
        self.start_timer = None
        self.subscriber_wait = SubscriberWait(self, prm['wait_for_subscriber'],
                                              (self.cmd_pub, self.status_pub))
        if prm['wait_for_subscriber']:
            self.start_timer = self.create_timer(0.02, self._start_when_subscribed)
        else:
            self._start()

    def _start(self) -> None:
        self._publish_status()
        if self.expected >= self.budget:
            self._finish()
        else:
            self._send_command(self.expected)

    def _start_when_subscribed(self) -> None:
        name = self.prm['wait_for_subscriber']
        if self.subscriber_wait.ready():
            self.destroy_timer(self.start_timer)
            self.start_timer = None
            self._start()
        elif time.monotonic() - self.t_start_wait > 5.0:
            self.t_start_wait = time.monotonic()
            self.get_logger().info(f'waiting for {name} to subscribe to '
                                   f'{self.cmd_pub.topic_name} and {self.status_pub.topic_name}')

    # -- the checkpoint (a journal of decisions) ------------------------------------------------
    def _journal_header(self) -> dict:
        return {'format': JOURNAL_FORMAT, 'seed': self.prm['seed'], 'trial': self.prm['trial'],
                'curriculum': self.curriculum.name, 'stages': self.stage_names,
                'map': self.gmap.name, 'budget': self.budget}

    def _open_journal(self, path: str, resume: bool) -> None:
        folder = os.path.dirname(os.path.abspath(path))
        if resume:
            keep = self._replay(path)
            try:
                self.journal = os.open(path, os.O_WRONLY | os.O_APPEND)
                os.truncate(path, keep)  # without a last line cut short
            except OSError as exc:
                raise ConfigError(f'teacher checkpoint {path}: {exc.strerror}') from None
            return
        try:
            os.makedirs(folder, exist_ok=True)
            write_text(path, json.dumps(self._journal_header()) + '\n')
            self.journal = os.open(path, os.O_WRONLY | os.O_APPEND)
        except OSError as exc:
            raise ConfigError(f'teacher checkpoint {path}: {exc.strerror}') from None

    def _replay(self, path: str) -> int:
        """Rebuild the teacher from its journal; the number of bytes to keep of the file."""
        where = f'teacher checkpoint {path}'
        try:
            with open(path, 'rb') as fh:
                blob = fh.read()
        except FileNotFoundError:
            raise ConfigError(f'{where}: no such file, nothing to resume') from None
        except OSError as exc:
            raise ConfigError(f'{where}: cannot read it ({exc.strerror})') from None
        lines = blob.split(b'\n')
        cut = lines.pop()  # after the last newline: empty, or a line the kill cut short
        if not lines:
            raise ConfigError(f'{where}: {"empty" if not blob else "cut inside its header"}')
        try:
            header = json.loads(lines[0])
        except ValueError:
            header = None
        if not isinstance(header, dict) or header.get('format') != JOURNAL_FORMAT:
            raise ConfigError(f'{where} line 1: not a teacher checkpoint header')
        want = self._journal_header()
        for key, value in want.items():
            if header.get(key) != value:
                raise ConfigError(f'{where} line 1: {key} is {header.get(key)!r}, this teacher '
                                  f'has {value!r} (a checkpoint of another run)')
        for i, line in enumerate(lines[1:], start=2):
            try:
                rec = json.loads(line)
                e, steps, success = rec['e'], rec['steps'], rec['success']
                reward, stage, mask, events = rec['reward'], rec['stage'], rec['mask'], \
                    rec['events']
                if not (isinstance(events, list) and all(isinstance(x, dict) and
                                                         'event' in x for x in events)):
                    raise TypeError('events')
            except (ValueError, KeyError, TypeError) as exc:
                raise ConfigError(f'{where} line {i}: not an episode record ({exc})') from None
            if e != self.expected:
                raise ConfigError(f'{where} line {i}: episode {e}, expected {self.expected}')
            if e >= self.budget:
                raise ConfigError(f'{where} line {i}: episode {e} is past the budget '
                                  f'{self.budget}')
            draw, _ = self.teacher.episode_config()  # as _send_command drew it
            if draw != mask or self.teacher.stage_index != stage:
                raise ConfigError(
                    f'{where} line {i}: episode {e} was stage {stage} with door mask {mask}, '
                    f'the replay gives stage {self.teacher.stage_index} with mask {draw} (a '
                    'checkpoint of another curriculum or seed?)')
            self.masks[e], self.stage[e] = mask, stage
            self.reward[e], self.steps[e], self.success[e] = reward, steps, success
            self.events += events
            self.counts['events'] += len(events)
            self.teacher.record(steps, success, [ev['event'] for ev in events])
            self.expected = e + 1
        if cut:
            self.get_logger().warning(f'{where}: its last line was cut short ({len(cut)} '
                                      f'bytes, the teacher was killed while writing it); '
                                      f'episode {self.expected} is decided again')
        self.resumed = {'checkpoint': path, 'episodes': self.expected, 'cut_line': bool(cut),
                        'stage': self.teacher.stage_index}
        self.get_logger().warning(
            f'resumed from {path}: {self.expected} episodes replayed, stage '
            f'{self.stage_names[self.teacher.stage_index]}; sending the command of episode '
            f'{self.expected} again')
        return len(blob) - len(cut)

    def _journal_line(self, e: int, st, events: list[dict]) -> None:
        if self.journal is None:
            return
        line = json.dumps(jsonable({
            'e': e, 'steps': st.steps, 'success': st.success, 'reward': st.reward,
            'stage': int(self.stage[e]), 'mask': int(self.masks[e]), 'events': events}),
            separators=(',', ':')) + '\n'
        try:
            os.write(self.journal, line.encode())
        except OSError as exc:
            self.get_logger().error(f'cannot append to the checkpoint '
                                    f'{self.prm["checkpoint_path"]}: {exc.strerror}; it stops '
                                    'here')
            os.close(self.journal)
            self.journal = None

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
        self.masks[episode] = mask
        msg = Int32MultiArray(layout=labelled_layout(command_fields(len(doors))),
                              data=encode_command(episode, stage, live, doors))
        self.last_command = (episode, msg)
        self.cmd_pub.publish(msg)

    def _on_stats(self, msg: String) -> None:
        self.counts['stats'] += 1
        self.t_stats = time.monotonic()
        try:
            st = decode_episode_stats(msg, len(self.stage_names))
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
            episode, events = decode_learner_report(msg)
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
        self._journal_line(e, st, events)  # before the next command goes out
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
        self.status_pub.publish(json_msg({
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
            'per_stage': self.per_stage(), 'counts': self.counts, 'resumed': self.resumed,
            'bad_messages': dict(self.bad.counts),
            'reward': self.reward[:n], 'steps': self.steps[:n], 'success': self.success[:n],
            'stage': self.stage[:n], 'events': self.events,
        }

    def close(self) -> None:
        """Before the process ends: wait (up to 2 s each) until every subscriber has the last
        status and command, so that a recorder does not lose the final 'finished' status to the
        exit (it did, now and then, on a loaded machine)."""
        if self.journal is not None:
            os.close(self.journal)
            self.journal = None
        wait_acked(self, (self.status_pub, self.cmd_pub), 2.0)

    def _finish(self) -> None:
        self.finished = True
        self._publish_status()
        res = self.result()
        out = self.prm['out_dir']
        if out:
            os.makedirs(out, exist_ok=True)
            write_json(os.path.join(out, 'teacher.json'), res)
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
    return run_node(args, NODE_NAME, DESCRIPTION, all_params, TeacherNode,
                    (ConfigError, MapError))


if __name__ == '__main__':
    raise SystemExit(main())
