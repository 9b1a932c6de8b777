"""Prospective repair: Algorithm 1 of Ou & Grupen, as a learner driven one step at a time.

The learner sees ``Percept`` objects only (SPEC section 2). Its schema is a tree of policies on
(x, y): the general policy pi at the root, and below any policy the contingencies merged into it,
each with its own compensatory policy pi_g, which may have contingencies of its own (a button
behind another door). Executing the tree is the hybrid policy pi'. The steps follow the paper's
Algorithm 1, applied to every policy of the tree in the same way:

1-2. Learn pi with Q-learning on (x, y) in the teacher's first, simple context.
3.   Execute pi' and judge every activation of every policy against what that policy cost in the
     context it was learned in (its own steps, exploration on). When a policy fails repeatedly
     (a failure *rate*, P11), its data set D holds, per activation, the auxiliary percepts
     (indicator bits first seen in each cell) and whether the activation succeeded.
4.   Fit a C4.5-style tree (scikit-learn, entropy criterion) on D; its root split is the percept
     g: an indicator (cell, bit) and the value for which g accepts (predicts success). The split
     must be significant (a one-sided Fisher test over the features that vary).
5.   The subgoal MDP <S, A, R'>: same states and actions, R' paid when the watched indicator is
     restored to the value g accepts (SPEC P1).
6-8. For the states where g rejects (the candidate triggers: the cells along the failing policy
     whose indicator reads like g's), learn one compensatory policy pi_g, starting from one
     candidate at a time. The search widens from the failure backwards until the first restore
     shows where the percept is restored, then measures the candidates in the order of a lower
     bound on their cost (their place along the policy plus the grid distance to that cell),
     until no unmeasured one can beat the best measured (SPEC P2, P14).
9.   Merge pi_g into the failing policy as a contingency that fires wherever its percept rejects,
     from the chosen trigger onward along that policy (SPEC P9). Loop back to 3: a contingency
     that fails repeatedly is repaired like pi (P13), and its own contingencies interrupt it.

Every decision is returned as plain data (``events``, ``repairs``) for nodes to publish and
tests to check. Once a policy is part of the schema it only learns what raises its values along
its own path (SPEC P3, P10).
"""

from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import asdict, dataclass, field
from itertools import islice

import numpy as np
from scipy.stats import fisher_exact
from sklearn.tree import DecisionTreeClassifier

from .config import LearningConfig, RepairConfig
from .draws import DrawBlock
from .qlearning import init_q
from .rules import backup_py, choose_py, NAN_ROW, replay_py
from .world import Percept, Watch

ACQUIRE, EXECUTE, REPAIR = 'acquire', 'execute', 'repair'
PI = -1  # the parent of a contingency merged into pi itself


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


@dataclass(eq=False)
class PlainRun:
    """``ProspectiveLearner.plain_run``: the state the compiled executor (``executor.py``) needs
    to make the hybrid policy's plain steps, as arrays it updates in place, and what it logs
    for ``plain_run_done``. A plain step is one in which the acting policy (pi, or a pi_g on
    its way to restore its percept) backs up, notes first visits, arms contingencies and
    chooses, and nothing else happens: no restore, no firing, no budget overrun, no episode
    end, no change of exploration. The executor declines any other step, changing nothing."""

    q: np.ndarray  # the acting policy's Q table
    path: np.ndarray  # uint8[cell]: its path, where it learns raise-only (P10)
    features: np.ndarray  # int64[contingency, cell]: the indicator bit that arms it there, or -1
    reject: np.ndarray  # int64[contingency]: the reading it rejects
    armed: np.ndarray  # int64[contingency]: cell * 16 + bit of its arming watch, or -1
    fire: np.ndarray  # int64[k]: the contingencies that may take over, in order (_fireable)
    zones: np.ndarray  # uint8[k, cell]: their zones
    seen: np.ndarray  # int64[frame, cell]: the running activations' first visits (-1: none)
    start: np.ndarray  # int64[frame]: the episode step at which each took control
    ist: np.ndarray  # int64 slots (I_*)
    fst: np.ndarray  # float64 slots (F_*)
    cells: np.ndarray  # log: the cell of each plain step made
    prev: np.ndarray  # log: int64[step, 2], the (state, action) it backed up
    rewards: np.ndarray  # log: the reward of each step
    visits: np.ndarray  # log: int64[visit, 4], (frame, cell, step, bits) of first visits
    source: tuple  # the learner's random numbers (draws.DrawBlock.source)
    contingencies: list  # the Contingency of each row of ``features``


# PlainRun.ist slots
(I_S, I_A, I_OWN, I_SEG, I_ACTING_G, I_TOP_REJECT, I_LEARN, I_CHECK_BUDGET, I_LIMITED,
 I_MON_REJECT, I_HELD_REJECT, I_HELD_REJECTING, I_REPAIR, I_ARMED_REPAIR, I_N, I_NV) = range(16)
# PlainRun.fst slots
F_ALPHA, F_GAMMA, F_EPSILON, F_BUDGET, F_LIMIT = range(5)
PLAIN_LOG = 2048  # plain steps one run logs at most (the executor then hands back)


@dataclass
class EpisodeTrace:
    """What one activation of a policy taught the learner: its outcome and the percepts D keeps.
    For pi an activation is an episode; for a compensatory policy, one run from firing to
    restoring. Steps are counted from the activation's start."""

    steps: int  # the policy's own steps (while it was in control)
    success: bool  # reached its goal (pi: G; pi_g: the percept restored)
    failed: bool  # over its failure budget, or cut off
    first_step: dict[int, int]  # cell -> step of first visit
    first_bits: dict[int, int]  # cell -> packed indicator bits seen on that visit
    greedy: bool = False  # it ran without exploring (a check of pi')


@dataclass
class Candidate:
    """A state where g rejects, with what learning pi_g from it measured."""

    x: int
    y: int
    bit: int
    order: float  # mean step at which successful activations reached it (its place along)
    lengths: list[int] = field(default_factory=list)  # pi_g's own steps to each restore
    restore_steps: list[int] = field(default_factory=list)  # greedy runs: step of the restore
    fire_steps: list[int] = field(default_factory=list)  # greedy runs: step pi_g took over
    attempts: int = 0  # repair episodes designated to it in which its percept rejected
    last_path: list[tuple[int, int]] = field(default_factory=list)
    bound: float | None = None  # lower bound on its cost once a restore cell is known
    is_g: bool = False  # the tree's own percept g
    foreign: bool = False  # restored elsewhere than g: the percept of another door

    def measured(self, last: int) -> float | None:
        """Mean steps from the failing policy's start until the percept was restored, over the
        last ``last`` greedy runs (the failing policy and pi_g both greedy) from this trigger:
        what repairing here costs the greedy hybrid policy (P2)."""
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
    p_value: float = 0.0  # one-sided Fisher test of g's root split


