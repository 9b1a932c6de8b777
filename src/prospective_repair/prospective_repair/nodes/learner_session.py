"""The learner's side of the lock step, without rclpy: what ``learner`` answers, and why.

``LearnerSession.on_observation`` takes an observation's serialized bytes and returns what the
node publishes: the action's bytes, or, after the last observation of an episode, the
episode's ``learner_events`` report (a dict), or None. It keeps the protocol's bookkeeping:

- sequence numbers: a gap is logged and counted; an older seq is stale and ignored;
- repeats: the simulator re-sends an observation whose answer is late (the same seq, episode
  and step); it gets the cached action again, and nothing is learned or drawn twice;
- a restarted simulator: an episode start at a seq already answered (the simulator restarted
  from a state saved just before its last observation) is answered for itself;
- late joins: a learner that starts (or restarts) while the simulator is inside an episode
  starts that episode where it joins; an episode end it never saw the start of is skipped.

Like the node, it sees percepts only: the observation's bytes, never the world.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from std_msgs.msg import Int32MultiArray

from .learner_lane import PlainStepLane
from .messages import ACTION_FIELDS, BadMessage
from .wire import ObservationReader, WireFormat
from ..core.repair import ProspectiveLearner

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable

    import numpy as np
    from rclpy.impl.rcutils_logger import RcutilsLogger

    from ..core.config import LearningConfig


class LearnerSession:
    """The lock-step protocol of one learner. ``log`` has ``info`` and ``warning`` (the node's
    logger); ``bad(topic, reason)`` reports a rejected message (``runtime.BadInputLog``)."""

    def __init__(self, cfg: LearningConfig, rng: np.random.Generator, log: RcutilsLogger,
                 bad: Callable[[str, str], None], compiled: bool = True) -> None:
        self.cfg, self.rng, self.log, self.bad = cfg, rng, log, bad
        self.compiled = compiled
        self.action_wire = WireFormat(Int32MultiArray, ACTION_FIELDS)
        self.read_observation = ObservationReader()
        self.action_bytes = b''
        self.answered = False  # whether action_bytes answers the last observation
        self.learner: ProspectiveLearner | None = None  # made on the first episode start
        self.shape: tuple[int, int, int] | None = None  # width, height, indicator bits
        self.visited: set[int] = set()
        self.last_seq: int | None = None
        self.last_key: tuple[int, int] | None = None  # (episode, step) of that observation
        self.in_episode = False
        self.expect = (0, 0)  # (episode, step) of the next observation within an episode
        self.events_sent = 0
        self.lane: PlainStepLane | None = None  # made with the learner, if compiled
        self.counts = {'observations': 0, 'actions': 0, 'episodes': 0, 'gaps': 0,
                       'missing_observations': 0, 'duplicates': 0, 'stale': 0,
                       'restarts': 0, 'cut_episodes': 0, 'late_joins': 0,
                       'compiled_steps': 0}
        self.t_obs = time.monotonic()  # when the latest observation came
        # (observations, process CPU, thread CPU) at the 1,000th and at the latest 1,000th
        self.cpu_marks: list[tuple[int, float, float] | None] = [None, None]

    def resume(self, learner: ProspectiveLearner, events_sent: int,
               visited: Iterable[int]) -> None:
        """Go on with a learner restored from a checkpoint."""
        self.learner = learner
        self.shape = (learner.width, learner.height, learner.n_indicators)
        self._make_lane()
        self.events_sent = events_sent
        self.visited = set(visited)

    def on_observation(self, msg: bytes) -> bytes | dict | None:
        """The answer to one observation: the action's bytes, the episode's report (a dict,
        after its last observation) or None (nothing to answer)."""
        n = self.counts['observations'] = self.counts['observations'] + 1
        if n % 1000 == 0:  # CPU marks for the report (process, this thread)
            self.cpu_marks[n > 1000] = (n, time.process_time(), time.thread_time())
        self.t_obs = time.monotonic()
        lane = self.lane
        if lane is not None and lane.armed:
            out = lane.step(msg)
            if out is not None:
                self.counts['actions'] += 1
                return out
            self._take_back()
        try:
            obs = self.read_observation(msg)
        except BadMessage as exc:
            self.bad('observation', str(exc))
            return None
        p = obs.percept
        if self.last_seq is not None and obs.seq <= self.last_seq:
            if obs.seq == self.last_seq and (p.episode, p.step) == self.last_key:
                self.counts['duplicates'] += 1  # re-sent: answer again, learn nothing
                return self.action_bytes if self.answered else None
            # Not the observation answered last: a simulator restarted from a state saved
            # before its last observation starts the cut episode again, maybe at the same seq.
            if not p.episode_start:
                self.counts['stale'] += 1
                self.bad('observation', f'seq {obs.seq} is older than seq {self.last_seq}')
                return None
            self.counts['restarts'] += 1
            self.log.warning(f'observation seq went back from {self.last_seq} to {obs.seq} at '
                             'an episode start: simulator restarted?')
        shape = (obs.width, obs.height, len(p.indicators))
        if self.shape is not None and shape != self.shape:
            self.bad('observation', f'world of {shape[0]} x {shape[1]} with {shape[2]} '
                     f'indicators, but the learner was built for {self.shape}')
            return None
        # An episode starts at its first observation, or wherever a learner joins (late, or
        # restarted while the simulator kept its episode).
        starts = p.episode_start or not self.in_episode
        if starts and p.episode_end:  # the last observation of an episode we did not see
            self.last_seq, self.last_key, self.answered = obs.seq, (p.episode, p.step), False
            return None
        if starts:
            if self.in_episode:
                self.counts['cut_episodes'] += 1
                self.log.warning(f'episode {self.expect[0]} ended without its last observation')
            elif not p.episode_start:
                self.counts['late_joins'] += 1
                self.log.warning(f'joined episode {p.episode} at step {p.step}: starting from '
                                 'here')
            if self.learner is None:
                self._make_learner(shape)
            if obs.stage != self.learner.stage:
                self.learner.set_stage(obs.stage)
        elif (p.episode, p.step) != self.expect:
            self.bad('observation', f'seq {obs.seq} is episode {p.episode} step {p.step}, '
                     f'expected episode {self.expect[0]} step {self.expect[1]}')
            return None
        if self.last_seq is not None and obs.seq > self.last_seq + 1:
            missed = obs.seq - self.last_seq - 1
            self.counts['gaps'] += 1
            self.counts['missing_observations'] += missed
            self.log.warning(f'sequence gap: {missed} observations missing before seq {obs.seq}')
        self.last_seq, self.last_key = obs.seq, (p.episode, p.step)
        self.visited.add(p.y * obs.width + p.x)
        d = self.learner.start_episode(p) if starts else self.learner.step(p)
        if d is None:
            self.in_episode = False
            self.answered = False
            self.counts['episodes'] += 1
            return self._report(p.episode)
        self.in_episode = True
        self.expect = (p.episode, p.step + 1)
        w = d.watch
        self.action_bytes = self.action_wire.encode(
            (obs.seq, p.episode, p.step, d.action, -1, -1, -1) if w is None else
            (obs.seq, p.episode, p.step, d.action, w.x, w.y, w.bit))
        self.answered = True
        self.counts['actions'] += 1
        if self.lane is not None:  # (made at the first episode start, after `lane` was read)
            self.lane.arm(self.learner, self.last_seq, self.expect, d.watch)
        return self.action_bytes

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
        """Bring the session and the learner up to date (the lane's steps), before reading
        them."""
        if self.lane is not None and self.lane.armed:
            self._take_back()

    def _make_learner(self, shape: tuple[int, int, int]) -> None:
        width, height, k = shape
        self.shape = shape
        self.learner = ProspectiveLearner(width, height, k, self.cfg, self.rng)
        self.learner.set_stage(0)
        self._make_lane()
        self.log.info(f'learning on a {width} x {height} world with {k} indicator bits per cell')

    def _make_lane(self) -> None:
        if self.compiled:
            self.lane = PlainStepLane(*self.shape)

    def _report(self, episode: int) -> dict:
        """One report per episode: the events since the last one (the teacher decides on
        them, as the batch runner's ``Teacher.record`` does), tagged with the stage."""
        lr = self.learner
        new = [{**ev, 'stage': lr.stage} for ev in lr.events[self.events_sent:]]
        self.events_sent = len(lr.events)
        for ev in new:
            if ev['event'] not in ('failure', 'greedy_probe'):
                self.log.info(f'{ev["event"]} at episode {ev["episode"]}')
        return {'episode': episode, 'stage': lr.stage, 'mode': lr.mode, 'events': new}

    def cpu_report(self) -> dict:
        first, last = self.cpu_marks
        if first is None or last is None:
            return {'cpu_us_per_observation_after_warmup': None,
                    'main_thread_cpu_us_per_observation_after_warmup': None}
        n = last[0] - first[0]
        return {'cpu_us_per_observation_after_warmup': (last[1] - first[1]) / n * 1e6,
                'main_thread_cpu_us_per_observation_after_warmup': (last[2] - first[2]) / n * 1e6}
