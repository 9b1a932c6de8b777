"""Prospective repair: Algorithm 1 of Ou & Grupen, as a learner driven one step at a time.

The learner sees ``Percept`` objects only (SPEC section 2). Its schema is the general policy pi on
(x, y) plus a list of contingencies; executing both is the hybrid policy pi'. The steps follow the
paper's Algorithm 1:

1-2. Learn pi with Q-learning on (x, y) in the teacher's first, simple context.
3.   Execute pi' until it fails repeatedly; the data set D holds, per episode, the auxiliary
     percepts (indicator bits first seen in each cell) and whether pi' succeeded.
4.   Fit a C4.5-style tree (scikit-learn, entropy criterion) on D; its root split is the percept
     g: an indicator (cell, bit) and the value for which g accepts (predicts success).
5.   The subgoal MDP <S, A, R'>: same states and actions, R' paid when the watched indicator is
     restored to the value g accepts (SPEC P1).
6-8. For the states where g rejects (the candidate triggers: the cells along pi whose indicator
     splits D like g does), learn a compensatory policy pi_g starting from each; keep the trigger
     whose measured path is shortest (SPEC P2).
9.   Merge pi_g into pi' as a contingency that fires wherever its percept rejects, from the chosen
     trigger onward along pi (SPEC P9); nested contingencies stack. Loop back to 3.

Every decision is returned as plain data (``events``, ``repairs``) for nodes to publish and
tests to check. pi keeps learning only in the first context and after a contingency restored its
percept (SPEC P10).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections import deque
from dataclasses import asdict, dataclass, field

import numpy as np
from sklearn.tree import DecisionTreeClassifier

from .config import LearningConfig
from .qlearning import epsilon_greedy, init_q, q_update
from .world import Percept, Watch

ACQUIRE, EXECUTE, REPAIR = 'acquire', 'execute', 'repair'


@dataclass(slots=True)
class Decision:
    """What the learner sends the world: an action and, while a contingency runs, the indicator
    it keeps in view. (Built once per step: not frozen, which costs about 1 us more.)"""

    action: int
    watch: Watch | None = None


@dataclass(frozen=True)
class PlainSteps:
    """``ProspectiveLearner.plain_steps``: pi's last (state, action), whether pi backs up and the
    epsilon of its choice, and the episode's first visits so far (cell -> step)."""

    s: int
    a: int
    learn: bool
    epsilon: float
    first_step: dict[int, int]


@dataclass
class EpisodeTrace:
    """What one episode taught the learner: outcome and the percepts it keeps for D."""

    steps: int
    success: bool
    failed: bool  # over the failure budget or capped
    first_step: dict[int, int]  # cell -> step of first visit
    first_bits: dict[int, int]  # cell -> packed indicator bits seen on that visit


@dataclass
class Candidate:
    """A state where g rejects, with what learning pi_g from it measured."""

    x: int
    y: int
    bit: int
    order: float  # mean step at which successful episodes reached it (its place along pi)
    lengths: list[int] = field(default_factory=list)  # pi_g sub-episode lengths from here
    restore_steps: list[int] = field(default_factory=list)  # episode step of each restore
    last_path: list[tuple[int, int]] = field(default_factory=list)

    def measured(self, last: int) -> float | None:
        """Mean steps from the episode start until the percept was restored, over the last
        ``last`` sub-episodes from this trigger: the cost of repairing here (P2)."""
        if len(self.restore_steps) < last:
            return None
        return float(np.mean(self.restore_steps[-last:]))


@dataclass
class TreeResult:
    """Step 4: the classifier g learned from D."""

    x: int
    y: int
    bit: int
    reject_value: int  # g rejects (predicts failure) when the indicator reads this
    depth: int
    leaves: int
    accuracy: float  # on D
    n_success: int
    n_failure: int
    n_features: int