@dataclass
class Policy:
    """A policy of the schema (pi or a pi_g) and what judging its activations needs: the budget
    (its own steps in successful activations), the recent outcomes (the failure rate) and D."""

    q: np.ndarray
    rc: RepairConfig
    frozen_budget: float | None = None  # pi after the first context: its budget stays fixed
    designed: float = 0.0  # pi_g: its greedy length from the chosen trigger, the budget's floor
    # The cells most of its successful activations passed in the context it was learned in
    # (set when it joins the schema): there it only learns what raises its values (P10).
    path: frozenset = frozenset()
    # cell -> successful activations that passed it: where it has learned its way (P3)
    visited: dict = field(default_factory=dict)

    def knows(self, cell: int) -> bool:
        return self.visited.get(cell, 0) >= self.rc.known_visits

    def passed(self, trace: EpisodeTrace) -> None:
        for cell in trace.first_step:
            self.visited[cell] = self.visited.get(cell, 0) + 1
    baseline: deque = field(default=None)  # own steps of recent successful activations
    outcomes: deque = field(default=None)  # recent judged activations: True = failed
    snapshot: deque = field(default=None)  # successes in the context it was learned in
    recent: deque = field(default=None)  # later successes
    failures: list[EpisodeTrace] = field(default_factory=list)
    failure_episodes: list[int] = field(default_factory=list)
    checks: deque = field(default=None)  # outcomes of its greedy activations: True = failed
    futile: set = field(default_factory=set)  # (cell, bit) of repairs given up: not tried again

    def __post_init__(self):
        rc = self.rc
        self.baseline = deque(maxlen=rc.baseline_window)
        self.outcomes = deque(maxlen=rc.failure_window)
        self.checks = deque(maxlen=rc.check_failures)
        self.snapshot = deque(maxlen=rc.snapshot)
        self.recent = deque(maxlen=rc.success_memory)

    def budget(self) -> float:
        """Own steps after which an activation fails (SPEC P8): ``failure_factor`` times the
        mean of its successful activations. Unknown (infinite) before the first success."""
        if self.frozen_budget is not None:
            return self.frozen_budget
        if not self.baseline:
            return math.inf
        # Activations that fire elsewhere than the chosen trigger (the monitor's re-fire right
        # at the button, say) are short; they must not shrink the budget below what the
        # activation it was designed for costs.
        mean = max(float(np.mean(self.baseline)), self.designed)
        return self.rc.budget_for(mean)

    def failing(self) -> bool:
        """Step 3's "repeated failure": enough failures among the recent activations (P11), or
        every one of the last few greedy runs failed."""
        return (sum(self.outcomes) >= self.rc.repeated_failures
                or (len(self.checks) == self.checks.maxlen and all(self.checks)))


@dataclass
class Contingency:
    """A merged compensatory policy: what arms it, where it fires, and pi_g itself.

    It is armed when the robot reads one of its features (cell, bit) at the rejecting value,
    disarmed when it reads one at the accepted value, and fires when armed in its zone while its
    parent policy is in control: the cells along the parent from the chosen trigger onward (P9).
    While it runs it watches the indicator that armed it (P1).
    """

    index: int
    parent: int  # PI, or the index of the contingency whose pi_g it is merged into
    reject_value: int
    features: dict[int, int]  # cell -> indicator bit: every candidate, the percepts that arm it
    zone: frozenset[int]  # cells along the parent from the trigger onward
    trigger: tuple[int, int, int]  # (x, y, bit)
    policy: Policy  # pi_g
    measured_steps: float | None = None  # steps from the parent's start until restored
    measured_length: float | None = None  # pi_g's own path length from the trigger
    activations: int = 0
    # The parent's own steps from this one's restore to the parent's goal, in recent successful
    # activations: what judges the parent there (pi resumes at a button it may know little of,
    # SPEC P3). Unknown (not judged) before the first.
    returns: deque = field(default_factory=lambda: deque(maxlen=50))
    # cell -> [restores, failures] of the activations each feature armed: a percept of another
    # door (D could not tell them apart) never restores, and is dropped (``feature_strikes``).
    votes: dict[int, list[int]] = field(default_factory=dict)
    # Checks in which it was held back where it would have fired (``ablation_tests``): its
    # parent then failed (needed) or reached its goal anyway (not needed).
    needed: int = 0
    not_needed: int = 0
    last_check_ok: bool = False  # the last check in which it fired reached the goal
    retired: bool = False  # found not needed: it no longer arms or fires

    @property
    def q(self) -> np.ndarray:
        return self.policy.q


@dataclass
class RepairRecord:
    """One pass of steps 3-9, as plain data."""

    index: int
    policy: int  # the failing policy: PI, or a contingency's index
    failure_episodes: list[int]
    tree_episode: int
    tree: TreeResult | None = None
    candidates: list[Candidate] = field(default_factory=list)
    schedule: list[int] = field(default_factory=list)  # candidates pi_g was learned from
    restore_cell: tuple[int, int] | None = None  # where the first restore happened
    chosen: int | None = None  # index into candidates
    merged_episode: int | None = None
    abandoned: bool = False  # no candidate ever restored the percept

    def to_dict(self) -> dict:
        d = asdict(self)
        for c in d['candidates']:
            c.pop('last_path', None)
        d['episodes_detect'] = len(self.failure_episodes)
        d['episodes_learn'] = (None if self.merged_episode is None
                               else self.merged_episode - self.tree_episode)
        return d


@dataclass
class _Frame:
    """One activation of a policy in the current episode (the stack of the hybrid policy)."""

    contingency: Contingency | None  # None: pi
    watch: Watch | None
    start: int  # episode step at which it took control
    segment: int = 0  # own steps since it took control or a child handed it back
    own: int = 0  # own steps in all
    after: Contingency | None = None  # the child whose restore began the current segment
    interrupted: bool = False  # a child ran during this activation
    failed: bool = False
    greedy_failure: bool = False  # it ran over its budget while pi' ran greedily (a check)
    candidate: Candidate | None = None
    explored: bool = False  # (pi_g in a repair) it acted epsilon-greedily in this activation
    phase: int = 0  # pi_g: 0 on its way to restore its percept, 1 on its way back
    route: list[int] = field(default_factory=list)  # phase 1: the cells still to retrace
    monitor: tuple[Contingency, Watch] | None = None  # pi: the last restored child, kept in view
    path: list[tuple[int, int]] = field(default_factory=list)
    cells: list[int] = field(default_factory=list)  # pi_g: the cells of its way there
    transitions: list[tuple[int, int, float, int]] = field(default_factory=list)
    first_step: dict[int, int] = field(default_factory=dict)
    first_bits: dict[int, int] = field(default_factory=dict)
    mirrored: int = 0  # first visits copied into the episode's ``seen`` row (plain_run)

    @property
    def key(self) -> int:
        return PI if self.contingency is None else self.contingency.index


