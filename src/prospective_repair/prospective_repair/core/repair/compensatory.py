"""Steps 5-8: the subgoal MDP <S, A, R'> and the search for its compensatory policy pi_g.

The subgoal MDP has pi's states and actions; its reward R' (``subgoal_reward``) is paid when
the indicator a running pi_g watches is restored to the reading g accepts
(``percept_restored``, SPEC P1). pi_g is learned from one candidate trigger (a state where g
rejects) at a time, in a search that widens from the failure backwards along the failing
policy, then measures candidates in the order of a lower bound on their cost
(``TriggerSearch``, SPEC P2, P14).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ..config import RepairConfig
from ..rules import BUTTON_CELL, subgoal_reward_py
from .schema import PI

if TYPE_CHECKING:
    from ..world import Percept
    from .classifier import Candidate
    from .schema import Contingency, EpisodeTrace, RepairRecord


def percept_restored(p: Percept, c: Contingency) -> bool:
    """Step 5: the indicator ``c`` watches reads what g accepts again (it is in view and does
    not read the rejecting value): the subgoal is reached."""
    return p.watched >= 0 and p.watched != c.reject_value


def subgoal_reward(p: Percept, restored: bool, rc: RepairConfig, button: bool = False) -> float:
    """Step 5's R': the world's reward, plus ``subgoal_reward`` on the step that restores the
    watched indicator (then the sub-episode ends), less ``button_cost`` on a step into another
    contingency's ``button`` cell."""
    return subgoal_reward_py(p.reward, restored, rc.subgoal_reward,
                             BUTTON_CELL if button else 0, rc.button_cost)


class TriggerSearch:
    """Steps 6-8 in progress: "local adjustments whose scope expands" (the paper).

    pi_g is learned from the candidate nearest the failure first, widening backwards along the
    failing policy (``rounds`` episodes each) until a first restore shows the cell where the
    percept is restored. From then on the failing policy and pi_g run greedily, so a run from a
    candidate measures what the greedy hybrid policy would pay there; each candidate's cost is
    bounded below by the step at which the greedy failing policy enters its zone plus the grid
    distance from there to that cell. Candidates are measured in the order of that bound, and
    the search stops when no unmeasured candidate can beat the best measured one (which must
    restore within pi's budget when pi is the failing policy), or after
    ``max_repair_episodes`` episodes with pi_g running (and as many in which the failing context
    did not occur)."""

    def __init__(self, record: RepairRecord, contingency: Contingency, order: dict[int, float],
                 width: int, rc: RepairConfig, good_enough: float = math.inf,
                 parent: int = PI) -> None:
        self.record, self.contingency, self.rc = record, contingency, rc
        # A trigger is good enough to stop at when it restores within the failing policy's
        # budget. That holds for pi only: a pi_g that fails because another door blocks its way
        # (a nested repair, or a search for an earlier trigger of a contingency that serves a
        # pi_g) has a budget of its own short way, and the button of the door in its way may lie
        # much further; the child's steps are not its parent's (the parent's segment after a
        # child restores gets a budget of its own, ``ProspectiveLearner._budget``).
        self.good_enough = good_enough if parent == PI else math.inf
        # A greedy run of pi_g longer than this is stuck in a loop: it explores from there on
        # (``run_limit``: a nested repair's runs also get the way to the button).
        self.limit = min(self.good_enough, float(len(order) + width))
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
        # a search for an earlier trigger: the contingency's features before it (restored after)
        self.saved_features: dict[int, int] | None = None
        self.unfired = 0  # episodes in which it rejected but pi_g did not take over
        # the cells the failures reached (a new contingency's ``rejoin`` leaves them out)
        self.reached: frozenset[int] = frozenset()
        self._done = not self.candidates

    @property
    def measuring(self) -> bool:
        """A restore was seen: runs are greedy and measure the candidates."""
        return self._restore is not None

    def next_designated(self) -> int:
        if not self.schedule or self.schedule[-1] != self._current:
            self.schedule.append(self._current)
        return self._current

    def run_limit(self, start: int) -> float:
        """Own steps after which a greedy run of pi_g that took over at cell ``start`` counts
        as stuck (once a restore is known). D's places plus the grid's width is the scale of the
        failing policy's way; when that is pi's, a button beyond it is not worth its while. A
        pi_g's way is short and says nothing of how far the button of the door in its way lies:
        a nested repair's runs also get the grid distance from ``start`` to that button (else
        every greedy run to a far button counts as stuck, none is measured, and the repair is
        given up)."""
        if self.parent == PI or self._restore is None:
            return self.limit
        return self.limit + self._to_restore(start)

    def _to_restore(self, cell: int) -> int:
        """The grid distance from ``cell`` to the cell where the percept was restored."""
        bx, by = self._restore
        return abs(cell % self.width - bx) + abs(cell // self.width - by)

    def greedy_path(self, first_step: dict[int, int]) -> None:
        """The failing policy's first visits, greedy, up to where pi_g took over."""
        self.greedy_steps.update(first_step)
        if self._restore is not None:
            self._bound_all()

    def restore_known(self, cell: tuple[int, int]) -> None:
        """The search is for an earlier trigger of a merged contingency: where its percept is
        restored is known, so every run measures from the start."""
        self._restore = cell
        self.record.restore_cell = cell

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
            if self.record.refines is None or not cand.is_g:
                cand.foreign = True  # (the trigger a searched contingency has stays its own:
            return False  # another of its percepts armed this run)
        return True

    def _bound_all(self) -> None:
        for c, zone in zip(self.candidates, self.zones):
            steps = [self.greedy_steps[z] + self._to_restore(z)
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
        if not self.greedy_steps:
            # No firing has shown the greedy way yet (a search for an earlier trigger knows
            # its restore from the start, and its contingency may be armed where it cannot
            # take over): nothing bounds the other candidates, so none is ruled out yet.
            return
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