@dataclass
class Contingency:
    """A merged compensatory policy: what arms it, where it fires, and pi_g itself.

    It is armed when the robot reads one of its features (cell, bit) at the rejecting value,
    disarmed when it reads one at the accepted value, and fires when armed in its zone: the
    cells along pi from the chosen trigger onward (P9). While it runs it watches the indicator
    that armed it (P1).
    """

    index: int
    reject_value: int
    features: dict[int, int]  # cell -> indicator bit: every candidate, the percepts that arm it
    zone: frozenset[int]  # cells along pi from the trigger onward
    trigger: tuple[int, int, int]  # (x, y, bit)
    q: np.ndarray  # pi_g on (x, y)
    measured_steps: float | None = None  # steps from the start until restored, via the trigger
    measured_length: float | None = None  # pi_g's own path length from the trigger
    activations: int = 0


@dataclass
class RepairRecord:
    """One pass of steps 3-9, as plain data."""

    index: int
    failure_episodes: list[int]
    tree_episode: int
    tree: TreeResult | None = None
    candidates: list[Candidate] = field(default_factory=list)
    schedule: list[int] = field(default_factory=list)  # candidates pi_g was learned from
    chosen: int | None = None  # index into candidates
    merged_episode: int | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        for c in d['candidates']:
            c.pop('last_path', None)
        d['episodes_detect'] = len(self.failure_episodes)
        d['episodes_learn'] = (None if self.merged_episode is None
                               else self.merged_episode - self.tree_episode)
        return d


@dataclass
class _Active:
    contingency: Contingency
    watch: Watch
    start_step: int
    candidate: Candidate | None = None
    path: list[tuple[int, int]] = field(default_factory=list)
    transitions: list[tuple[int, int, float, int]] = field(default_factory=list)


