"""What Algorithm 1 builds and keeps: the schema and what it learned from each activation.

The schema is a tree of ``Policy`` objects: the general policy pi at the root and, below any
policy, the ``Contingency`` objects merged into it (step 9), each holding its compensatory
policy pi_g. An ``EpisodeTrace`` is one activation of a policy as step 3 judges it, and what the
data set D keeps of it; a ``RepairRecord`` is one pass of steps 3-9 as plain data. These are
the objects a checkpoint saves (``core.checkpoint``), so their fields are its format.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..config import RepairConfig

if TYPE_CHECKING:
    from .classifier import Candidate, TreeResult

# The learner's phases: steps 1-2 (pi learned in the first context), step 3 (pi' executed and
# judged), steps 4-8 (a repair under way).
ACQUIRE, EXECUTE, REPAIR = 'acquire', 'execute', 'repair'
PI = -1  # the parent of a contingency merged into pi itself
TRIGGER_MEMORY = 60  # parent activations a contingency keeps to move its trigger earlier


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
    # The cells where the policy itself chose a move (not a child it handed control to); None:
    # every cell of ``first_step`` (an activation with no child). Where it knows its way.
    own: set[int] | frozenset[int] | None = None

    @property
    def own_cells(self) -> Iterable[int]:
        return self.first_step if self.own is None else self.own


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

    def raise_only(self, cell: int) -> bool:
        """Does it keep only what raises its values at ``cell`` (its path, P10)?"""
        return cell in self.path

    def passed(self, trace: EpisodeTrace) -> None:
        for cell in trace.own_cells:
            self.visited[cell] = self.visited.get(cell, 0) + 1
    baseline: deque = field(default=None)  # own steps of recent successful activations
    outcomes: deque = field(default=None)  # recent judged activations: True = failed
    snapshot: deque = field(default=None)  # successes in the context it was learned in
    recent: deque = field(default=None)  # later successes
    failures: list[EpisodeTrace] = field(default_factory=list)
    failure_episodes: list[int] = field(default_factory=list)
    checks: deque = field(default=None)  # outcomes of its greedy activations: True = failed
    futile: set = field(default_factory=set)  # (cell, bit) left out of its trees: not tried again
    given_up: set = field(default_factory=set)  # those of them from repairs given up

    def __post_init__(self) -> None:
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
        # activation it was designed for costs. (Own steps are whole numbers: their sum is
        # exact, and the mean the same float as numpy's, at a tenth of its cost.)
        mean = max(sum(self.baseline) / len(self.baseline), self.designed)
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
    features: dict[int, int]  # cell -> indicator bit: the candidates' percepts that arm it
    zone: frozenset[int]  # cells along the parent from the trigger onward
    trigger: tuple[int, int, int]  # (x, y, bit)
    policy: Policy  # pi_g
    measured_steps: float | None = None  # steps from the parent's start until restored
    measured_length: float | None = None  # pi_g's own path length from the trigger
    restore_cell: tuple[int, int] | None = None  # (x, y) where its percept is restored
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
    retired: bool = False  # found not needed, or undoing another: no longer arms or fires
    fire_step: float | None = None  # the parent's steps until it took over (greedy runs)
    # Its parent's successful activations since the merge, for moving its trigger earlier
    # (``classifier.earlier_triggers``): those it took over in, cut where it did (the first
    # time), and those it did not take over in; and its firings since the last look.
    fired: deque = field(default_factory=lambda: deque(maxlen=TRIGGER_MEMORY))
    unfired: deque = field(default_factory=lambda: deque(maxlen=TRIGGER_MEMORY))
    new_firings: int = 0
    lookups: int = 0  # looks for earlier triggers so far (``refine_lookups`` at most)
    # Cells of its parent's path further along it than any the failures it was learned from
    # reached (past the door, as its parent goes): a pi_g that comes to one went round the
    # door, and hands control back there as if restored (``HybridPolicy._rejoined``). Set at
    # the merge (``ProspectiveLearner._rejoin_cells``).
    rejoin: frozenset[int] = frozenset()
    rejoins: int = 0  # activations that ended so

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
    abandoned: bool = False  # given up: no restore, or only at a served policy's button
    refines: int | None = None  # a search for an earlier trigger of this contingency

    def to_dict(self) -> dict:
        d = asdict(self)
        for c in d['candidates']:
            c.pop('last_path', None)
        d['episodes_detect'] = len(self.failure_episodes)
        d['episodes_learn'] = (None if self.merged_episode is None
                               else self.merged_episode - self.tree_episode)
        return d


def common_path(traces: Iterable[EpisodeTrace]) -> frozenset[int]:
    """The cells at least half of ``traces`` passed, acting there itself: a policy's path
    (P10)."""
    counts: dict[int, int] = {}
    for t in traces:
        for cell in t.own_cells:
            counts[cell] = counts.get(cell, 0) + 1
    return frozenset(cell for cell, n in counts.items() if 2 * n >= len(traces))
