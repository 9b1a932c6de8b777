"""The teacher's side of the lock step, without rclpy: what ``teacher`` sends, and why.

``TeacherSession`` owns the curriculum's ``core.curriculum.Teacher`` and the run's history.
Its methods take what arrives (an ``episode_stats`` message, a ``learner_events`` report, the
time) and return what the node publishes, in order: curriculum commands (``Int32MultiArray``)
and ``curriculum_status`` (a dict). It keeps the protocol's bookkeeping:

- joining: episode ``expected`` is decided once both its statistics (simulator) and its events
  (learner) are in, with the same ``Teacher.record`` the batch runner calls on the same inputs,
  so the stages advance at the same episodes; a report for a later episode waits (at most
  1,000), one for an episode already decided is a latched copy and is ignored;
- repeats: statistics of the episode just decided mean the simulator did not get the next
  command: it is sent again; statistics of a later episode are refused (another simulator?);
- the report timeout: statistics whose report does not come within ``report_timeout`` (a
  learner killed between its last step and its report) are recorded without learner events,
  with a warning, counted as ``missing_reports``;
- the journal (``checkpoint_path``): one JSON line per decided episode (its steps, success,
  reward, stage, the doors its command closed and the learner's events) after a header naming
  the run, appended before the next command goes out, so a teacher killed at any moment leaves
  every decision it published. ``replay`` rebuilds the session from it through
  ``Teacher.record`` and the door draws in the order the live teacher made them, checking each
  line's stage and doors. A last line cut short by the kill is dropped with a warning (that
  episode is decided again: the simulator re-sends its statistics and the learner's report is
  latched); anything else wrong is refused with one line naming the file, line and what.

``TeacherJournal`` is the journal's file; ``result`` and ``summary_table`` are the run's
``teacher.json`` and per-stage summary.
"""

from __future__ import annotations

import json
import os
import time
from typing import TYPE_CHECKING

import numpy as np
from std_msgs.msg import Int32MultiArray, String

from .messages import BadMessage, command_fields, encode_command, labelled_layout
from .reports import decode_episode_stats, decode_learner_report, EpisodeStats, jsonable
from ..core.config import ConfigError
from ..core.curriculum import Curriculum, Teacher
from ..core.gridmap import GridMap
from ..core.results import write_text

if TYPE_CHECKING:
    from collections.abc import Callable

    from rclpy.impl.rcutils_logger import RcutilsLogger

JOURNAL_FORMAT = 'prospective_repair teacher checkpoint 1'