class ProspectiveLearner:
    """The robot of Algorithm 1. Call ``set_stage`` when the teacher changes the context, then per
    episode ``start_episode(percept)`` and ``step(percept)`` until it returns None."""

    def __init__(self, width: int, height: int, n_indicators: int, cfg: LearningConfig,
                 rng: np.random.Generator):
        self.width, self.height, self.n_indicators = width, height, n_indicators
        self.cfg, self.qc, self.rc = cfg, cfg.q_learning, cfg.repair
        self.rng = rng
        self.n_cells = width * height
        self.pi = init_q(self.n_cells, self.qc, rng)  # the general policy pi
        self.pi_frozen: np.ndarray | None = None
        self.contingencies: list[Contingency] = []
        self.repairs: list[RepairRecord] = []
        self.events: list[dict] = []
        self.mode = ACQUIRE
        self.stage = 0
        self.episode = -1
        self.learning = True
        self.acquired = False  # a greedy probe of pi reached the goal
        self.epsilon = self.qc.epsilon
        self._streak = 0
        self._last_probe = -10**9
        self._snapshot: deque[EpisodeTrace] = deque(maxlen=self.rc.snapshot)
        self._recent: deque[EpisodeTrace] = deque(maxlen=self.rc.success_memory)
        self._baseline: deque[int] = deque(maxlen=self.rc.baseline_window)
        self._failures: list[tuple[int, EpisodeTrace]] = []
        self._repair: _RepairState | None = None
        self._ep: _EpisodeState | None = None

    # -- the teacher's signal -------------------------------------------------------------------
    def set_stage(self, index: int) -> None:
        """The teacher changed the context. Only the fact of a change is used: after the first
        context, pi is frozen (step 2 is done) and the schema is executed (step 3)."""
        self.stage = index
        if index > 0 and self.mode == ACQUIRE:
            self.mode = EXECUTE
            self.pi_frozen = self.pi.copy()  # pi as step 2 left it (the paper's Figure 5)
            self._event('general_policy_frozen', baseline_steps=float(np.mean(self._baseline))
                        if self._baseline else None)

    def begin_episode(self) -> bool:
        """Count a new episode; True if it is a greedy probe of pi (P7): in the first context,
        once ``probe_after`` episodes in a row succeeded, every ``probe_every``-th episode runs
        pi greedily without learning, to tell the teacher whether pi itself reaches the goal."""
        self.episode += 1
        probe = (self.mode == ACQUIRE and self.learning and not self.acquired
                 and self._streak >= self.rc.probe_after
                 and self.episode - self._last_probe >= self.rc.probe_every)
        if probe:
            self._last_probe = self.episode
        return probe

    def failure_budget(self) -> float:
        """Steps after which an episode counts as a failure (SPEC P8)."""
        if not self._baseline:
            return math.inf
        return self.rc.failure_factor * float(np.mean(self._baseline))

    # -- stepping ---------------------------------------------------------------------------------
    def start_episode(self, p: Percept) -> Decision:
        self._ep = _EpisodeState(budget=self.failure_budget(), probe=self.begin_episode())
        if self.mode == REPAIR:
            self._ep.designated = self._repair.next_designated()
        self._record(p)
        return self._decide(p)

    def step(self, p: Percept) -> Decision | None:
        """Learn from the last transition, then decide; None once the episode has ended."""
        ep = self._ep
        cell = p.y * self.width + p.x
        top = ep.controller
        if top is None:
            # pi learns in the first context, and after a contingency restored its percept
            # while no contingency is armed (a door pi knows nothing of may be shut, P10).
            if self.learning and not ep.probe and (
                    self.mode == ACQUIRE or (ep.pi_learns and not ep.armed)):
                q_update(self.pi, ep.s, ep.a, p.reward, cell, p.reached_goal, self.qc)
        else:
            restored = p.watched >= 0 and p.watched != top.contingency.reject_value
            r = p.reward + (self.rc.subgoal_reward if restored else 0.0)
            if self.learning:
                q_update(top.contingency.q, ep.s, ep.a, r, cell, restored or p.reached_goal,
                         self.qc)
                top.transitions.append((ep.s, ep.a, r, cell))
            top.path.append((p.x, p.y))
            if restored:
                self._finish_activation(top, p)
        self._record(p)
        if p.episode_end:
            self._end_episode(p)
            return None
        if not ep.failed and p.step > ep.budget and self.mode == EXECUTE:
            ep.failed = True
        return self._decide(p)

    # -- plain steps, for a compiled caller ----------------------------------------------------
    def plain_steps(self) -> PlainSteps | None:
        """What the next steps need while they are plain Q-learning steps of pi: the first
        context, mid-episode, no contingency anywhere. Then ``step`` only backs up pi (unless
        learning is off or this is a greedy probe), records a cell's first visit and draws pi's
        epsilon-greedy action, so a caller may make those steps itself (the learner node's
        compiled lane) and hand the result back with ``plain_steps_done``. None otherwise."""
        ep = self._ep
        if (self.mode != ACQUIRE or ep is None or ep.s < 0 or self.contingencies
                or self._repair is not None or ep.stack or ep.monitor is not None
                or ep.controller is not None):
            return None
        return PlainSteps(s=ep.s, a=ep.a, learn=self.learning and not ep.probe,
                          epsilon=0.0 if ep.probe else self.epsilon, first_step=ep.first_step)

    def plain_steps_done(self, s: int, a: int, first_visits: list[tuple[int, int, int]]) -> None:
        """Take back the state after plain steps made by a caller: the last (state, action),
        and the cells first visited meanwhile, in visit order, as (cell, step, packed bits)."""
        ep = self._ep
        ep.s, ep.a = s, a
        for cell, step, bits in first_visits:
            ep.first_step[cell] = step
            ep.first_bits[cell] = bits

    def _decide(self, p: Percept) -> Decision:
        ep = self._ep
        cell = p.y * self.width + p.x
        self._maybe_fire(p, cell)
        top = ep.stack[-1] if ep.stack else None
        q = self.pi if top is None else top.contingency.q
        a = epsilon_greedy(q[cell], 0.0 if ep.probe else self.epsilon, self.rng)
        ep.s, ep.a, ep.controller = cell, a, top
        if top is not None:
            return Decision(a, top.watch)
        return Decision(a, None if ep.monitor is None else ep.monitor.watch)

    def _maybe_fire(self, p: Percept, cell: int) -> None:
        """Arm on a rejecting reading, disarm on an accepting one, fire when armed in the zone
        (P9). One that fires while another runs is stacked on it (a button behind a door)."""
        ep = self._ep
        mon = ep.monitor
        if not ep.stack and mon is not None and p.watched == mon.contingency.reject_value:
            # The percept it restored was lost again (a step back onto the button, P9).
            ep.monitor = None
            mon.contingency.activations += 1
            ep.stack.append(_Active(mon.contingency, mon.watch, p.step))
            return
        order = self._firing_order()
        if not order:  # nothing learned yet (stage 1)
            return
        running = {id(a.contingency) for a in ep.stack}
        # Only a contingency learned before the running one may interrupt it: pi_g of the running
        # one was learned in a world where the older percepts accepted (a button behind a door),
        # never the other way round.
        below = ep.stack[-1].contingency.index if ep.stack else None
        fire = None
        for c in order:
            bit = c.features.get(cell)
            if bit is not None:
                if p.indicators[bit] == c.reject_value:
                    ep.armed[id(c)] = Watch(p.x, p.y, bit)
                else:
                    ep.armed.pop(id(c), None)
            if (fire is None and id(c) not in running and id(c) in ep.armed
                    and cell in self._zone(c) and (below is None or c.index < below)):
                fire = c
        if fire is not None:
            act = _Active(fire, ep.armed[id(fire)], p.step)
            if self._repair is not None and fire is self._repair.contingency:
                act.candidate = self._repair.candidates[ep.designated]
            fire.activations += 1
            ep.stack.append(act)
            ep.fired = True
            ep.monitor = None

    def _firing_order(self) -> list[Contingency]:
        if self._repair is not None:
            return [*self.contingencies, self._repair.contingency]
        return self.contingencies

    def _zone(self, c: Contingency) -> frozenset[int]:
        if self._repair is not None and c is self._repair.contingency:
            return self._repair.zones[self._ep.designated]
        return c.zone

    def _finish_activation(self, act: _Active, p: Percept) -> None:
        """The watched percept is restored: R' was paid; replay the sub-episode backwards so the
        value of restoring reaches its start (``replay``), and hand control back."""
        ep = self._ep
        # Contingencies this one interrupted are dropped: they fire again from their own zone,
        # which pi passes on its way, rather than running pi_g from where this one left off.
        ep.stack.clear()
        if self.learning and self.rc.replay_sweeps:
            replay = dataclasses.replace(self.qc, alpha=self.rc.replay_alpha)
            for _ in range(self.rc.replay_sweeps):
                for i, (s, a, r, s2) in enumerate(reversed(act.transitions)):
                    q_update(act.contingency.q, s, a, r, s2, i == 0, replay)
        if act.candidate is not None and not ep.measured:
            act.candidate.lengths.append(p.step - act.start_step)
            act.candidate.restore_steps.append(p.step)
            act.candidate.last_path = act.path
            ep.measured = True
        ep.armed.pop(id(act.contingency), None)
        ep.monitor = act  # keep the restored indicator in view for the rest of the episode
        ep.pi_learns = True  # the world matches what pi assumes again (P10)

    def _record(self, p: Percept) -> None:
        ep = self._ep
        cell = p.y * self.width + p.x
        if cell not in ep.first_step:
            ep.first_step[cell] = p.step
            bits = 0
            for i, b in enumerate(p.indicators):
                bits |= b << i
            ep.first_bits[cell] = bits

    # -- episode ends: steps 3, 4 and 9 ----------------------------------------------------------
    def _end_episode(self, p: Percept) -> None:
        ep = self._ep
        if not self.learning:
            return
        for act in ep.stack:  # an activation cut off by the cap still measured its candidate
            if act.candidate is not None and not ep.measured:
                act.candidate.lengths.append(p.step - act.start_step)
                act.candidate.restore_steps.append(self.cfg.world.step_cap)
                ep.measured = True
        failed = ep.failed or not p.reached_goal
        trace = EpisodeTrace(p.step, p.reached_goal, failed, ep.first_step, ep.first_bits)
        # A failure in an episode where a contingency fired is that contingency's, not pi's.
        self.absorb(trace, pi_failed=failed and not ep.fired, probe=ep.probe)

    def absorb(self, trace: EpisodeTrace, pi_failed: bool | None = None,
               probe: bool = False) -> None:
        """Bookkeeping at an episode's end (also used for episodes run by the fast kernel)."""
        if self.mode == ACQUIRE:
            if probe:
                self._event('greedy_probe', success=trace.success, steps=trace.steps)
                if trace.success:
                    self.acquired = True
                    self._event('general_policy_acquired', greedy_steps=trace.steps)
            elif trace.success:
                self._streak += 1
                self._snapshot.append(trace)
                self._baseline.append(trace.steps)
            else:
                self._streak = 0
        elif self.mode == EXECUTE:
            if not trace.failed:
                self._recent.append(trace)
                self._baseline.append(trace.steps)
                self._failures.clear()
            elif pi_failed is None or pi_failed:
                self._failures.append((self.episode, trace))
                self._event('failure', steps=trace.steps, budget=self.failure_budget(),
                            consecutive=len(self._failures))
                if len(self._failures) >= self.rc.repeated_failures:
                    self._start_repair()  # again after every further failure until g is found
            else:
                self._event('contingency_failed', steps=trace.steps)
        elif self.mode == REPAIR:
            self._repair.episode_done()
            if self._repair.done():
                self._merge()

    def _start_repair(self) -> None:
        """Steps 3-5: D from the schema's successes and its repeated failures, then g."""
        record = RepairRecord(index=len(self.repairs),
                              failure_episodes=[e for e, _ in self._failures],
                              tree_episode=self.episode)
        self.repairs.append(record)
        failures = [t for _, t in self._failures]
        found = fit_classifier([*self._snapshot, *self._recent], failures, self.width,
                               self.n_indicators, self.rc, self.rng)
        if found is None:
            # Keep the failures: D grows until some percept separates it (step 3 goes on).
            self.repairs.pop()
            self._event('no_percept_found', failures=len(failures))
            return
        self._failures = []
        record.tree, record.candidates, order = found
        self._event('tree_learned', repair=record.index, **asdict(record.tree),
                    candidates=len(record.candidates))
        features: dict[int, int] = {}
        for c in record.candidates:
            features.setdefault(c.y * self.width + c.x, c.bit)
        pi_g = Contingency(index=len(self.contingencies), reject_value=record.tree.reject_value,
                           features=features, zone=frozenset(),
                           trigger=(record.tree.x, record.tree.y, record.tree.bit),
                           q=init_q(self.n_cells, self.qc, self.rng))
        self._repair = _RepairState(record, pi_g, order, self.width, self.rc,
                                    good_enough=self.failure_budget())
        record.schedule = self._repair.schedule
        self.mode = REPAIR

    def _merge(self) -> None:
        """Steps 8-9: keep the trigger whose measured path is shortest; merge pi_g into pi'."""
        rs = self._repair
        record = rs.record
        last = self.rc.measure_last
        scored = [(c.measured(last), i) for i, c in enumerate(record.candidates)
                  if c.measured(last) is not None]
        best = min(scored)[1] if scored else rs.schedule[0]
        record.chosen = best
        record.merged_episode = self.episode + 1
        c = rs.contingency
        c.zone = rs.zones[best]
        chosen = record.candidates[best]
        c.trigger = (chosen.x, chosen.y, chosen.bit)
        c.measured_steps = chosen.measured(last)
        c.measured_length = (float(np.mean(chosen.lengths[-last:])) if chosen.lengths
                             else None)
        self.contingencies.append(c)
        self._repair = None
        self.mode = EXECUTE
        self._event('contingency_added', repair=record.index, contingency=c.index,
                    trigger=list(c.trigger), measured_steps=c.measured_steps,
                    measured_length=c.measured_length, zone_cells=len(c.zone))

    def _event(self, kind: str, **data) -> None:
        self.events.append({'event': kind, 'episode': self.episode, **data})

    # -- evaluation -----------------------------------------------------------------------------
    def frozen(self, rng: np.random.Generator, epsilon: float) -> ProspectiveLearner:
        """A copy that executes the current hybrid policy pi' without learning."""
        twin = copy.copy(self)
        twin.rng, twin.epsilon, twin.learning = rng, epsilon, False
        twin.events, twin._ep = [], None
        twin.mode = EXECUTE if self.mode == REPAIR else self.mode
        twin._repair = None
        twin.contingencies = [copy.copy(c) for c in self.contingencies]
        return twin

    def summary(self) -> dict:
        return {'mode': self.mode, 'contingencies': [
            {'index': c.index, 'trigger': list(c.trigger), 'reject_value': c.reject_value,
             'measured_steps': c.measured_steps, 'measured_length': c.measured_length,
             'zone_cells': len(c.zone), 'features': len(c.features)}
            for c in self.contingencies], 'repairs': [r.to_dict() for r in self.repairs]}


