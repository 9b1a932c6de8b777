"""The hybrid policy pi': executing the schema's tree, one percept at a time.

During an episode the running policies form a stack of frames (``_Frame``): pi at the bottom,
the policy that acts on top. Each step pi' arms every contingency whose feature it reads at the
rejecting value (and disarms it on an accepting one), fires an armed contingency in its zone on
top of the stack (``_maybe_fire``), and lets the policy on top choose (``_decide``). A pi_g whose
percept is restored (R' paid) retraces its way to where its parent knows its way and hands
control back (``_restored``, ``_returned``); pi then keeps that indicator in view and fires the
contingency again if it is lost (SPEC P9).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..rules import (bumped_py, choose_py, looped_py, NAN_ROW, note_choice_py, pack_bits,
                     replay_py, stale_py)
from ..world import Percept, Watch
from .schema import EpisodeTrace, EXECUTE, PI

if TYPE_CHECKING:
    from .classifier import Candidate
    from .plain import Rows
    from .schema import Contingency, Policy


@dataclass(slots=True)
class Decision:
    """What the learner sends the world: an action and, while a contingency runs, the indicator
    it keeps in view. (Built once per step: not frozen, which costs about 1 us more.)"""

    action: int
    watch: Watch | None = None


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
    refired: bool = False  # the monitor fired it again (its parent lost the restored percept)
    bypassed: set[int] = field(default_factory=set)  # children that went round their doors
    # (child, the child whose restore it followed) -> how often it took over so (``_undoes``)
    handoffs: dict[tuple[int, int], int] = field(default_factory=dict)
    path: list[tuple[int, int]] = field(default_factory=list)
    cells: list[int] = field(default_factory=list)  # pi_g: the cells of its way there
    transitions: list[tuple[int, int, float, int]] = field(default_factory=list)
    first_step: dict[int, int] = field(default_factory=dict)
    first_bits: dict[int, int] = field(default_factory=dict)
    mirrored: int = 0  # first visits copied into the episode's ``seen`` row (plain_run)
    own_cells: set[int] = field(default_factory=set)  # where its policy chose a move itself
    # child contingency index -> this activation as it was when that child first took over
    took_over: dict[int, EpisodeTrace] = field(default_factory=dict)

    @property
    def key(self) -> int:
        return PI if self.contingency is None else self.contingency.index

    @property
    def after_rejoin(self) -> bool:
        """The child that began the current segment went round its door (``_rejoined``)
        instead of restoring its percept: it is bypassed, so it cannot have restored since."""
        return self.after is not None and self.after.index in self.bypassed


@dataclass
class _EpisodeState:
    """The episode under way: the stack of pi', what is armed, and what the checks, probes and
    the repair in progress note of it."""

    s: int = -1
    a: int = -1
    avoid: int = 0  # the moves that left the robot where it is (``rules.bumped``), or NO_AVOID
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


class HybridPolicy:
    """pi' as part of the learner (``learner.ProspectiveLearner``): the stack of the episode
    under way (``_ep``), which policy acts, arming, firing and handing back. Judging a finished
    activation (``_judge``, step 3) and the repair in progress (``_repair``, steps 5-8) are the
    learner's."""

    # -- pi': which policy acts -------------------------------------------------------------------
    def _decide(self, p: Percept) -> Decision:
        """pi' on a percept: arm and fire contingencies, then the policy on top of the stack
        chooses (pi_g on its way back retraces its cells instead)."""
        ep = self._ep
        cell = p.y * self.width + p.x
        ep.avoid = bumped_py(ep.avoid, ep.s, ep.a, cell)
        self._arm(p, cell)
        self._maybe_fire(p, cell)
        top = ep.stack[-1]
        while top.phase == 1 and not _adjacent(cell, top.route[0], self.width):
            self._returned()  # a child moved it off its way back: hand over here
            top = ep.stack[-1]
        c = top.contingency
        if self.learning:  # (what its activation is judged by)
            top.own_cells.add(cell)
        if top.phase == 1:
            a = _move_towards(cell, top.route[0], self.width)
        else:
            q = self.pi if c is None else c.q
            cache = self._plain
            epsilon = self._epsilon(top)
            bits = pack_bits(p.indicators)
            avoid = looped_py(ep.avoid, cache.tried, cell, cache.epoch, bits, epsilon == 0.0)
            left_out = stale_py(avoid, self._learns(c), self._policy(top).raise_only(cell))
            draws = self._draws
            draws.ready()
            a = choose_py(q, cell, epsilon, left_out, *draws.source)
            if a == NAN_ROW:
                raise FloatingPointError(f'Q row {q[cell].tolist()} holds NaN')
            note_choice_py(cache.tried, cell, cache.epoch, bits, a)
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
                if rs.measuring and not frame.explored:
                    limit = rs.run_limit(frame.cells[0])
                    if frame.own <= limit:
                        return 0.0, limit
                frame.explored = True
        return self.epsilon, math.inf

    # -- arming and firing ------------------------------------------------------------------------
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
                ep.stack[-1].refired = True
                continue
            fire = None
            for c in self._fireable(ep.stack):
                if (c.index in ep.armed and c.index not in top.bypassed
                        and cell in self._zone(c) and not self._hold_back(c)):
                    fire = c
                    break
            if fire is None:
                return
            if self._undoes(top, fire) is fire:
                continue  # removed: it no longer fires
            self._push(fire, ep.armed[fire.index], p, cell)

    def _undoes(self, top: _Frame, c: Contingency) -> Contingency | None:
        """``c`` is about to take over from ``top`` right after another contingency's restore.
        If both restore their percepts at the same cell (one button) and, in this activation
        of ``top``, each has taken over ``undo_handoffs`` times right after the other's
        restore, they undo each other: the button that restores one's percept spoils the
        other's, so the two percepts are the two readings of one door and one of them was
        learned from failures that had another cause. The newer one is removed (the older was
        learned first and worked until then) and its percepts are left out of its parent's
        later trees, so the same repair does not come back. Returns the one removed.

        (Two contingencies whose paths cross each other's buttons also take turns, but they
        restore at different cells, and each is needed.)"""
        if not self._counts_handoff(top, c):
            return None
        other = top.after
        pair = (c.index, other.index)
        n = top.handoffs[pair] = top.handoffs.get(pair, 0) + 1
        need = self.rc.undo_handoffs
        if n < need or top.handoffs.get((other.index, c.index), 0) < need:
            return None
        newer = c if c.index > other.index else other
        if self._repair is not None and newer is self._repair.contingency:
            return None  # its search for an earlier trigger is under way: that search judges it
        newer.retired = True
        parent = self._policy_of(newer.parent)
        parent.futile |= set(newer.features.items())
        parent.given_up -= set(newer.features.items())  # (left out for good: not retried)
        self._event('contingency_removed', contingency=newer.index, undoes=(
            other if newer is c else c).index, handoffs=n)
        return newer

    def _counts_handoff(self, top: _Frame, c: Contingency) -> bool:
        """Does ``c`` taking over from ``top`` now count for ``_undoes``: right after another
        contingency's restore at the same cell? (The contingency being learned has no restore
        cell yet: its repair judges it; one that went round its door restored nothing.)"""
        other = top.after
        return not (other is None or other is c or not self.learning or c.restore_cell is None
                    or top.after_rejoin or c.restore_cell != other.restore_cell)

    def _takes_over_plainly(self, top: _Frame, c: Contingency) -> bool:
        """Would ``c`` firing on top of ``top`` now be ``_push`` and nothing else but noting
        the takeover: not the contingency being learned, no hand-over to count for
        ``_undoes``, not one to hold back? (The compiled executor makes such firings.)"""
        rs = self._repair
        return not ((rs is not None and c is rs.contingency) or self._counts_handoff(top, c)
                    or self._may_hold_back(c))

    def _policy_of(self, key: int) -> Policy:
        return self.root if key == PI else self.contingencies[key].policy

    def _hold_back(self, c: Contingency) -> bool:
        """In a check, hold back a contingency that is still on trial where it would fire (once
        per episode, one contingency): does its policy reach its goal without it?"""
        ep = self._ep
        if ep.held_back is not None:
            return ep.held_back is c
        if self._may_hold_back(c):
            ep.held_back = c
            ep.held_watch = ep.armed[c.index]
            ep.held_rejecting = True
            return True
        return False

    def _may_hold_back(self, c: Contingency) -> bool:
        """Would ``_hold_back`` hold ``c`` back where it fires now (none is held back yet)?"""
        ep = self._ep
        return (ep.held_back is None and ep.check and not ep.check_over and self.learning
                and self.mode == EXECUTE and c.last_check_ok and c.needed == 0
                and len(ep.stack) == 1 and c.not_needed < self.rc.ablation_tests
                and c.index not in ep.fired_set)

    def _fireable(self, stack: list[_Frame], rows: Rows | None = None,
                  keys: tuple[int, ...] | None = None) -> list[Contingency]:
        """The contingencies that may take over from the top of ``stack``: its policy's own,
        then, from the policy below it down to pi, theirs that were learned before the one on
        top (its pi_g was learned with their percepts accepting, so their doors may lie on its
        way). None that is running already. (Kept per stack of policies while the live
        contingencies are the same, ``plain.Rows``; ``rows`` and ``keys``, the stack's, when
        the caller has them.)"""
        if rows is None:
            rows = self._plain.rows(self._all_contingencies())
        if keys is None:
            keys = tuple([f.key for f in stack])
        out = rows.fireable.get(keys)
        if out is None:
            out = rows.fireable[keys] = _fireable(rows.conts, keys)
        return out

    def _push(self, c: Contingency, watch: Watch, p: Percept, cell: int) -> None:
        """``c`` fires at ``cell``: what the repair under way and an earlier trigger's search
        note of it, then ``_stack``."""
        ep = self._ep
        parent = ep.stack[-1]
        candidate = None
        rs = self._repair
        if rs is not None and c is rs.contingency and not ep.fired_repair:
            # The first firing measures the designated candidate; a re-fire (the monitor's, at
            # the button) is part of the same run, not another measure.
            candidate = rs.candidates[ep.designated]
            ep.fired_repair = True
            ep.fire_step = p.step - parent.start
            if self.learning:
                rs.greedy_path(parent.first_step)
        if self._notes_takeover(c):
            self._note_takeover(c, p.step)
        self._stack(c, watch, p.step, cell).candidate = candidate

    def _note_takeover(self, c: Contingency, step: int) -> None:
        """What ``c``'s parent had seen when ``c`` took over at episode step ``step`` (on top
        of the parent, or of a policy the parent's activation runs): percepts there that
        predict its takeovers may let it take over earlier (``learner._look_earlier``)."""
        ep = self._ep
        owner = next((f for f in reversed(ep.stack) if f.key == c.parent), None)
        if owner is not None and c.index not in owner.took_over:
            owner.took_over[c.index] = EpisodeTrace(
                step - owner.start, False, True, dict(owner.first_step),
                dict(owner.first_bits))

    def _stack(self, c: Contingency, watch: Watch, step: int, cell: int) -> _Frame:
        """``c`` takes over at ``cell`` at episode step ``step``, keeping ``watch`` in view: a
        new activation on top of the stack (its parent's segment ends). The compiled executor's
        firings end here too (``plain.plain_run_done``)."""
        ep = self._ep
        parent = ep.stack[-1]
        frame = _Frame(c, watch, step)
        frame.cells.append(cell)
        frame.first_step[cell] = 0
        frame.first_bits[cell] = parent.first_bits.get(cell, 0)
        self._end_segment(parent, goal=False)
        self._plain.new_segment()
        c.activations += 1
        parent.monitor = None
        parent.interrupted = True
        ep.stack.append(frame)
        ep.fired = True
        ep.fired_set.add(c.index)
        return frame

    def _notes_takeover(self, c: Contingency) -> bool:
        """Does ``_push`` note what ``c``'s parent had seen when it took over?"""
        return (self.learning and self.rc.refine_after and c.lookups < self.rc.refine_lookups
                and c.restore_cell is not None)

    def _end_segment(self, frame: _Frame, goal: bool) -> None:
        """A segment of an activation ends: it reached its goal or handed control to a child.
        A return from a child's restore all the way to the goal is that child's return cost
        (not one from where a child went round its door: that is further along)."""
        if (goal and frame.after is not None and not frame.after_rejoin and not frame.failed
                and self.judging):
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
        rs = self._repair
        if rs is not None and not any(k is rs.contingency for k in live):
            live.append(rs.contingency)  # (a search for an earlier trigger has it merged)
        return live

    def _zone(self, c: Contingency) -> frozenset[int]:
        if self._repair is not None and c is self._repair.contingency:
            return self._repair.zones[self._ep.designated]
        return c.zone

    def _policy(self, frame: _Frame) -> Policy:
        return self.root if frame.contingency is None else frame.contingency.policy

    def _learns(self, c: Contingency | None) -> bool:
        """Does the acting policy (pi, or ``c``'s pi_g) learn from its steps: pi' learns, and pi
        not in a greedy probe."""
        return self.learning and (c is not None or not self._ep.probe)

    # -- a restore (R' paid), and handing back ----------------------------------------------------
    def _restored_under_child(self, frame: _Frame, p: Percept) -> bool:
        """The acting pi_g's percept reads restored on its first step since a child handed
        control back to it: while the child acted, the robot kept the child's percept in view,
        not this one, so it came back somewhere on the child's way (the child's path crossed
        this one's button, or the child's button toggles this door too), unless the robot now
        stands where it is known to come back (its button's cell). While a repair's button is
        not yet known, a first step that did enter it is taken for the child's too."""
        if frame.after is None or frame.segment != 1:
            return False
        known = frame.contingency.restore_cell
        rs = self._repair
        if rs is not None and frame.contingency is rs.contingency:
            known = rs.record.restore_cell
        return known != (p.x, p.y)

    def _restored(self, p: Percept, cell: int, foreign: bool = False,
                  by_child: bool = False) -> None:
        """The watched percept of the acting contingency is restored: R' was paid (not for
        ``foreign`` or ``by_child``). Replay the way there backwards so the value of restoring
        reaches its start; then pi_g heads back to where its parent knows its way (its second
        half), unless it is there already.

        ``foreign``: a merged contingency's percept came back with the robot elsewhere than at
        its button's cell, so the feature that armed it shows another door (D could not tell
        them apart; the repair's own candidates are dropped for this too). No R' was paid, the
        way there is not replayed (pi_g would learn that button), and the feature no longer
        arms it (its trigger's stays).

        ``by_child``: it came back while a child acted (``_restored_under_child``): where is
        not known. No R' was paid, nothing is replayed or dropped, and the run measures no
        cost and no restore cell for the trigger search under way (else the first such
        restore would fix the button's cell at the place of the hand-back, and the true
        button's restores would then count as another door's). The activation still ends as
        a success (its subgoal holds), judged so as any other."""
        ep = self._ep
        frame = ep.stack[-1]
        c = frame.contingency
        if by_child:
            self._event('restored_by_child', contingency=c.index, x=p.x, y=p.y,
                        child=frame.after.index)
            frame.candidate = None  # (a repair's run: neither a restore nor a length)
        elif foreign:
            watch = frame.watch
            at = watch.y * self.width + watch.x
            if (self.learning and c.features.get(at) == watch.bit
                    and (watch.x, watch.y, watch.bit) != c.trigger):
                del c.features[at]
                self._event('feature_dropped', contingency=c.index, x=watch.x, y=watch.y,
                            bit=watch.bit, restored_at=[p.x, p.y])
        else:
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
            elif cand.foreign and c.features.get(cand.y * self.width + cand.x) == cand.bit:
                del c.features[cand.y * self.width + cand.x]
            ep.measured = True
        parent = self._policy(ep.stack[-2])
        route = _retrace(frame.cells, parent.knows)
        if parent.knows(cell) or not route:
            self._returned()
        else:
            frame.phase, frame.route = 1, route

    def _handed_back(self) -> None:
        """The compiled executor's restore and hand-back (``executor._hand_back``), taken
        back: ``_restored`` where the acting pi_g's percept came back (learning: at its
        button's cell, R' paid) and its parent knows its way: its way there replayed, and
        ``_returned``."""
        frame = self._ep.stack[-1]
        c = frame.contingency
        self._replay(c, c.q, frame.transitions)
        frame.transitions = []
        self._returned()

    def _rejoins(self, c: Contingency, cell: int) -> bool:
        """Does pi_g's step into ``cell`` end its activation without its percept restored
        (``_rejoin``)? Not while another contingency is armed: a door the robot has still to
        open may need this one's open on the way to its button. (One removed since it was
        armed no longer counts.)"""
        if cell not in self._rejoin(c):
            return False
        ep = self._ep
        bypassed = ep.stack[-2].bypassed
        live = {k.index for k in self._all_contingencies()}
        return all(k == c.index or k in bypassed or k not in live for k in ep.armed)

    def _rejoin(self, c: Contingency | None, under: int | None = None) -> frozenset[int]:
        """The cells where the acting ``c``'s pi_g hands back with its percept still
        rejecting: the cells of its parent's path further along it than any the failures it
        was learned from reached (``Contingency.rejoin``): the parent's way on from there does
        not pass the door. Only while it acts for its parent (fired on top of a policy it
        serves, that policy's way is not its parent's path), and not while a trigger search
        for ``c`` is under way (it measures restores). ``under``: the key of the policy it
        runs on top of (default: the one below the top of the stack)."""
        if c is None:
            return frozenset()
        if under is None:
            under = self._ep.stack[-2].key
        if (not c.rejoin or under != c.parent
                or (self._repair is not None and self._repair.contingency is c)):
            return frozenset()
        return c.rejoin

    def _buttons(self, c: Contingency | None) -> frozenset[int]:
        """The cells where R' charges ``c``'s pi_g for a step (``button_cost``): the buttons
        (restore cells) of the other live contingencies, but for its own button's cell. A step
        there toggles that door, which the other may have opened on the way. None for pi."""
        if c is None or not self.rc.button_cost:
            return frozenset()
        own = c.restore_cell
        rs = self._repair
        if rs is not None and c is rs.contingency:
            own = rs.record.restore_cell
        w = self.width
        return self._plain.interned(frozenset(
            k.restore_cell[1] * w + k.restore_cell[0] for k in self._all_contingencies()
            if k is not c and k.restore_cell is not None and k.restore_cell != own))

    def _rejoined(self, p: Percept) -> None:
        """pi_g went round the door to its parent's path (R' was paid): replay its way as for
        a restore, and hand control back here. Its percept still rejects: nothing keeps it in
        view, and it no longer fires on top of this activation of its parent; it stays armed,
        so it may still fire, in its zone, on top of a policy that serves the parent."""
        frame = self._ep.stack[-1]
        c = frame.contingency
        self._replay(c, c.q, frame.transitions)
        frame.transitions = []
        c.rejoins += 1
        if c.rejoins == 1:
            self._event('contingency_rejoined', contingency=c.index, x=p.x, y=p.y)
        self._returned(rejoined=True)

    def _returned(self, rejoined: bool = False) -> None:
        """pi_g is done (its percept restored, and where its parent knows its way, or
        ``rejoined``): judge the activation and hand control back to the policy it
        interrupted."""
        ep = self._ep
        frame = ep.stack.pop()
        c = frame.contingency
        parent = ep.stack[-1]
        rs = self._repair
        if frame.candidate is not None and self.learning:
            frame.candidate.lengths.append(frame.own)  # there and back
        if rs is not None and c is rs.contingency and self.learning:
            rs.activations.append(self._trace(frame, True))
        self._judge(frame, success=True, vote=not rejoined)
        if rejoined:
            parent.bypassed.add(c.index)
        else:
            ep.armed.pop(c.index, None)
        parent.segment = 0  # the parent's clock starts again where it takes over
        self._plain.new_segment()
        parent.after = c
        if parent.contingency is None and not frame.refired and not rejoined:
            # Keep the restored indicator in view, once: if pi loses it again right after the
            # monitor's re-fire restored it, pi walks over the button on its way (the door it
            # toggles is not in its way), and firing again would only toggle it back and forth
            # for ever; the contingency's own features still arm it in its zone.
            parent.monitor = (c, frame.watch)

    def _replay(self, c: Contingency, q: np.ndarray,
                transitions: list[tuple[int, int, float, int]]) -> None:
        """Replay a successful sub-episode backwards ``replay_sweeps`` times at
        ``replay_alpha``, so the value of reaching its end reaches its start."""
        if self.learning and self.rc.replay_sweeps and transitions:
            s, a, r, s2 = (np.array(column) for column in zip(*transitions))
            replay_py(q, self._plain.mask(c.policy.path), s, a, r.astype(np.float64), s2,
                      self.rc.replay_sweeps, self.rc.replay_alpha, self.qc.gamma)

    # -- what the running activations keep --------------------------------------------------------
    def _record(self, p: Percept, cell: int) -> None:
        """Note the cell's indicator bits on the first visit of every running activation
        (learning: nothing reads them otherwise)."""
        if not self.learning:
            return
        bits = -1
        for frame in self._ep.stack:
            if cell not in frame.first_step:
                if bits < 0:
                    bits = pack_bits(p.indicators)
                frame.first_step[cell] = p.step - frame.start
                frame.first_bits[cell] = bits

    def _trace(self, frame: _Frame, success: bool) -> EpisodeTrace:
        ep = self._ep
        greedy = frame.greedy_failure or (ep.check and not ep.check_over)
        return EpisodeTrace(frame.own, success, frame.failed or not success, frame.first_step,
                            frame.first_bits, greedy, frame.own_cells)


def _fireable(conts: list[Contingency], keys: tuple[int, ...]) -> list[Contingency]:
    """``HybridPolicy._fireable`` of the policies ``keys`` (pi first) among ``conts``."""
    running = set(keys)
    top = keys[-1]
    out = [c for c in conts if c.parent == top and c.index not in running]
    if top != PI:
        for key in reversed(keys[:-1]):
            out += [c for c in conts
                    if c.parent == key and c.index not in running and c.index < top]
    return out


def _retrace(cells: list[int], known: Callable[[int], bool]) -> list[int]:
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
