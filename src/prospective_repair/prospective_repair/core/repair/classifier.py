"""Steps 3-4: the data set D of a failing policy, and the percept g that predicts its failure.

D (``DataSet``) holds, per activation of the failing policy, the indicator bits first seen in
each cell and whether the activation succeeded. Step 4 (``find_percept``) fits a C4.5-style tree
(scikit-learn, entropy criterion) on D; its root split is g, an indicator (cell, bit) and the
reading for which g rejects (predicts failure), kept only if it raises the failure rate
significantly (a one-sided Fisher test over the percepts that vary in D). The states where g
rejects, the cells along the policy whose indicator reads like g's, are the candidate triggers
steps 6-8 learn pi_g from (``candidate_triggers``).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from itertools import chain

import numpy as np
from scipy.stats import fisher_exact
from sklearn.tree import DecisionTreeClassifier

from ..config import RepairConfig
from .schema import EpisodeTrace


@dataclass(eq=False)
class DataSet:
    """Step 3's data set D, and the matrix step 4 fits on it: a row per activation (successes
    first), a column per (cell, bit) of the cells seen in enough of the failures and in some
    success; NaN where the activation did not pass the cell, or where the column is left out
    (its reading never changes, or it is excluded)."""

    successes: list[EpisodeTrace]
    failures: list[EpisodeTrace]
    n_indicators: int
    cells: list[int]  # the columns' cells, ``n_indicators`` columns each, in cell order
    X: np.ndarray  # float[activation, column]: the bit read on the first visit, 0 or 1
    y: np.ndarray  # int[activation]: 1 success, 0 failure
    varying: int  # the columns left in (the Fisher test's correction)

    @classmethod
    def of(cls, successes: list[EpisodeTrace], failures: list[EpisodeTrace], n_indicators: int,
           rc: RepairConfig, exclude: set[tuple[int, int]] | frozenset = frozenset()
           ) -> DataSet:
        """D of these activations. ``exclude`` holds (cell, bit) features not to use."""
        rows = [*successes, *failures]
        y = np.array([1] * len(successes) + [0] * len(failures))

        def coverage(traces: list[EpisodeTrace]) -> dict[int, float]:
            counts = Counter(chain.from_iterable(t.first_bits for t in traces))
            return {c: n / len(traces) for c, n in counts.items()}

        cov_s, cov_f = coverage(successes), coverage(failures)
        cells = sorted(c for c in cov_f if cov_f[c] >= rc.coverage
                       and cov_s.get(c, 0) >= max(rc.success_coverage, 1e-12))  # in a success
        # The packed bits of each row's first visit to each cell (-1: not passed), unpacked
        # into a column per (cell, bit): 0.0 or 1.0, NaN where the cell was not passed.
        packed = np.array([[t.first_bits.get(cell, -1) for cell in cells] for t in rows],
                          dtype=np.int64).reshape(len(rows), len(cells))
        unpacked = (packed[:, :, None] >> np.arange(n_indicators)) & 1
        X = np.where(packed[:, :, None] >= 0, unpacked, np.nan).reshape(
            len(rows), len(cells) * n_indicators)
        # A reading that never changes carries no signal; left in, the tree splits on whether
        # the cell was visited at all (its missing values), not on what its indicator showed.
        seen = ~np.isnan(X)
        low = np.where(seen, X, 2.0).min(axis=0, initial=2.0)
        high = np.where(seen, X, -1.0).max(axis=0, initial=-1.0)
        excluded = np.array([(cells[j // n_indicators], j % n_indicators) in exclude
                             for j in range(X.shape[1])], dtype=bool)
        X[:, ~seen.any(axis=0) | (low == high) | excluded] = np.nan
        varying = int((~np.isnan(X)).any(axis=0).sum())
        return cls(list(successes), list(failures), n_indicators, cells, X, y, varying)

    def column(self, cell: int, bit: int) -> int:
        return self.cells.index(cell) * self.n_indicators + bit

    def reading(self, cell: int, bit: int) -> np.ndarray:
        """The bit (cell, bit) read on each row's first visit to the cell (NaN: not passed),
        whether D has a column for it or not."""
        return np.array([(t.first_bits[cell] >> bit) & 1 if cell in t.first_bits else np.nan
                         for t in (*self.successes, *self.failures)], dtype=float)

    def visited(self, cell: int) -> np.ndarray:
        """bool[row]: the activation passed ``cell`` (before its row was cut, for a cut one)."""
        return np.array([cell in t.first_step for t in (*self.successes, *self.failures)],
                        dtype=bool)

    def places(self) -> dict[int, float]:
        """Every cell's place along the policy: its mean first-visit step in the successes."""
        order = {}
        for cell in self.cells:
            steps = [s.first_step[cell] for s in self.successes if cell in s.first_step]
            order[cell] = float(np.mean(steps))
        return order