@dataclass
class _EpisodeState:
    s: int = -1
    a: int = -1
    controller: _Active | None = None
    stack: list[_Active] = field(default_factory=list)
    armed: dict[int, Watch] = field(default_factory=dict)
    monitor: _Active | None = None  # the last restored activation, still watched
    pi_learns: bool = False
    failed: bool = False
    fired: bool = False
    measured: bool = False
    designated: int = 0
    budget: float = math.inf
    probe: bool = False
    first_step: dict[int, int] = field(default_factory=dict)
    first_bits: dict[int, int] = field(default_factory=dict)


class _RepairState:
    """Steps 6-8 in progress: "local adjustments whose scope expands" (the paper). pi_g is
    learned from the candidate nearest the failure first, then from candidates further back
    along pi, ``rounds`` episodes each, until ``patience`` candidates in a row measure no better
    than the best so far and the best repairs within the failure budget. Without such a best
    after ``max_candidates`` candidates, the search starts again from the nearest, up to
    ``max_repair_episodes`` in all."""

    def __init__(self, record: RepairRecord, contingency: Contingency, order: dict[int, float],
                 width: int, rc, good_enough: float = math.inf):
        self.record, self.contingency, self.rc = record, contingency, rc
        self.good_enough = good_enough
        self.candidates = record.candidates
        # The zone of candidate i: every cell of D whose place along pi is not before it.
        self.zones = [frozenset(cell for cell, o in order.items() if o >= c.order)
                      | {c.y * width + c.x} for c in self.candidates]
        self.schedule: list[int] = []  # candidates tried so far, nearest the failure first
        self._next = len(self.candidates) - 1
        self._episodes_here = 0
        self._best = math.inf
        self._worse = 0
        self.episodes = 0
        self._done = not self.candidates

    def next_designated(self) -> int:
        if self._episodes_here == 0:
            self.schedule.append(self._next)
        self._episodes_here += 1
        return self._next

    def episode_done(self) -> None:
        """After each repair episode: move on to the next candidate back, or stop."""
        if self._episodes_here < self.rc.rounds:
            return
        measured = self.candidates[self._next].measured(self.rc.measure_last)
        if measured is not None and measured < self._best:
            self._best, self._worse = measured, 0
        else:
            self._worse += 1
        self._next -= 1
        self._episodes_here = 0
        self.episodes += self.rc.rounds
        settled = self._worse >= self.rc.patience and self._best <= self.good_enough
        exhausted = self._next < 0 or len(self.schedule) % self.rc.max_candidates == 0
        if exhausted and not settled:
            self._next, self._worse = len(self.candidates) - 1, 0  # widen again, from the start
        self._done = (settled or self.episodes >= self.rc.max_repair_episodes
                      or (exhausted and self._best <= self.good_enough))

    def done(self) -> bool:
        return self._done