class TeacherSession:
    """The teacher's lock step. ``log`` has ``info`` and ``warning`` (the node's logger);
    ``bad(topic, reason)`` reports a rejected message; ``journal``, if set, has ``append(line:
    bytes)`` (a ``TeacherJournal``)."""

    def __init__(self, curriculum: Curriculum, gmap: GridMap, doors_rng: np.random.Generator,
                 log: RcutilsLogger, bad: Callable[[str, str], None], *,
                 episodes: int = 0, seed: int = 0, trial: int = 0) -> None:
        self.curriculum, self.gmap, self.log, self.bad = curriculum, gmap, log, bad
        self.seed, self.trial = seed, trial
        self.stage_names = [s.name for s in curriculum.stages]
        self.budget = episodes or curriculum.total_episode_cap()
        self.teacher = Teacher(curriculum, gmap.n_doors, doors_rng, budget=self.budget)
        self.reward = np.zeros(self.budget)
        self.steps = np.zeros(self.budget, dtype=np.int64)
        self.success = np.zeros(self.budget, dtype=bool)
        self.stage = np.zeros(self.budget, dtype=np.int16)
        self.masks = np.zeros(self.budget, dtype=np.int64)  # doors closed by each command
        self.events: list[dict] = []
        self.counts = {'stats': 0, 'duplicate_stats': 0, 'missed_stats': 0, 'reports': 0,
                       'events': 0, 'stage_mismatch': 0, 'missing_reports': 0}
        self.pending_stats: EpisodeStats | None = None  # of episode ``expected``
        self.reports: dict[int, list[dict]] = {}  # learner events by episode, not yet used
        self.expected = 0  # the episode whose statistics come next
        self.last_command: tuple[int, Int32MultiArray] | None = None
        self.finished = False
        self.resumed: dict | None = None
        self.journal = None
        self.t0 = time.monotonic()
        self.t_stats = self.t0  # when the latest statistics came
        self.t_pending = self.t0  # when the statistics of episode ``expected`` came in

    # -- what goes out ------------------------------------------------------------------------
    def start(self) -> list:
        """The first status, then the first command (or, with nothing left to do, the end)."""
        return [self.status(), *self._next()]

    def _next(self) -> list:
        if self.expected >= self.budget:
            self.finished = True
            return [self.status()]
        return [self._command(self.expected)]

    def _command(self, episode: int) -> Int32MultiArray:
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
        return msg

    def status(self) -> dict:
        """The ``curriculum_status`` message."""
        i = self.teacher.stage_index
        return {'stage': i, 'stage_name': self.stage_names[i],
                'stage_start': self.teacher.stage_starts[-1], 'episode': self.expected,
                'budget': self.budget, 'finished_curriculum': self.teacher.finished,
                'done': self.finished}

    # -- what comes in ------------------------------------------------------------------------
    def on_stats(self, msg: String) -> list:
        """An ``episode_stats`` message (``std_msgs/String``)."""
        self.counts['stats'] += 1
        self.t_stats = time.monotonic()
        try:
            st = decode_episode_stats(msg, len(self.stage_names))
        except BadMessage as exc:
            self.bad('episode_stats', str(exc))
            return []
        if self.finished or st.episode < self.expected:
            # A repeat: the simulator did not get our command; send it again.
            self.counts['duplicate_stats'] += 1
            if (not self.finished and self.last_command is not None
                    and st.episode == self.expected - 1):
                return [self.last_command[1]]
            return []
        if st.episode > self.expected:
            self.counts['missed_stats'] += st.episode - self.expected
            self.bad('episode_stats', f'for episode {st.episode}, but those of episode '
                     f'{self.expected} come next (another simulator on this domain?)')
            return []
        if self.pending_stats is None:  # the first copy (the simulator re-sends it)
            self.t_pending = time.monotonic()
        self.pending_stats = st
        return self._decide()

    def on_report(self, msg: String) -> list:
        """A ``learner_events`` report (``std_msgs/String``)."""
        self.counts['reports'] += 1
        try:
            episode, events = decode_learner_report(msg)
        except BadMessage as exc:
            self.bad('learner_events', str(exc))
            return []
        if episode < self.expected or episode in self.reports:
            return []  # kept for late joiners (transient local), already used
        if len(self.reports) >= 1000:
            self.bad('learner_events', f'for episode {episode}: 1000 reports pending')
            return []
        self.reports[episode] = events
        for ev in events:
            self.counts['events'] += 1
            self.events.append(ev)
            if ev['event'] not in ('failure', 'greedy_probe'):
                self.log.info(f'learner: {ev["event"]} ' + ', '.join(
                    f'{k}={v}' for k, v in ev.items() if k != 'event'))
        return self._decide()

    def _decide(self) -> list:
        """Once episode ``expected`` has both its statistics (simulator) and its events
        (learner), record it, exactly as the batch runner does, and send the next command."""
        st = self.pending_stats
        e = self.expected
        if st is None or st.episode != e or e not in self.reports:
            return []
        events = self.reports.pop(e)
        self.pending_stats = None
        if st.stage != self.stage[e]:
            self.counts['stage_mismatch'] += 1
            self.log.warning(f'episode {e} ran in stage {st.stage}, but the command said '
                             f'{self.stage[e]} (a command by hand?)')
        self.reward[e], self.steps[e], self.success[e] = st.reward, st.steps, st.success
        before = self.teacher.stage_index
        advanced = self.teacher.record(st.steps, st.success, [ev['event'] for ev in events])
        self.expected = e + 1
        if self.journal is not None:  # before the next command goes out
            self.journal.append(self.journal_line(e, st, events))
        out = []
        if advanced:
            self.log.info(
                f'episode {e}: stage {self.stage_names[before]} ended after '
                f'{e + 1 - self.teacher.stage_starts[-2]} episodes '
                f'({self.teacher.advanced_by}); next: '
                f'{self.stage_names[self.teacher.stage_index]}')
            out.append(self.status())
        return out + self._next()

    # -- waits --------------------------------------------------------------------------------
    def waited(self, now: float) -> float:
        """Seconds since the latest statistics, or since those of episode ``expected``."""
        return now - (self.t_stats if self.pending_stats is None else self.t_pending)

    def missing(self) -> str:
        return ("the simulator's episode_stats" if self.pending_stats is None
                else "the learner's event report")

    def report_overdue(self, now: float, timeout: float) -> list | None:
        """After ``timeout`` s with statistics but no report (its learner died before sending
        it): the episode recorded without learner events, and what that sends (None: nothing
        is overdue)."""
        if self.finished or self.pending_stats is None:
            return None
        since = self.waited(now)
        if since <= timeout:
            return None
        e = self.expected
        self.counts['missing_reports'] += 1
        self.log.warning(f'episode {e}: no learner report {since:.1f} s after its statistics '
                         '(report_timeout); recording it without learner events')
        self.reports[e] = []
        return self._decide()

    def progress(self) -> str:
        lo = max(0, self.expected - 100)
        recent = self.reward[lo:self.expected]
        return (f'episode {self.expected}/{self.budget}, stage '
                f'{self.stage_names[self.teacher.stage_index]}; mean reward of the last '
                f'{len(recent)}: {recent.mean() if len(recent) else float("nan"):.3f}')

    # -- the journal --------------------------------------------------------------------------
    def journal_header(self) -> dict:
        return {'format': JOURNAL_FORMAT, 'seed': self.seed, 'trial': self.trial,
                'curriculum': self.curriculum.name, 'stages': self.stage_names,
                'map': self.gmap.name, 'budget': self.budget}

    def journal_line(self, e: int, st: EpisodeStats, events: list[dict]) -> bytes:
        return (json.dumps(jsonable({
            'e': e, 'steps': st.steps, 'success': st.success, 'reward': st.reward,
            'stage': int(self.stage[e]), 'mask': int(self.masks[e]), 'events': events}),
            separators=(',', ':')) + '\n').encode()

    def replay(self, blob: bytes, where: str) -> int:
        """Rebuild the session from a journal's bytes; the number of bytes to keep of it (all
        but a last line cut short). ConfigError, starting with ``where``, if it is unusable."""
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
        for key, value in self.journal_header().items():
            if header.get(key) != value:
                raise ConfigError(f'{where} line 1: {key} is {header.get(key)!r}, this teacher '
                                  f'has {value!r} (a checkpoint of another run)')
        for i, line in enumerate(lines[1:], start=2):
            self._replay_line(line, f'{where} line {i}')
        if cut:
            self.log.warning(f'{where}: its last line was cut short ({len(cut)} bytes, the '
                             f'teacher was killed while writing it); episode {self.expected} '
                             'is decided again')
        return len(blob) - len(cut)

    def _replay_line(self, line: bytes, where: str) -> None:
        try:
            rec = json.loads(line)
            e, steps, success = rec['e'], rec['steps'], rec['success']
            reward, stage, mask, events = rec['reward'], rec['stage'], rec['mask'], \
                rec['events']
            if not (isinstance(events, list) and all(isinstance(x, dict) and
                                                     'event' in x for x in events)):
                raise TypeError('events')
        except (ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f'{where}: not an episode record ({exc})') from None
        if e != self.expected:
            raise ConfigError(f'{where}: episode {e}, expected {self.expected}')
        if e >= self.budget:
            raise ConfigError(f'{where}: episode {e} is past the budget {self.budget}')
        draw, _ = self.teacher.episode_config()  # as _command drew it
        if draw != mask or self.teacher.stage_index != stage:
            raise ConfigError(
                f'{where}: episode {e} was stage {stage} with door mask {mask}, the replay '
                f'gives stage {self.teacher.stage_index} with mask {draw} (a checkpoint of '
                'another curriculum or seed?)')
        self.masks[e], self.stage[e] = mask, stage
        self.reward[e], self.steps[e], self.success[e] = reward, steps, success
        self.events += events
        self.counts['events'] += len(events)
        self.teacher.record(steps, success, [ev['event'] for ev in events])
        self.expected = e + 1

    # -- the end ------------------------------------------------------------------------------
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

    def result(self, node: str, bad_messages: dict) -> dict:
        """What ``teacher.json`` holds."""
        n = self.expected
        return {
            'node': node, 'map': self.gmap.name, 'curriculum': self.curriculum.source,
            'seed': self.seed, 'trial': self.trial, 'budget': self.budget,
            'episodes': n, 'stages': self.stage_names,
            'stage_starts': list(self.teacher.stage_starts),
            'curriculum_finished': self.teacher.finished,
            'wall_s': time.monotonic() - self.t0, 'agent_steps': int(self.steps[:n].sum()),
            'per_stage': self.per_stage(), 'counts': self.counts, 'resumed': self.resumed,
            'bad_messages': bad_messages,
            'reward': self.reward[:n], 'steps': self.steps[:n], 'success': self.success[:n],
            'stage': self.stage[:n], 'events': self.events,
        }