@dataclass
class TreeResult:
    """Step 4's percept g (the root split of the tree learned from D) and how the tree did."""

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


def find_percept(d: DataSet, width: int, rc: RepairConfig, rng: np.random.Generator
                 ) -> TreeResult | None:
    """Step 4: the percept g that separates success from failure in D, or None (D then grows
    until one does).

    Failure may be intermittent (the robot sometimes presses a button by chance, P11): g need
    not predict every failure; its rejecting reading must raise the failure rate, significantly
    given how many percepts vary in D."""
    if not d.successes or not d.failures or d.varying == 0:
        return None
    X, y = d.X, d.y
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
    rise, p_value = association(X[:, root], y, reject_value)
    if rise <= 0 or p_value > rc.significance / d.varying:
        return None  # no percept raises the failure rate beyond chance: wait for more data
    cell = d.cells[root // d.n_indicators]
    return TreeResult(x=cell % width, y=cell // width, bit=root % d.n_indicators,
                      reject_value=reject_value, depth=int(tree.get_depth()),
                      leaves=int(tree.get_n_leaves()), accuracy=float(tree.score(X, y)),
                      n_success=len(d.successes), n_failure=len(d.failures),
                      n_features=int(X.shape[1]), p_value=p_value)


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


def reads_like(col: np.ndarray, own: np.ndarray, reject_value: int, rc: RepairConfig) -> bool:
    """A percept's column of D reads like another's (the same door, as far as D can tell): it
    agrees with ``own`` on ``candidate_agreement`` of the rows where both were seen, of those
    where ``own`` reads ``reject_value``, and of those where it reads ``reject_value`` itself
    (two percepts of one door reject together). Successes, where every door reads open,
    outnumber the failures, so on all rows alone a percept of another door that reads shut in
    a few failures (a button pressed while the robot wandered after failing) would agree; and
    where ``own`` rejects in a few rows only, a percept of another door shut in those rows too
    (a stage closed one, a button pressed by chance the other) agrees there, but it also reads
    shut where ``own`` reads open."""
    both = ~np.isnan(col) & ~np.isnan(own)
    rejecting = both & (own == reject_value)
    its = both & (col == reject_value)
    return not any(m.any() and np.mean(col[m] == own[m]) < rc.candidate_agreement
                   for m in (both, rejecting, its))


def rejects_restored(d: DataSet, g: TreeResult, restored: list[tuple[int, int, int]],
                     width: int, rc: RepairConfig) -> bool:
    """g rejects the reading that a merged contingency restores: g's column reads like one of
    ``restored``'s features (cell, bit, that contingency's reject value; the same door, as far
    as D can tell) and g rejects the other reading. A contingency on g would undo the other's
    work (press the same button back), and the two would take turns wherever both fire."""
    gcol = d.X[:, d.column(g.y * width + g.x, g.bit)]
    for cell, bit, reject_value in restored:
        if reject_value == g.reject_value:
            continue
        own = d.reading(cell, bit)
        if (~np.isnan(own) & ~np.isnan(gcol)).any() and reads_like(gcol, own, reject_value, rc):
            return True
    return False


def candidate_triggers(d: DataSet, g: TreeResult, width: int, rc: RepairConfig
                       ) -> list[Candidate]:
    """The states where g rejects: every feature along the policy that reads like g (the same
    door, as far as D can tell) and raises the failure rate too, in path order."""
    X, y = d.X, d.y
    root = d.column(g.y * width + g.x, g.bit)
    order = d.places()
    gcol = X[:, root]
    candidates = []
    for j in range(X.shape[1]):
        col = X[:, j]
        ok = ~np.isnan(col)
        if (y[ok] == 0).sum() < min(2, len(d.failures)) or (y[ok] == 1).sum() < 2:
            continue
        # The same door as g (P12: a door the robot closed itself may fail the policy too; its
        # percepts are another repair's).
        if not reads_like(col, gcol, g.reject_value, rc):
            continue
        if association(col, y, g.reject_value)[0] > 0:
            cell, bit = d.cells[j // d.n_indicators], j % d.n_indicators
            candidates.append(Candidate(cell % width, cell // width, bit, order[cell],
                                        is_g=j == root))
    candidates.sort(key=lambda c: (c.order, c.y, c.x, c.bit))
    return candidates


def earlier_triggers(d: DataSet, reject_value: int, zone: frozenset[int], width: int,
                     rc: RepairConfig, known: set[tuple[int, int]],
                     restore: tuple[int, int], path: frozenset[int],
                     trigger: tuple[int, int, int] | None = None) -> list[Candidate]:
    """Percepts that predict a merged contingency's takeover before it happens: D here holds
    its parent's successful activations, those it took over in (the failures' rows, cut where
    it did) and those it did not. A candidate is a (cell, bit) on the parent's ``path`` (where
    it acts itself: a child's cells are in D too) and outside the contingency's zone, whose
    ``reject_value`` reading raises the rate of takeovers significantly (the test of g's
    split), not in ``known`` (its features, the percepts its repair already weighed), in path
    order. None lies before the last one before the place along the parent nearest to the
    ``restore`` cell (its button): from earlier, pi_g would only walk the parent's way under
    another name, across doors whose contingencies cannot serve it. A candidate must also read
    like the contingency's own ``trigger`` (x, y, bit) where D saw both (``reads_like``): a
    percept of another door can predict the takeovers too (doors a stage closes together), and
    would fire the contingency where its own door is open. Rows in which the robot stepped on
    the ``restore`` cell are left out of that comparison: there it pressed the button, so the
    door may have changed between the two readings (a button beside the parent's way, pressed
    by an exploring step), and two percepts of one door disagree. The trigger search then
    measures whether pi_g is cheaper from there."""
    X, y = d.X, d.y
    bx, by = restore
    own = None
    if trigger is not None:  # (its column is left out of D: ``known`` holds the trigger)
        tx, ty, tbit = trigger
        own = d.reading(ty * width + tx, tbit)
        unpressed = np.where(d.visited(by * width + bx), np.nan, own)  # (NaN: left out)
        if (unpressed == reject_value).any():  # (else, a button on the way: all rows)
            own = unpressed
    order = {cell: o for cell, o in d.places().items() if cell in path}
    if not order:
        return []
    near = min(order, key=lambda cell: (abs(cell % width - bx) + abs(cell // width - by),
                                        order[cell]))
    candidates = []
    for j in range(X.shape[1]):
        cell, bit = d.cells[j // d.n_indicators], j % d.n_indicators
        if cell in zone or cell not in order or (cell, bit) in known:
            continue
        col = X[:, j]
        ok = ~np.isnan(col)
        if (y[ok] == 0).sum() < 2 or (y[ok] == 1).sum() < 2:
            continue  # seen before the takeover (where the rows are cut) and without one
        if own is not None and not reads_like(col, own, reject_value, rc):
            continue
        rise, p_value = association(col, y, reject_value)
        if rise > 0 and p_value <= rc.significance / max(d.varying, 1):
            candidates.append(Candidate(cell % width, cell // width, bit, order[cell]))
    candidates.sort(key=lambda c: (c.order, c.y, c.x, c.bit))
    before = [i for i, c in enumerate(candidates) if c.order < order[near]]
    return candidates[before[-1]:] if before else candidates


def fit_classifier(successes: list[EpisodeTrace], failures: list[EpisodeTrace], width: int,
                   n_indicators: int, rc: RepairConfig, rng: np.random.Generator,
                   exclude: set[tuple[int, int]] | frozenset = frozenset()
                   ) -> tuple[TreeResult, list[Candidate], dict[int, float]] | None:
    """Step 4 on the data set D of these activations: g, the candidate triggers in path order,
    and the place along the policy of every cell in D (``DataSet.places``); None if no percept
    predicts the failures. ``exclude`` holds (cell, bit) features not to use."""
    d = DataSet.of(successes, failures, n_indicators, rc, exclude)
    g = find_percept(d, width, rc, rng)
    if g is None:
        return None
    return g, candidate_triggers(d, g, width, rc), d.places()