def stump_accuracy(x: np.ndarray, y: np.ndarray, reject_value: int) -> float:
    """How well "reads reject_value" predicts failure (y == 0), on the rows where x is seen."""
    ok = ~np.isnan(x)
    if not ok.any():
        return 0.0
    return float(np.mean((x[ok] == reject_value) == (y[ok] == 0)))


def fit_classifier(successes: list[EpisodeTrace], failures: list[EpisodeTrace], width: int,
                   n_indicators: int, rc, rng: np.random.Generator
                   ) -> tuple[TreeResult, list[Candidate], dict[int, float]] | None:
    """Step 4 on data set D: the percept g that separates success from failure, the candidate
    triggers (every feature along pi that splits D as g does) in path order, and the place along
    pi (mean first-visit step in the successes) of every cell in D."""
    if not successes or not failures or n_indicators == 0:
        return None
    rows = [*successes, *failures]
    y = np.array([1] * len(successes) + [0] * len(failures))

    def coverage(traces: list[EpisodeTrace]) -> dict[int, float]:
        counts: dict[int, int] = {}
        for t in traces:
            for cell in t.first_bits:
                counts[cell] = counts.get(cell, 0) + 1
        return {c: n / len(traces) for c, n in counts.items()}

    cov_s, cov_f = coverage(successes), coverage(failures)
    cells = sorted(c for c in cov_f if cov_f[c] >= rc.coverage
                   and cov_s.get(c, 0) >= rc.success_coverage)
    if not cells:
        return None
    X = np.full((len(rows), len(cells) * n_indicators), np.nan)
    for r, t in enumerate(rows):
        for j, cell in enumerate(cells):
            bits = t.first_bits.get(cell)
            if bits is not None:
                for b in range(n_indicators):
                    X[r, j * n_indicators + b] = (bits >> b) & 1
    # A reading that never changes carries no signal; left in, the tree splits on whether the
    # cell was visited at all (its missing values), not on what its indicator showed.
    for j in range(X.shape[1]):
        seen = X[~np.isnan(X[:, j]), j]
        if seen.size == 0 or seen.min() == seen.max():
            X[:, j] = np.nan
    if np.isnan(X).all():
        return None
    tree = DecisionTreeClassifier(criterion='entropy', max_depth=rc.tree_max_depth,
                                  random_state=int(rng.integers(2**31 - 1)))
    tree.fit(X, y)
    t = tree.tree_
    root = int(t.feature[0])
    if root < 0:
        return None
    # The child whose rows are mostly failures tells which reading g rejects.
    left, right = t.children_left[0], t.children_right[0]
    fail_share = [t.value[c][0][0] / t.value[c][0].sum() for c in (left, right)]
    reject_value = 0 if fail_share[0] > fail_share[1] else 1
    best = stump_accuracy(X[:, root], y, reject_value)
    seen = ~np.isnan(X[:, root])
    if best <= max(np.mean(y[seen] == 0), np.mean(y[seen] == 1)):
        return None  # g predicts no better than "always the majority": no percept found
    order = {}  # a cell's place along pi: its mean first-visit step when pi succeeds
    for cell in cells:
        steps = [s.first_step[cell] for s in successes if cell in s.first_step]
        order[cell] = float(np.mean(steps))
    candidates = []
    for j in range(X.shape[1]):
        col = X[:, j]
        ok = ~np.isnan(col)
        if (y[ok] == 0).sum() < min(2, len(failures)) or (y[ok] == 1).sum() < 2:
            continue
        if stump_accuracy(col, y, reject_value) >= best - 1e-9:
            cell, bit = cells[j // n_indicators], j % n_indicators
            candidates.append(Candidate(cell % width, cell // width, bit, order[cell]))
    candidates.sort(key=lambda c: (c.order, c.y, c.x, c.bit))
    cell = cells[root // n_indicators]
    result = TreeResult(x=cell % width, y=cell // width, bit=root % n_indicators,
                        reject_value=reject_value, depth=int(tree.get_depth()),
                        leaves=int(tree.get_n_leaves()), accuracy=float(tree.score(X, y)),
                        n_success=len(successes), n_failure=len(failures),
                        n_features=int(X.shape[1]))
    return result, candidates, order