class ProspectiveLearner:
    """The robot of Algorithm 1. Call ``set_stage`` when the teacher changes the context, then per
    episode ``start_episode(percept)`` and ``step(percept)`` until it returns None."""

    def __init__(self, width: int, height: int, n_indicators: int, cfg: LearningConfig,
                 rng: np.random.Generator):
        self.width, self.height, self.n_indicators = width, height, n_indicators
        self.cfg, self.qc, self.rc = cfg, cfg.q_learning, cfg.repair
        self.rng = rng  # its per-step choices read self._draws, a block of the same stream
        self.n_cells = width * height
        self.root = Policy(init_q(self.n_cells, self.qc, rng), self.rc)  # pi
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
        self._last_check = -10**9
        self._repair: _RepairState | None = None
        self._pending: tuple[Policy, int] | None = None  # a repair to start when the episode ends
        self._ep: _EpisodeState | None = None

    @property
    def rng(self) -> np.random.Generator:
        """The learner's generator, where its draws so far leave it (``draws.DrawBlock``)."""
        return self._draws.generator()

    @rng.setter
    def rng(self, rng: np.random.Generator) -> None:
        self._draws = DrawBlock(rng)
        self._masks: dict[int, tuple] = {}  # plain_run's cached arrays

    @property
    def pi(self) -> np.ndarray:
        """The general policy pi's Q-table, (x, y) -> action values."""
        return self.root.q

    # -- the teacher's signal -------------------------------------------------------------------
    def set_stage(self, index: int) -> None:
        """The teacher changed the context. Only the fact of a change is used: after the first
        context, pi is frozen (step 2 is done) and the schema is executed (step 3)."""
        self.stage = index
        if index > 0 and self.mode == ACQUIRE:
            self.mode = EXECUTE
            self.pi_frozen = self.pi.copy()  # pi as step 2 left it (the paper's Figure 5)
            self.root.path = _common_path(self.root.snapshot)

            base = self.root.baseline
            mean = float(np.mean(base)) if base else None
            # pi's budget stays what it cost in the context it was learned in: episodes made
            # longer by doors pi knows nothing of must not raise it (P8, P11).
            self.root.frozen_budget = math.inf if mean is None else self.rc.budget_for(mean)
            self._event('general_policy_frozen', baseline_steps=mean)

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
        """pi's own steps after which an episode counts as a failure (SPEC P8)."""
        return self.root.budget()

    # -- stepping ---------------------------------------------------------------------------------
    def start_episode(self, p: Percept) -> Decision:
        self._ep = ep = _EpisodeState(probe=self.begin_episode())
        if (self.judging and self._repair is None
                and self.episode - self._last_check >= self.rc.check_every):
            ep.check = True  # pi' runs greedily: do exploration's successes hide a failure?
            self._last_check = self.episode
        ep.stack.append(_Frame(None, None, 0))
        if self.mode == REPAIR:
            ep.designated = self._repair.next_designated()
        self._record(p, p.y * self.width + p.x)
        return self._decide(p)

    def step(self, p: Percept) -> Decision | None:
        """Learn from the last transition, then decide; None once the episode has ended."""
        ep = self._ep
        cell = p.y * self.width + p.x
        acting = ep.stack[-1]
        acting.own += 1
        acting.segment += 1
        c = acting.contingency
        for frame in ep.stack:
            if frame.contingency is not None and frame.phase == 0:
                frame.cells.append(cell)  # the way there, a nested child's steps included
        if c is None and ep.held_back is not None and p.watched != ep.held_back.reject_value:
            ep.held_rejecting = False  # its percept was restored without it: no verdict
        if c is None:
            # pi learns freely in the first context, and later where it has hardly been (the
            # way back from a button, P3). On its own path it then only learns what raises its
            # values: a door it knows nothing of may be shut, and must not lower them (P10).
            if self.learning and not ep.probe:
                self._backup(self.root, self.pi, ep.s, ep.a, p.reward, cell, p.reached_goal)
        elif acting.phase == 0:
            restored = p.watched >= 0 and p.watched != c.reject_value
            r = p.reward + (self.rc.subgoal_reward if restored else 0.0)
            if self.learning:
                self._backup(c.policy, c.q, ep.s, ep.a, r, cell, restored or p.reached_goal)
                acting.transitions.append((ep.s, ep.a, r, cell))
            acting.path.append((p.x, p.y))
            if restored:
                self._restored(p, cell)
        else:
            if p.watched == c.reject_value:
                acting.phase, acting.route = 0, []  # its button was pressed again (P9)
            elif cell != acting.route[0]:
                self._returned(p)  # blocked on the way back: hand over here
            else:
                acting.route.pop(0)
                if not acting.route or self._policy(ep.stack[-2]).knows(cell):
                    self._returned(p)  # back where its parent knows its way
        self._record(p, cell)
        if p.episode_end:
            self._end_episode(p)
            return None
        top = ep.stack[-1]
        held = self.learning and ep.held_back is not None
        if not top.failed and (self.judging or held) and top.segment > self._budget(top):
            top.failed = True
            if ep.check and not ep.check_over:
                top.greedy_failure = True
                ep.check_over = True  # the check failed: explore again from here
        return self._decide(p)

    def _backup(self, policy: Policy, q: np.ndarray, s: int, a: int, r: float, s2: int,
                terminal: bool, qc=None) -> None:
        """A Q-learning backup of one of the schema's policies. While a policy is being
        learned (pi in the first context, pi_g during its repair) it learns freely; once it is
        part of the schema it learns freely only off its path: on it, a door it knows nothing of
        may be shut and must not lower what it knows, so it keeps only what raises its values
        (SPEC P10; elsewhere, say on the way back from a button, it learns as usual, P3)."""
        qc = self.qc if qc is None else qc
        backup_py(q, s, a, r, s2, terminal, qc.alpha, qc.gamma,
                  bool(policy.path) and s in policy.path)

    def _budget(self, frame: _Frame) -> float:
        """Own steps the current segment of an activation may take: its policy's budget, or,
        after a child restored its percept, what the returns from that child cost."""
        if frame.after is None:
            return self._policy(frame).budget()
        if not frame.after.returns:
            return math.inf
        return self.rc.budget_for(float(np.mean(frame.after.returns)))

    @property
    def judging(self) -> bool:
        """Activations are judged (step 3) while the schema is executed and learning is on (not
        in a check that holds a contingency back: its failures are the test's)."""
        return (self.mode == EXECUTE and self.learning
                and (self._ep is None or self._ep.held_back is None))

    # -- plain steps, for a compiled caller ----------------------------------------------------
    def plain_steps(self) -> PlainSteps | None:
        """What the next steps need while they are plain Q-learning steps of pi: the first
        context, mid-episode, no contingency anywhere. Then ``step`` only backs up pi (unless
        learning is off or this is a greedy probe), records a cell's first visit and draws pi's
        epsilon-greedy action, so a caller may make those steps itself (the learner node's
        compiled lane) and hand the result back with ``plain_steps_done``. None otherwise."""
        ep = self._ep
        if (self.mode != ACQUIRE or ep is None or ep.s < 0 or self.contingencies
                or self._repair is not None or len(ep.stack) != 1
                or ep.stack[0].monitor is not None):
            return None
        return PlainSteps(s=ep.s, a=ep.a, learn=self.learning and not ep.probe,
                          epsilon=0.0 if ep.probe else self.epsilon,
                          first_step=ep.stack[0].first_step)

    def plain_steps_done(self, s: int, a: int, first_visits: list[tuple[int, int, int]]) -> None:
        """Take back the state after plain steps made by a caller: the last (state, action),
        and the cells first visited meanwhile, in visit order, as (cell, step, packed bits)."""
        ep = self._ep
        ep.s, ep.a = s, a
        frame = ep.stack[0]
        for cell, step, bits in first_visits:
            frame.first_step[cell] = step
            frame.first_bits[cell] = bits

    # -- plain runs, for the compiled executor -----------------------------------------------
    def plain_run(self) -> PlainRun | None:
        """The state for the compiled executor's plain steps from here (``PlainRun``), or None
        when the next step cannot be one (no episode under way, or pi_g on its way back).
        Hand it back with ``plain_run_done`` before anything else steps the learner."""
        ep = self._ep
        if ep is None or ep.s < 0 or ep.stack[-1].phase != 0:
            return None
        top = ep.stack[-1]
        c = top.contingency
        policy = self._policy(top)
        ist = np.full(16, -1, dtype=np.int64)
        fst = np.zeros(5)
        ist[I_S], ist[I_A], ist[I_OWN], ist[I_SEG] = ep.s, ep.a, top.own, top.segment
        ist[I_ACTING_G] = c is not None
        ist[I_TOP_REJECT] = -1 if c is None else c.reject_value
        ist[I_LEARN] = self.learning and (c is not None or not ep.probe)
        held = self.learning and ep.held_back is not None
        ist[I_CHECK_BUDGET] = not top.failed and (self.judging or held)
        fst[F_BUDGET] = self._budget(top) if ist[I_CHECK_BUDGET] else math.inf
        fst[F_EPSILON], fst[F_LIMIT] = self._exploration(top)
        ist[I_LIMITED] = fst[F_LIMIT] < math.inf
        if c is None and top.monitor is not None and ep.held_back is None:
            ist[I_MON_REJECT] = top.monitor[0].reject_value
        if c is None and ep.held_back is not None:
            ist[I_HELD_REJECT] = ep.held_back.reject_value
        ist[I_HELD_REJECTING] = ep.held_rejecting
        ist[I_ARMED_REPAIR] = ep.armed_repair
        ist[I_N] = ist[I_NV] = 0
        fst[F_ALPHA], fst[F_GAMMA] = self.qc.alpha, self.qc.gamma
        conts = self._all_contingencies()
        rows = {id(k): i for i, k in enumerate(conts)}
        rs = self._repair
        if rs is not None:
            ist[I_REPAIR] = rows[id(rs.contingency)]
        armed = np.full(len(conts), -1, dtype=np.int64)
        for i, k in enumerate(conts):
            w = ep.armed.get(k.index)
            if w is not None:
                armed[i] = (w.y * self.width + w.x) * 16 + w.bit
        fire = [k for k in self._fireable(ep.stack) if k is not ep.held_back]
        logs = self._masks.get(-2)
        if logs is None:  # the logs, made once and reused
            logs = self._masks[-2] = (np.empty(PLAIN_LOG, dtype=np.int64),
                                      np.empty((PLAIN_LOG, 2), dtype=np.int64),
                                      np.empty(PLAIN_LOG), np.empty((PLAIN_LOG, 4), np.int64))
        return PlainRun(
            q=policy.q, path=self._mask(policy.path),
            features=self._features(conts),
            reject=np.array([k.reject_value for k in conts], dtype=np.int64),
            armed=armed, fire=np.array([rows[id(k)] for k in fire], dtype=np.int64),
            zones=self._zones([self._zone(k) for k in fire]),
            seen=self._mirror(ep), start=np.array([f.start for f in ep.stack], dtype=np.int64),
            ist=ist, fst=fst, cells=logs[0], prev=logs[1], rewards=logs[2], visits=logs[3],
            source=self._draws.source, contingencies=conts)

    def plain_run_done(self, run: PlainRun) -> None:
        """Take back what the executor did in ``run``: the steps it made, in order."""
        ep = self._ep
        ist = run.ist
        n, nv = int(ist[I_N]), int(ist[I_NV])
        top = ep.stack[-1]
        ep.s, ep.a = int(ist[I_S]), int(ist[I_A])
        ep.held_rejecting = bool(ist[I_HELD_REJECTING])
        ep.armed_repair = bool(ist[I_ARMED_REPAIR])
        for i, k in enumerate(run.contingencies):
            v = int(run.armed[i])
            if v < 0:
                ep.armed.pop(k.index, None)
            else:
                cell, bit = divmod(v, 16)
                w = Watch(cell % self.width, cell // self.width, bit)
                if ep.armed.get(k.index) != w:
                    ep.armed[k.index] = w
        if n == 0:
            return
        top.own, top.segment = int(ist[I_OWN]), int(ist[I_SEG])
        cells = run.cells[:n].tolist()
        for frame in ep.stack:
            if frame.contingency is not None and frame.phase == 0:
                frame.cells.extend(cells)  # the way there, a nested child's steps included
        if top.contingency is not None:
            w = self.width
            top.path.extend((cell % w, cell // w) for cell in cells)
            if self.learning:
                prev = run.prev[:n].tolist()
                top.transitions.extend((s, a, r, s2) for (s, a), r, s2
                                       in zip(prev, run.rewards[:n].tolist(), cells))
        for f, cell, step, bits in run.visits[:nv].tolist():
            frame = ep.stack[f]
            frame.first_step[cell] = step
            frame.first_bits[cell] = bits
            frame.mirrored += 1

    def _mirror(self, ep: _EpisodeState) -> np.ndarray:
        """The running activations' first visits as rows of ``ep.seen`` (brought up to date)."""
        depth = len(ep.stack)
        if ep.seen is None or ep.seen.shape[0] < depth:
            rows = max(depth, 4 if ep.seen is None else 2 * ep.seen.shape[0])
            ep.seen = np.full((rows, self.n_cells), -1, dtype=np.int64)
            ep.owners = []
        del ep.owners[depth:]
        for i, frame in enumerate(ep.stack):
            row = ep.seen[i]
            if i >= len(ep.owners) or ep.owners[i] is not frame:
                row.fill(-1)
                frame.mirrored = 0
                if i < len(ep.owners):
                    del ep.owners[i:]
                ep.owners.append(frame)
            if frame.mirrored < len(frame.first_step):
                for cell in islice(frame.first_step, frame.mirrored, None):
                    row[cell] = frame.first_step[cell]
                frame.mirrored = len(frame.first_step)
        return ep.seen[:depth]

    def _mask(self, cells: frozenset) -> np.ndarray:
        """uint8[cell], 1 in ``cells`` (cached while that set lives)."""
        hit = self._masks.get(id(cells))
        if hit is not None and hit[0] is cells:
            return hit[1]
        mask = np.zeros(self.n_cells, dtype=np.uint8)
        if cells:
            mask[np.fromiter(cells, dtype=np.int64, count=len(cells))] = 1
        if len(self._masks) > 256:
            self._masks.clear()
        self._masks[id(cells)] = (cells, mask)
        return mask

    def _zones(self, zones: list[frozenset]) -> np.ndarray:
        """uint8[k, cell]: the masks of ``zones`` stacked (cached while they are the same)."""
        hit = self._masks.get(-3)
        if (hit is not None and len(hit[0]) == len(zones)
                and all(a is b for a, b in zip(hit[0], zones))):
            return hit[1]
        out = (np.stack([self._mask(z) for z in zones]) if zones
               else np.zeros((0, self.n_cells), dtype=np.uint8))
        self._masks[-3] = (list(zones), out)
        return out

    def _features(self, conts: list[Contingency]) -> np.ndarray:
        """int64[contingency, cell]: the bit that arms it there, or -1 (cached until one
        changes: features are only ever dropped)."""
        lens = [len(k.features) for k in conts]
        hit = self._masks.get(-1)
        if (hit is not None and hit[1] == lens and len(hit[0]) == len(conts)
                and all(a is b for a, b in zip(hit[0], conts))):
            return hit[2]
        out = np.full((len(conts), self.n_cells), -1, dtype=np.int64)
        for i, k in enumerate(conts):
            for cell, bit in k.features.items():
                out[i, cell] = bit
        self._masks[-1] = (list(conts), lens, out)
        return out

    # -- pi': which policy acts -------------------------------------------------------------------
    def _decide(self, p: Percept) -> Decision:
        ep = self._ep
        cell = p.y * self.width + p.x
        self._arm(p, cell)
        self._maybe_fire(p, cell)
        top = ep.stack[-1]
        while top.phase == 1 and not _adjacent(cell, top.route[0], self.width):
            self._returned(p)  # a child moved it off its way back: hand over here
            top = ep.stack[-1]
        c = top.contingency
        if top.phase == 1:
            a = _move_towards(cell, top.route[0], self.width)
        else:
            q = self.pi if c is None else c.q
            draws = self._draws
            draws.ready()
            a = choose_py(q, cell, self._epsilon(top), *draws.source)
            if a == NAN_ROW:
                raise FloatingPointError(f'Q row {q[cell].tolist()} holds NaN')
        ep.s, ep.a = cell, a
        if c is not None:
            ep.held_rejecting = False  # the held-back percept is out of view: no verdict
            return Decision(a, top.watch)
        if ep.held_back is not None:
            return Decision(a, ep.held_watch)  # keep the held-back percept in view
        return Decision(a, None if top.monitor is None else top.monitor[1])

    def _epsilon(self, frame: _Frame) -> float:
        return self._exploration(frame)[0]

    def _exploration(self, frame: _Frame) -> tuple[float, float]:
        """Exploration of the acting policy, and its own steps up to which that holds. During a
        repair the failing policy runs greedily up to the trigger, and pi_g greedily once a
        restore is known (falling back to exploring when a run gets long), so that a
        candidate's cost is what the greedy hybrid policy will pay there (P2); everything else
        explores as usual."""
        ep = self._ep
        if ep.probe or (ep.check and not ep.check_over):
            return 0.0, math.inf
        rs = self._repair
        if rs is not None:
            if frame.key == rs.parent and not ep.fired_repair and not rs.explore_parent:
                return 0.0, math.inf
            if frame.contingency is rs.contingency:
                if rs.measuring and not frame.explored and frame.own <= rs.limit:
                    return 0.0, rs.limit
                frame.explored = True
        return self.epsilon, math.inf

    def _arm(self, p: Percept, cell: int) -> None:
        """Arm every contingency that reads a feature of its at the rejecting value here; disarm
        it on an accepting reading."""
        ep = self._ep
        armed = ep.armed
        for c in self._all_contingencies():
            bit = c.features.get(cell)
            if bit is not None:
                if p.indicators[bit] == c.reject_value:
                    armed[c.index] = Watch(p.x, p.y, bit)
                else:
                    armed.pop(c.index, None)
        rs = self._repair
        if rs is not None and rs.contingency.index in armed:
            ep.armed_repair = True

    def _maybe_fire(self, p: Percept, cell: int) -> None:
        """Fire a contingency when it is armed in its zone (P9): first one of the policy in
        control, then an older one of a policy it serves (a compensatory path that crosses a
        door pi already has a contingency for reuses it); either may then fire on top of it."""
        ep = self._ep
        while True:
            top = ep.stack[-1]
            mon = top.monitor
            if (mon is not None and ep.held_back is None
                    and p.watched == mon[0].reject_value):
                # The percept it restored was lost again (a step back onto the button, P9).
                top.monitor = None
                self._push(mon[0], mon[1], p, cell)
                continue
            fire = None
            for c in self._fireable(ep.stack):
                if c.index in ep.armed and cell in self._zone(c) and not self._hold_back(c):
                    fire = c
                    break
            if fire is None:
                return
            self._push(fire, ep.armed[fire.index], p, cell)

    def _hold_back(self, c: Contingency) -> bool:
        """In a check, hold back a contingency that is still on trial where it would fire (once
        per episode, one contingency): does its policy reach its goal without it?"""
        ep = self._ep
        if ep.held_back is not None:
            return ep.held_back is c
        if (ep.check and not ep.check_over and self.learning and self.mode == EXECUTE
                and c.last_check_ok and c.needed == 0 and len(ep.stack) == 1
                and c.not_needed < self.rc.ablation_tests and c.index not in ep.fired_set):
            ep.held_back = c
            ep.held_watch = ep.armed[c.index]
            ep.held_rejecting = True
            return True
        return False

    def _fireable(self, stack: list[_Frame]) -> list[Contingency]:
        """The contingencies that may take over from the top of ``stack``: its policy's own,
        then, from the policy below it down to pi, theirs that were learned before the one on
        top (its pi_g was learned with their percepts accepting, so their doors may lie on its
        way). None that is running already."""
        top = stack[-1]
        running = {f.key for f in stack}
        out = [c for c in self._children(top.key) if c.index not in running]
        if top.contingency is not None:
            below = top.contingency.index
            for frame in reversed(stack[:-1]):
                out += [c for c in self._children(frame.key)
                        if c.index not in running and c.index < below]
        return out

    def _push(self, c: Contingency, watch: Watch, p: Percept, cell: int) -> None:
        ep = self._ep
        parent = ep.stack[-1]
        frame = _Frame(c, watch, p.step)
        frame.cells.append(cell)
        frame.first_step[cell] = 0
        frame.first_bits[cell] = parent.first_bits.get(cell, 0)
        rs = self._repair
        if rs is not None and c is rs.contingency and not ep.fired_repair:
            # The first firing measures the designated candidate; a re-fire (the monitor's, at
            # the button) is part of the same run, not another measure.
            frame.candidate = rs.candidates[ep.designated]
            ep.fired_repair = True
            ep.fire_step = p.step - parent.start
            if self.learning:
                rs.greedy_path(parent.first_step)
        self._end_segment(parent, goal=False)
        c.activations += 1
        parent.monitor = None
        parent.interrupted = True
        ep.stack.append(frame)
        ep.fired = True
        ep.fired_set.add(c.index)

    def _end_segment(self, frame: _Frame, goal: bool) -> None:
        """A segment of an activation ends: it reached its goal or handed control to a child.
        A return from a child's restore all the way to the goal is that child's return cost."""
        if goal and frame.after is not None and not frame.failed and self.judging:
            frame.after.returns.append(frame.segment)
        frame.segment = 0
        frame.after = None

    def _handlers(self, key: int) -> list[Contingency]:
        """The contingencies that may fire while policy ``key`` is in control (``_fireable``
        with every ancestor of it running)."""
        chain = [key]
        while chain[-1] != PI:
            chain.append(self.contingencies[chain[-1]].parent)
        live = [c for c in self.contingencies if not c.retired]
        out = [c for c in live if c.parent == key]
        if key != PI:
            out += [c for c in live if c.parent in chain[1:] and c.index < key]
        return out

    def _all_contingencies(self) -> list[Contingency]:
        live = [c for c in self.contingencies if not c.retired]
        if self._repair is not None:
            live.append(self._repair.contingency)
        return live

    def _children(self, key: int) -> list[Contingency]:
        return [c for c in self._all_contingencies() if c.parent == key]

    def _zone(self, c: Contingency) -> frozenset[int]:
        if self._repair is not None and c is self._repair.contingency:
            return self._repair.zones[self._ep.designated]
        return c.zone

    def _policy(self, frame: _Frame) -> Policy:
        return self.root if frame.contingency is None else frame.contingency.policy

    def _restored(self, p: Percept, cell: int) -> None:
        """The watched percept of the acting contingency is restored: R' was paid. Replay the
        way there backwards so the value of restoring reaches its start; then pi_g heads back
        to where its parent knows its way (its second half), unless it is there already."""
        ep = self._ep
        frame = ep.stack[-1]
        c = frame.contingency
        self._replay(c, c.q, frame.transitions)
        frame.transitions = []
        rs = self._repair
        if frame.candidate is not None and not ep.measured and self.learning:
            cand = frame.candidate
            cand.last_path = frame.path
            if rs.restored_at(p.x, p.y, cand):
                if rs.measuring and not frame.explored:
                    cand.restore_steps.append(p.step - ep.stack[-2].start)
                    cand.fire_steps.append(ep.fire_step)
            else:
                c.features.pop(cand.y * self.width + cand.x, None)
            ep.measured = True
        parent = self._policy(ep.stack[-2])
        route = _retrace(frame.cells, parent.knows)
        if parent.knows(cell) or not route:
            self._returned(p)
        else:
            frame.phase, frame.route = 1, route

    def _returned(self, p: Percept) -> None:
        """pi_g is done (its percept restored, and where its parent knows its way): judge the
        activation and hand control back to the policy it interrupted."""
        ep = self._ep
        frame = ep.stack.pop()
        c = frame.contingency
        parent = ep.stack[-1]
        rs = self._repair
        if frame.candidate is not None and self.learning:
            frame.candidate.lengths.append(frame.own)  # there and back
        if rs is not None and c is rs.contingency and self.learning:
            rs.activations.append(self._trace(frame, True))
        self._judge(frame, success=True)
        ep.armed.pop(c.index, None)
        parent.segment = 0  # the parent's clock starts again where it takes over
        parent.after = c
        if parent.contingency is None:
            parent.monitor = (c, frame.watch)  # keep the restored indicator in view

    def _replay(self, c: Contingency, q: np.ndarray,
                transitions: list[tuple[int, int, float, int]]) -> None:
        """Replay a successful sub-episode backwards ``replay_sweeps`` times at
        ``replay_alpha``, so the value of reaching its end reaches its start."""
        if self.learning and self.rc.replay_sweeps and transitions:
            s, a, r, s2 = (np.array(column) for column in zip(*transitions))
            replay_py(q, self._mask(c.policy.path), s, a, r.astype(np.float64), s2,
                      self.rc.replay_sweeps, self.rc.replay_alpha, self.qc.gamma)

    def _record(self, p: Percept, cell: int) -> None:
        """Note the cell's indicator bits on the first visit of every running activation."""
        bits = -1
        for frame in self._ep.stack:
            if cell not in frame.first_step:
                if bits < 0:
                    bits = 0
                    for i, b in enumerate(p.indicators):
                        bits |= b << i
                frame.first_step[cell] = p.step - frame.start
                frame.first_bits[cell] = bits

    def _trace(self, frame: _Frame, success: bool) -> EpisodeTrace:
        ep = self._ep
        greedy = frame.greedy_failure or (ep.check and not ep.check_over)
        return EpisodeTrace(frame.own, success, frame.failed or not success, frame.first_step,
                            frame.first_bits, greedy)

    # -- step 3: judging activations, and when a policy fails repeatedly --------------------------
    def _judge(self, frame: _Frame, success: bool) -> None:
        """Record a finished activation of a policy (success: it reached its goal)."""
        if success:
            self._end_segment(frame, goal=True)
        if not self.judging:
            return
        c = frame.contingency
        if c is not None:
            self._vote(c, frame.watch, success)
        self._outcome(self._policy(frame), self._trace(frame, success),
                      PI if c is None else c.index, baseline=not frame.interrupted)

    def _vote(self, c: Contingency, watch: Watch, restored: bool) -> None:
        """The feature that armed an activation restored it, or not; one that has armed
        ``feature_strikes`` failed activations and never a restore shows another door."""
        cell = watch.y * self.width + watch.x
        votes = c.votes.setdefault(cell, [0, 0])
        votes[0 if restored else 1] += 1
        trigger = c.trigger[1] * self.width + c.trigger[0]
        if (not restored and votes[0] == 0 and votes[1] >= self.rc.feature_strikes
                and cell != trigger and cell in c.features):
            del c.features[cell]
            self._event('feature_dropped', contingency=c.index, x=watch.x, y=watch.y,
                        bit=watch.bit)

    def _outcome(self, policy: Policy, trace: EpisodeTrace, key: int,
                 baseline: bool = True) -> None:
        policy.outcomes.append(trace.failed)
        if trace.greedy:
            policy.checks.append(trace.failed)
        if trace.success:
            policy.passed(trace)
        if not trace.failed:
            policy.recent.append(trace)
            if baseline and policy.frozen_budget is None:
                policy.baseline.append(trace.steps)
            return
        policy.failures.append(trace)
        policy.failure_episodes.append(self.episode)
        del policy.failures[:-self.rc.failure_memory]
        del policy.failure_episodes[:-self.rc.failure_memory]
        budget = policy.budget()
        self._event('failure', policy=key, steps=trace.steps,
                    budget=budget if budget < math.inf else None, greedy=trace.greedy,
                    recent_failures=int(sum(policy.outcomes)))
        if key != PI:
            self._event('contingency_failed', contingency=key, steps=trace.steps)
        if policy.failing() and self._repair is None and self._pending is None:
            # Again after every further failure until g is found; at the episode's end, so that
            # a repair never starts in the middle of one.
            self._pending = (policy, key)

    def _end_episode(self, p: Percept) -> None:
        self._close_episode(p)
        if self._pending is not None:
            policy, key = self._pending
            self._pending = None
            if self._repair is None:
                self._start_repair(policy, key)

    def _close_episode(self, p: Percept) -> None:
        ep = self._ep
        if not self.learning:
            return
        if self._repair is not None:
            rs = self._repair
            for frame in ep.stack:  # an activation cut off by the episode's end
                if frame.candidate is not None:
                    frame.candidate.lengths.append(frame.own)
                    ep.measured = True
            rs.episode_done(ep.fired_repair, ep.armed_repair)
            if rs.done():
                self._merge()
            return
        if self.mode == ACQUIRE:
            root = ep.stack[0]
            self.absorb(EpisodeTrace(p.step, p.reached_goal, not p.reached_goal,
                                     root.first_step, root.first_bits), probe=ep.probe)
            return
        if ep.check:
            self._check_done(p)
            if ep.held_back is not None:
                return  # the test's episode: no verdicts on the policies
        # At the goal pi succeeded (unless it ran over its budget on the way), and a
        # contingency still running was not needed. Otherwise every activation still running
        # was cut off: the one in control failed; one waiting under it failed only if it had
        # run over its own budget before (else: no verdict).
        top = ep.stack[-1]
        for frame in ep.stack:
            if p.reached_goal:
                if frame.contingency is None:
                    self._judge(frame, success=True)
            elif frame is top or frame.failed:
                frame.failed = True
                self._judge(frame, success=False)

    def _check_done(self, p: Percept) -> None:
        """A check ended: it passed if the goal was reached with no activation over its budget.
        A contingency held back in it was needed if the check failed."""
        ep = self._ep
        ok = p.reached_goal and not ep.check_over
        c = ep.held_back
        if c is not None:
            # Not needed: the goal was reached greedily while its percept kept rejecting (its
            # door stayed shut). If the percept was restored without it (pi pressed the button
            # on its way) or went out of view, the test says nothing.
            if ok and ep.held_rejecting:
                c.not_needed += 1
                if c.not_needed >= self.rc.ablation_tests:
                    c.retired = True
                    self._event('contingency_removed', contingency=c.index,
                                tests=c.not_needed)
            elif not ok:
                c.needed += 1
            return
        for i in ep.fired_set:
            if i < len(self.contingencies):
                self.contingencies[i].last_check_ok = ok

    def absorb(self, trace: EpisodeTrace, probe: bool = False) -> None:
        """Bookkeeping at the end of a first-context episode (also used for the episodes the
        fast kernel runs): the greedy probes (P7), and pi's successes for D and its budget."""
        if self.mode != ACQUIRE:
            raise RuntimeError('absorb() is for episodes of the first context')
        if probe:
            self._event('greedy_probe', success=trace.success, steps=trace.steps)
            if trace.success:
                self.acquired = True
                self._event('general_policy_acquired', greedy_steps=trace.steps)
        elif trace.success:
            self._streak += 1
            self.root.snapshot.append(trace)
            self.root.baseline.append(trace.steps)
            self.root.passed(trace)
        else:
            self._streak = 0

    # -- step 4: the percept g that predicts the failure ------------------------------------------
    def _start_repair(self, policy: Policy, key: int) -> None:
        """Steps 3-5: D from the policy's successes and its recent failures, then g."""
        record = RepairRecord(index=len(self.repairs), policy=key,
                              failure_episodes=list(policy.failure_episodes),
                              tree_episode=self.episode)
        # Percepts a contingency of this policy already watches are handled: a repeated failure
        # there is not theirs (a second contingency on them would never fire).
        handled = {(cell, bit) for c in self._handlers(key) for cell, bit in c.features.items()}
        handled |= policy.futile
        found = fit_classifier([*policy.snapshot, *policy.recent], policy.failures, self.width,
                               self.n_indicators, self.rc, self.rng, exclude=handled)
        greedy = [t for t in policy.failures if t.greedy]
        if found is None and greedy:
            # Exploration's successes may hide the cause (they recovered by chance): D of the
            # greedy runs alone, against the context the policy was learned in.
            found = fit_classifier([*policy.snapshot, *(t for t in policy.recent if t.greedy)],
                                   greedy, self.width, self.n_indicators, self.rc, self.rng,
                                   exclude=handled)
        if found is None:
            if key != PI and greedy and policy.path:
                # A compensatory policy failing greedily with no percept to blame has learned a
                # wrong way (values it may only raise on its path): it learns freely again.
                policy.path = frozenset()
                self._event('policy_relearns', policy=key)
            # Keep the failures: D grows until some percept separates it (step 3 goes on).
            self._event('no_percept_found', policy=key, failures=len(policy.failures))
            return
        self.repairs.append(record)
        policy.failures, policy.failure_episodes = [], []
        policy.outcomes.clear()
        policy.checks.clear()
        record.tree, record.candidates, order = found
        self._event('tree_learned', repair=record.index, policy=key, **asdict(record.tree),
                    candidates=len(record.candidates))
        features: dict[int, int] = {}
        for c in record.candidates:
            features.setdefault(c.y * self.width + c.x, c.bit)
        pi_g = Contingency(index=len(self.contingencies), parent=key,
                           reject_value=record.tree.reject_value, features=features,
                           zone=frozenset(),
                           trigger=(record.tree.x, record.tree.y, record.tree.bit),
                           policy=Policy(init_q(self.n_cells, self.qc, self.rng), self.rc))
        self._repair = _RepairState(record, pi_g, order, self.width, self.rc,
                                    good_enough=policy.budget(), parent=key)
        record.schedule = self._repair.schedule
        self.mode = REPAIR

    # -- steps 8-9: choose the trigger, merge pi_g into the schema --------------------------------
    def _merge(self) -> None:
        """Keep the trigger whose measured path is shortest and merge pi_g as a contingency of
        the policy that failed; without any restore, give the repair up."""
        rs = self._repair
        record = rs.record
        self._repair = None
        self.mode = EXECUTE
        last = self.rc.measure_last
        scored = [(c.measured(last), i) for i, c in enumerate(record.candidates)
                  if c.measured(last) is not None and not c.foreign]
        if not scored:
            record.abandoned = True
            # No candidate of this percept could be repaired: the failing policy's later trees
            # leave them out (a door its pi_g could not open from there).
            failing = (self.root if record.policy == PI
                       else self.contingencies[record.policy].policy)
            failing.futile |= {(c.y * self.width + c.x, c.bit) for c in record.candidates}
            self._event('repair_abandoned', repair=record.index, policy=record.policy,
                        episodes=rs.episodes)
            return
        # The cheapest trigger, or a later one along the failing policy that costs hardly more:
        # a compensatory path that starts later crosses less of the world (fewer doors that
        # may be shut on it), so the scope widens only when that pays.
        cheapest = min(m for m, _ in scored)
        near = [i for m, i in scored if m <= cheapest * (1 + self.rc.trigger_slack)]
        best = max(near, key=lambda i: (np.mean(record.candidates[i].fire_steps[-last:]),
                                        record.candidates[i].order))
        record.chosen = best
        record.merged_episode = self.episode + 1
        c = rs.contingency
        c.zone = rs.zones[best]
        chosen = record.candidates[best]
        c.trigger = (chosen.x, chosen.y, chosen.bit)
        c.measured_steps = chosen.measured(last)
        c.measured_length = (float(np.mean(chosen.lengths[-last:])) if chosen.lengths
                             else c.measured_steps - float(np.mean(chosen.fire_steps[-last:])))
        # pi_g's own context: its restores during the repair are its reference successes, its
        # length from the chosen trigger seeds its budget, and the cells most of those runs
        # passed are its path.
        runs = [t for t in rs.activations if t.success]
        c.policy.snapshot.extend(runs)
        c.policy.path = _common_path(runs)
        for trace in runs:
            c.policy.passed(trace)
        c.policy.baseline.extend(chosen.lengths[-last:])
        c.policy.designed = c.measured_length
        self.contingencies.append(c)
        self._event('contingency_added', repair=record.index, contingency=c.index,
                    parent=c.parent, trigger=list(c.trigger), measured_steps=c.measured_steps,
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
        twin._repair = twin._pending = None
        twin.contingencies = [copy.copy(c) for c in self.contingencies]
        return twin

    def summary(self) -> dict:
        return {'mode': self.mode, 'contingencies': [
            {'index': c.index, 'parent': c.parent, 'trigger': list(c.trigger),
             'reject_value': c.reject_value, 'measured_steps': c.measured_steps,
             'measured_length': c.measured_length, 'zone_cells': len(c.zone),
             'features': len(c.features), 'activations': c.activations,
             'held_back': {'needed': c.needed, 'not_needed': c.not_needed},
             'retired': c.retired}
            for c in self.contingencies], 'repairs': [r.to_dict() for r in self.repairs]}


def _common_path(traces) -> frozenset[int]:
    """The cells at least half of ``traces`` passed: a policy's path (P10)."""
    counts: dict[int, int] = {}
    for t in traces:
        for cell in t.first_step:
            counts[cell] = counts.get(cell, 0) + 1
    return frozenset(cell for cell, n in counts.items() if 2 * n >= len(traces))


def _retrace(cells: list[int], known) -> list[int]:
    """The way back along ``cells`` (a walk, last cell = here), loops cut out, as far as the
    first cell for which ``known(cell)``: pi_g's second half retraces its way there."""
    if not cells:
        return []
    here = cells[-1]
    back: list[int] = []
    seen: dict[int, int] = {here: -1}
    for cell in reversed(cells[:-1]):
        if cell == (back[-1] if back else here):
            continue  # a bump: the robot stayed
        if cell in seen:  # a loop: cut it
            del back[seen[cell] + 1:]
            seen = {here: -1, **{c: i for i, c in enumerate(back)}}
            continue
        seen[cell] = len(back)
        back.append(cell)
        if known(cell):
            return back
    return []


def _adjacent(cell: int, other: int, width: int) -> bool:
    d = abs(other - cell)
    return d == width or (d == 1 and min(cell, other) % width != width - 1)


def _move_towards(cell: int, nxt: int, width: int) -> int:
    """The action from ``cell`` to the adjacent cell ``nxt``."""
    d = nxt - cell
    return 1 if d == width else 0 if d == -width else 3 if d == 1 else 2


@dataclass
class _EpisodeState:
    s: int = -1
    a: int = -1
    stack: list[_Frame] = field(default_factory=list)  # pi at the bottom, the acting one on top
    armed: dict[int, Watch] = field(default_factory=dict)  # contingency index -> arming watch
    fired: bool = False
    fired_repair: bool = False  # the contingency being learned took over in this episode
    armed_repair: bool = False  # ... or at least its percept rejected
    fire_step: int = -1  # where it took over, counted from its parent's start
    measured: bool = False
    designated: int = 0
    probe: bool = False  # first context: pi runs greedily without learning (P7)
    check: bool = False  # later: pi' runs greedily until an activation fails (a check)
    check_over: bool = False
    held_back: Contingency | None = None  # the contingency this check tests by holding back
    held_watch: Watch | None = None  # its percept, kept in view while pi acts
    held_rejecting: bool = False  # ... and still rejecting, always in view, since held back
    fired_set: set[int] = field(default_factory=set)  # contingencies that fired
    # plain_run: row i mirrors stack[i]'s first visits while ``owners[i]`` is that frame
    seen: np.ndarray | None = None
    owners: list = field(default_factory=list)

    @property
    def first_step(self) -> dict[int, int]:
        """The episode's first visits (pi's activation is the episode): cell -> step."""
        return self.stack[0].first_step

    @property
    def first_bits(self) -> dict[int, int]:
        return self.stack[0].first_bits


class _RepairState:
    """Steps 6-8 in progress: "local adjustments whose scope expands" (the paper).

    pi_g is learned from the candidate nearest the failure first, widening backwards along the
    failing policy (``rounds`` episodes each) until a first restore shows the cell where the
    percept is restored. From then on the failing policy and pi_g run greedily, so a run from a
    candidate measures what the greedy hybrid policy would pay there; each candidate's cost is
    bounded below by the step at which the greedy failing policy enters its zone plus the grid
    distance from there to that cell. Candidates are measured in the order of that bound, and
    the search stops when no unmeasured candidate can beat the best measured one (which must
    restore within the failing policy's budget), or after ``max_repair_episodes`` episodes with
    pi_g running (and as many in which the failing context did not occur)."""

    def __init__(self, record: RepairRecord, contingency: Contingency, order: dict[int, float],
                 width: int, rc, good_enough: float = math.inf, parent: int = PI):
        self.record, self.contingency, self.rc = record, contingency, rc
        self.good_enough = good_enough
        # A greedy run of pi_g longer than this is stuck in a loop: it explores from there on.
        self.limit = min(good_enough, float(len(order) + width))
        self.parent = parent  # the failing policy: PI or a contingency's index
        self.width = width
        self.candidates = record.candidates
        # The zone of candidate i: every cell of D whose place along the policy is not before it.
        self.zones = [frozenset(cell for cell, o in order.items() if o >= c.order)
                      | {c.y * width + c.x} for c in self.candidates]
        self.schedule: list[int] = []  # candidates tried so far, in the order tried
        self.activations: list[EpisodeTrace] = []  # pi_g's runs during the repair
        self.greedy_steps: dict[int, int] = {}  # cell -> step of the greedy failing policy
        # g's own percept first (the surest), else the candidate nearest the failure.
        self._current = next((i for i, c in enumerate(self.candidates) if c.is_g),
                             len(self.candidates) - 1)
        self._restore: tuple[int, int] | None = None
        self.episodes = 0  # episodes in which pi_g ran
        self.idle = 0  # episodes in which its percept never rejected (the context was absent)
        self.explore_parent = False  # the failing policy explores up to the trigger
        self.unfired = 0  # episodes in which it rejected but pi_g did not take over
        self._done = not self.candidates

    @property
    def measuring(self) -> bool:
        """A restore was seen: runs are greedy and measure the candidates."""
        return self._restore is not None

    def next_designated(self) -> int:
        if not self.schedule or self.schedule[-1] != self._current:
            self.schedule.append(self._current)
        return self._current

    def greedy_path(self, first_step: dict[int, int]) -> None:
        """The failing policy's first visits, greedy, up to where pi_g took over."""
        self.greedy_steps.update(first_step)
        if self._restore is not None:
            self._bound_all()

    def restored_at(self, x: int, y: int, cand: Candidate) -> bool:
        """A restore of ``cand``'s percept happened with the robot at (x, y) (a button's cell).
        The first one fixes the bound's target; a candidate restored anywhere else shows
        another door (D could not tell them apart): it is dropped. True if it counts."""
        if self._restore is None:
            self._restore = (x, y)
            self.record.restore_cell = (x, y)
            self._bound_all()
            return True
        if (x, y) != self._restore:
            cand.foreign = True
            return False
        return True

    def _bound_all(self) -> None:
        bx, by = self._restore
        w = self.width
        for c, zone in zip(self.candidates, self.zones):
            steps = [self.greedy_steps[z] + abs(z % w - bx) + abs(z // w - by)
                     for z in zone if z in self.greedy_steps]
            c.bound = float(min(steps)) if steps else None  # None: not on the greedy path

    def episode_done(self, fired: bool, armed: bool) -> None:
        """After each repair episode: stay with the candidate, move on to the next, or stop."""
        if not armed:
            self.idle += 1
            self._done = self.idle >= self.rc.max_repair_episodes
            if self.idle >= self.rc.rounds and self.episodes == 0:
                # Run greedily, the failing policy never meets the failure's percept: the
                # failures came of exploration (a button pressed by chance, P11/P12). Explore as
                # they did, so pi_g learns to undo it.
                self.explore_parent = True
            return
        cand = self.candidates[self._current]
        cand.attempts += 1
        if fired:
            self.episodes += 1
            if self.episodes >= self.rc.max_repair_episodes:
                self._done = True
                return
        else:
            self.unfired += 1
            if self.episodes == 0 and self.unfired >= 2 * self.rc.rounds:
                # Its percept rejects but it never gets to fire (the greedy policy does not
                # reach its zones, or an older contingency for the same door fires first).
                self._done = True
                return
        last = self.rc.measure_last
        if not self.measuring:
            if cand.attempts >= self.rc.rounds:
                # Not restored from here: widen backwards along the policy (wrapping around).
                self._current = (self._current - 1) % len(self.candidates)
                cand.attempts = 0
            return
        if (cand.measured(last) is None and not cand.foreign
                and cand.attempts < self.rc.rounds + last):
            return  # not measured yet: more runs from here
        measured = [None if c.foreign else c.measured(last) for c in self.candidates]
        best = min((m for m in measured if m is not None), default=math.inf)
        open_ = [i for i, c in enumerate(self.candidates)
                 if measured[i] is None and not c.foreign
                 and c.attempts < self.rc.rounds + last and c.bound is not None]
        if not open_:
            self._done = True
            return
        nxt = min(open_, key=lambda i: (self.candidates[i].bound, -i))
        if best <= self.good_enough and best <= self.candidates[nxt].bound:
            self._done = True  # no candidate left can be cheaper than the best measured
            return
        self._current = nxt

    def done(self) -> bool:
        return self._done


def association(x: np.ndarray, y: np.ndarray, reject_value: int) -> tuple[float, float]:
    """On the rows where x is seen: the failure rate when it reads ``reject_value`` minus the
    failure rate when it does not (how much that reading raises the risk of failure), and the
    one-sided Fisher test of that rise."""
    ok = ~np.isnan(x)
    rej = x[ok] == reject_value
    fail = y[ok] == 0
    a, b = int(np.sum(rej & fail)), int(np.sum(rej & ~fail))
    c, d = int(np.sum(~rej & fail)), int(np.sum(~rej & ~fail))
    if a + b == 0 or c + d == 0:
        return 0.0, 1.0
    rise = a / (a + b) - c / (c + d)
    return rise, float(fisher_exact([[a, b], [c, d]], alternative='greater')[1])


def fit_classifier(successes: list[EpisodeTrace], failures: list[EpisodeTrace], width: int,
                   n_indicators: int, rc, rng: np.random.Generator,
                   exclude: set[tuple[int, int]] | frozenset = frozenset()
                   ) -> tuple[TreeResult, list[Candidate], dict[int, float]] | None:
    """Step 4 on data set D: the percept g that separates success from failure, the candidate
    triggers (every feature along the policy that reads like g) in path order, and the place
    along the policy (mean first-visit step in the successes) of every cell in D.

    Failure may be intermittent (the robot sometimes presses a button by chance, P11): g need
    not predict every failure; its rejecting reading must raise the failure rate, significantly
    given how many percepts vary in D. ``exclude`` holds (cell, bit) features not to use."""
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
                   and cov_s.get(c, 0) >= max(rc.success_coverage, 1e-12))  # seen in a success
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
        if (seen.size == 0 or seen.min() == seen.max()
                or (cells[j // n_indicators], j % n_indicators) in exclude):
            X[:, j] = np.nan
    varying = int((~np.isnan(X)).any(axis=0).sum())
    if varying == 0:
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
    g = X[:, root]
    rise, p_value = association(g, y, reject_value)
    if rise <= 0 or p_value > rc.significance / varying:
        return None  # no percept raises the failure rate beyond chance: wait for more data
    order = {}  # a cell's place along the policy: its mean first-visit step in the successes
    for cell in cells:
        steps = [s.first_step[cell] for s in successes if cell in s.first_step]
        order[cell] = float(np.mean(steps))
    candidates = []
    for j in range(X.shape[1]):
        col = X[:, j]
        ok = ~np.isnan(col)
        if (y[ok] == 0).sum() < min(2, len(failures)) or (y[ok] == 1).sum() < 2:
            continue
        # The same door as g: its reading agrees with g's wherever both were seen (P12: a door
        # the robot closed itself may fail the policy too; its percepts are another repair's).
        both = ok & ~np.isnan(g)
        if both.any() and np.mean(col[both] == g[both]) < rc.candidate_agreement:
            continue
        if association(col, y, reject_value)[0] > 0:
            cell, bit = cells[j // n_indicators], j % n_indicators
            candidates.append(Candidate(cell % width, cell // width, bit, order[cell],
                                        is_g=j == root))
    candidates.sort(key=lambda c: (c.order, c.y, c.x, c.bit))
    cell = cells[root // n_indicators]
    result = TreeResult(x=cell % width, y=cell // width, bit=root % n_indicators,
                        reject_value=reject_value, depth=int(tree.get_depth()),
                        leaves=int(tree.get_n_leaves()), accuracy=float(tree.score(X, y)),
                        n_success=len(successes), n_failure=len(failures),
                        n_features=int(X.shape[1]), p_value=p_value)
    return result, candidates, order