class TeacherJournal:
    """The journal's file, open for appending: each line goes out with one ``write``, so a kill
    leaves whole lines and at most one cut short. ``log`` has ``warning`` and ``error``."""

    def __init__(self, path: str, fd: int, log: RcutilsLogger) -> None:
        self.path, self.fd, self.log = path, fd, log

    @classmethod
    def start(cls, path: str, session: TeacherSession, log: RcutilsLogger) -> TeacherJournal:
        """A new journal: its header line only (an old file is replaced)."""
        try:
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
            write_text(path, json.dumps(session.journal_header()) + '\n')
            return cls(path, os.open(path, os.O_WRONLY | os.O_APPEND), log)
        except OSError as exc:
            raise ConfigError(f'teacher checkpoint {path}: {exc.strerror}') from None

    @classmethod
    def resume(cls, path: str, session: TeacherSession, log: RcutilsLogger) -> TeacherJournal:
        """Replay the journal into ``session`` and go on appending to it."""
        where = f'teacher checkpoint {path}'
        try:
            with open(path, 'rb') as fh:
                blob = fh.read()
        except FileNotFoundError:
            raise ConfigError(f'{where}: no such file, nothing to resume') from None
        except OSError as exc:
            raise ConfigError(f'{where}: cannot read it ({exc.strerror})') from None
        keep = session.replay(blob, where)
        t = session.teacher
        session.resumed = {'checkpoint': path, 'episodes': session.expected,
                           'cut_line': keep < len(blob), 'stage': t.stage_index}
        log.warning(f'resumed from {path}: {session.expected} episodes replayed, stage '
                    f'{session.stage_names[t.stage_index]}; sending the command of episode '
                    f'{session.expected} again')
        try:
            journal = cls(path, os.open(path, os.O_WRONLY | os.O_APPEND), log)
            os.truncate(path, keep)  # without a last line cut short
        except OSError as exc:
            raise ConfigError(f'teacher checkpoint {path}: {exc.strerror}') from None
        return journal

    def append(self, line: bytes) -> None:
        if self.fd is None:
            return
        try:
            os.write(self.fd, line)
        except OSError as exc:
            self.log.error(f'cannot append to the checkpoint {self.path}: {exc.strerror}; it '
                           'stops here')
            self.close()

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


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
