"""The learner of Algorithm 1 (``ProspectiveLearner``), its steps in the paper's order.

Steps 1-2 (``set_stage``, ``absorb``): pi is learned with Q-learning in the first context and
frozen at the first change of context. Step 3 (``start_episode``, ``step``, ``_judge``,
``_outcome``): the hybrid policy pi' (``hybrid.HybridPolicy``) is executed and every activation
of every policy judged; a policy that fails repeatedly has its repair started at the episode's
end. Steps 4-5 (``_start_repair``): its data set D (``classifier.DataSet``), the percept g
(``classifier.find_percept``), the candidate triggers, and a new pi_g for the subgoal MDP whose
reward R' is ``compensatory.subgoal_reward``. Steps 6-8 run inside the episodes that follow
(``compensatory.TriggerSearch``). Step 9 (``_merge``): pi_g joins the schema
(``merge.choose_trigger``, ``merge.merge_contingency``), and step 3 goes on; a merged
contingency's later takeovers may send it through steps 6-8 again for an earlier trigger
(``_search_earlier``).
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict

import numpy as np

from ..config import LearningConfig, QConfig
from ..draws import DrawBlock
from ..qlearning import init_q
from ..rules import backup_py, NO_AVOID
from ..world import Percept, Watch
from .classifier import (Candidate, candidate_triggers, DataSet, earlier_triggers, find_percept,
                         rejects_restored, TreeResult)
from .compensatory import percept_restored, subgoal_reward, TriggerSearch
from .hybrid import _EpisodeState, _Frame, Decision, HybridPolicy
from .merge import choose_trigger, merge_contingency, set_trigger
from .plain import PlainCache, PlainRuns
from .schema import (ACQUIRE, common_path, Contingency, EpisodeTrace, EXECUTE, PI, Policy,
                     REPAIR, RepairRecord)


class ProspectiveLearner(HybridPolicy, PlainRuns):
    """The robot of Algorithm 1. Call ``set_stage`` when the teacher changes the context, then per
    episode ``start_episode(percept)`` and ``step(percept)`` until it returns None."""

    # -- the learner's state ----------------------------------------------------------------------
    def __init__(self, width: int, height: int, n_indicators: int, cfg: LearningConfig,
                 rng: np.random.Generator) -> None:
        self.width, self.height, self.n_indicators = width, height, n_indicators
        self.cfg, self.qc, self.rc = cfg, cfg.q_learning, cfg.repair
        self.rng = rng  # its per-step choices read self._draws, a block of the same stream
        self.n_cells = width * height
        self._plain = PlainCache(self.n_cells)  # plain_run's arrays that rarely change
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
        self._repair: TriggerSearch | None = None  # steps 6-8 under way
        self._pending: tuple[Policy, int] | None = None  # a repair to start when the episode ends
        self._ep: _EpisodeState | None = None

    @property
    def rng(self) -> np.random.Generator:
        """The learner's generator, where its draws so far leave it (``draws.DrawBlock``)."""
        return self._draws.generator()

    @rng.setter
    def rng(self, rng: np.random.Generator) -> None:
        self._draws = DrawBlock(rng)

    @property
    def pi(self) -> np.ndarray:
        """The general policy pi's Q-table, (x, y) -> action values."""
        return self.root.q

    # -- steps 1-2: learn pi in the first context -----------------------------------------------
    def set_stage(self, index: int) -> None:
        """The teacher changed the context. Only the fact of a change is used: after the first
        context, pi is frozen (step 2 is done) and the schema is executed (step 3)."""
        self.stage = index
        if index > 0 and self.mode == ACQUIRE:
            self.mode = EXECUTE
            self.pi_frozen = self.pi.copy()  # pi as step 2 left it (the paper's Figure 5)
            self.root.path = common_path(self.root.snapshot)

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
            self._passed(self.root, trace)
        else:
            self._streak = 0

    # -- step 3: execute pi' and judge its activations ------------------------------------------
    def start_episode(self, p: Percept) -> Decision:
        """An episode starts with pi alone on the stack of pi' (a greedy check of pi' when one
        is due); returns the first decision."""
        # pi' leaves out moves that bumped once the schema is executed; pi's first context is
        # plain Q-learning, as in the batch runner's kernel (``rules.bumped``).
        self._ep = ep = _EpisodeState(probe=self.begin_episode(),
                                      avoid=NO_AVOID if self.mode == ACQUIRE else 0)
        if (self.judging and self._repair is None
                and self.episode - self._last_check >= self.rc.check_every):
            ep.check = True  # pi' runs greedily: do exploration's successes hide a failure?
            self._last_check = self.episode
        ep.stack.append(_Frame(None, None, 0))
        self._plain.new_segment()
        if self.mode == REPAIR:
            ep.designated = self._repair.next_designated()
        self._record(p, p.y * self.width + p.x)
        return self._decide(p)

    def step(self, p: Percept) -> Decision | None:
        """Learn from the last transition (pi from the world's reward, a pi_g on its way to its
        percept from R'), judge the acting policy's budget, then decide; None once the episode
        has ended."""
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
            if self._learns(None):
                self._backup(self.root, self.pi, ep.s, ep.a, p.reward, cell, p.reached_goal)
        elif acting.phase == 0:
            restored = percept_restored(p, c)
            if self.learning:
                acting.path.append((p.x, p.y))  # (a repair's candidate run keeps it)
            if restored and self._restored_under_child(acting, p):
                # Restored while a child acted (its percept was in view, not this one): the
                # step earns no R' and is not backed up, and it measures nothing.
                self._restored(p, cell, by_child=True)
            else:
                # Back on its parent's path past the door, gone round it: R' as if restored. A
                # merged pi_g's percept restored anywhere but at its button's cell was another
                # door's (its feature read like its own in D): no R' (``_restored``).
                rejoined = not restored and self._rejoins(c, cell)
                own = rejoined or (restored and (c.restore_cell is None
                                                 or c.restore_cell == (p.x, p.y)))
                r = subgoal_reward(p, own, self.rc, cell in self._buttons(c))  # R' (step 5)
                if self._learns(c):
                    self._backup(c.policy, c.q, ep.s, ep.a, r, cell, own or p.reached_goal)
                    acting.transitions.append((ep.s, ep.a, r, cell))
                if rejoined:
                    self._rejoined(p)
                elif restored:
                    self._restored(p, cell, foreign=not own)
        else:
            if p.watched == c.reject_value:
                acting.phase, acting.route = 0, []  # its button was pressed again (P9)
            elif cell != acting.route[0]:
                self._returned()  # blocked on the way back: hand over here
            else:
                acting.route.pop(0)
                if not acting.route or self._policy(ep.stack[-2]).knows(cell):
                    self._returned()  # back where its parent knows its way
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

    def episode_ended(self, p: Percept) -> None:
        """The episode ended on pi's last step, made by the compiled executor (its backup and
        first visit, as ``step`` makes them; ``executor.plain_step``'s ``ends``) and taken
        back (``plain_run_done``): what ``step`` does at the end after that."""
        self._end_episode(p)

    def _backup(self, policy: Policy, q: np.ndarray, s: int, a: int, r: float, s2: int,
                terminal: bool, qc: QConfig | None = None) -> None:
        """A Q-learning backup of one of the schema's policies. While a policy is being
        learned (pi in the first context, pi_g during its repair) it learns freely; once it is
        part of the schema it learns freely only off its path: on it, a door it knows nothing of
        may be shut and must not lower what it knows, so it keeps only what raises its values
        (SPEC P10; elsewhere, say on the way back from a button, it learns as usual, P3)."""
        qc = self.qc if qc is None else qc
        backup_py(q, s, a, r, s2, terminal, qc.alpha, qc.gamma, policy.raise_only(s))

    def _budget(self, frame: _Frame) -> float:
        """Own steps the current segment of an activation may take: its policy's budget, or,
        after a child restored its percept, what the returns from that child cost (not after
        a child went round its door: those are returns from its button)."""
        if frame.after is None or frame.after_rejoin:
            return self._policy(frame).budget()
        return self._return_budget(frame.after)

    def _return_budget(self, c: Contingency) -> float:
        """Own steps a segment may take after ``c`` restored its percept: what the returns
        from ``c`` cost."""
        if not c.returns:
            return math.inf
        returns = c.returns  # whole numbers of steps (see ``Policy.budget``)
        return self.rc.budget_for(sum(returns) / len(returns))

    @property
    def judging(self) -> bool:
        """Activations are judged (step 3) while the schema is executed and learning is on (not
        in a check that holds a contingency back: its failures are the test's)."""
        return (self.mode == EXECUTE and self.learning
                and (self._ep is None or self._ep.held_back is None))

    def failure_budget(self) -> float:
        """pi's own steps after which an episode counts as a failure (SPEC P8)."""
        return self.root.budget()

    # -- step 3: a finished activation judged; a policy that fails repeatedly -------------------
    def _judge(self, frame: _Frame, success: bool, vote: bool = True) -> None:
        """Record a finished activation of a policy (success: it reached its goal). A pi_g
        that went round its door (``_rejoined``) succeeded without restoring its percept: it
        casts no ``vote`` on the feature that armed it."""
        if success:
            self._end_segment(frame, goal=True)
        if not self.judging:
            return
        if success:
            self._note_takeovers(frame)
        c = frame.contingency
        if c is not None and vote:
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
            self._passed(policy, trace)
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

    def _passed(self, policy: Policy, trace: EpisodeTrace) -> None:
        """``policy`` succeeded in ``trace``: where it knows its way (``Policy.passed``), also
        as the compiled executor reads it."""
        policy.passed(trace)
        self._plain.passed(policy, trace.own_cells)

    def _end_episode(self, p: Percept) -> None:
        self._close_episode(p)
        if self._pending is not None:
            policy, key = self._pending
            self._pending = None
            if self._repair is None:
                self._start_repair(policy, key)
        if self._repair is None and self.mode == EXECUTE and self.learning:
            self._look_earlier()

    def _close_episode(self, p: Percept) -> None:
        """The episode's end: during a repair it is one more episode of steps 6-8 (and may end
        them with step 9); in the first context it is bookkeeping for pi; later, step 3 judges
        every activation still running."""
        ep = self._ep
        if not self.learning:
            return
        if self._repair is not None:
            rs = self._repair
            for frame in ep.stack:  # an activation cut off by the episode's end
                if frame.candidate is not None:
                    frame.candidate.lengths.append(frame.own)
                    ep.measured = True
            rs.episode_done(ep.fired_repair, ep.armed_repair)  # steps 6-8: stay, widen, stop
            if rs.done():
                self._merge()  # step 9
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

    # -- steps 4-5: the percept g that predicts the failure, and the subgoal MDP ----------------
    def _start_repair(self, policy: Policy, key: int) -> None:
        """Steps 4-5 for a policy that failed repeatedly: its data set D (its successes and
        recent failures), the percept g and the candidate triggers, and a new pi_g for the
        subgoal MDP; steps 6-8 then run in the episodes that follow (``TriggerSearch``)."""
        record = RepairRecord(index=len(self.repairs), policy=key,
                              failure_episodes=list(policy.failure_episodes),
                              tree_episode=self.episode)
        # Percepts a contingency of this policy already watches are handled: a repeated failure
        # there is not theirs (a second contingency on them would never fire).
        handled = {(cell, bit) for c in self._handlers(key) for cell, bit in c.features.items()}
        successes = [*policy.snapshot, *policy.recent]
        left_out = handled | policy.futile
        d, g = self._find_percept(successes, policy.failures, left_out)
        greedy = [t for t in policy.failures if t.greedy]
        if g is None and greedy:
            # Exploration's successes may hide the cause (they recovered by chance): D of the
            # greedy runs alone, against the context the policy was learned in.
            d, g = self._find_percept([*policy.snapshot, *(t for t in policy.recent if t.greedy)],
                                      greedy, left_out)
        if (g is None and policy.given_up
                and len(policy.failures) >= self.rc.failure_memory):
            # A repair given up may have failed for a reason of its own (its first greedy runs
            # did not find a far button again, say): once nothing else explains a full memory
            # of failures since, its percepts get another chance. (A retry that finds nothing
            # leaves the learner as it was: its random numbers, and no events.)
            state, logged = self.rng.bit_generator.state, len(self.events)
            retried, g = self._find_percept(successes, policy.failures,
                                            handled | (policy.futile - policy.given_up))
            if g is None:
                self.rng.bit_generator.state = state
                del self.events[logged:]
            else:
                d = retried
                self._event('percepts_retried', policy=key, percepts=len(policy.given_up))
                policy.futile -= policy.given_up
                policy.given_up = set()
        if g is None:
            if key != PI and greedy and policy.path:
                # A compensatory policy failing greedily with no percept to blame has learned a
                # wrong way (values it may only raise on its path): it learns freely again.
                policy.path = frozenset()
                self._event('policy_relearns', policy=key)
            # Keep the failures: D grows until some percept separates it (step 3 goes on).
            self._event('no_percept_found', policy=key, failures=len(policy.failures))
            return
        self.repairs.append(record)
        reached = frozenset(cell for t in policy.failures for cell in t.first_step)
        policy.failures, policy.failure_episodes = [], []
        policy.outcomes.clear()
        policy.checks.clear()
        record.tree, record.candidates = g, candidate_triggers(d, g, self.width, self.rc)
        self._event('tree_learned', repair=record.index, policy=key, **asdict(record.tree),
                    candidates=len(record.candidates))
        # Step 5: the subgoal MDP has pi's states and actions and pays R' where g accepts again
        # (``subgoal_reward``); pi_g, a new Q table on them, watches every candidate's percept.
        # One bit per cell arms it; where two candidates share a cell (doors a stage closes
        # together read alike), g's own bit is the one kept.
        features = {g.y * self.width + g.x: g.bit}
        for c in record.candidates:
            features.setdefault(c.y * self.width + c.x, c.bit)
        pi_g = Contingency(index=len(self.contingencies), parent=key,
                           reject_value=g.reject_value, features=features, zone=frozenset(),
                           trigger=(g.x, g.y, g.bit),
                           policy=Policy(init_q(self.n_cells, self.qc, self.rng), self.rc))
        self._repair = TriggerSearch(record, pi_g, d.places(), self.width, self.rc,
                                     good_enough=policy.budget(), parent=key)
        self._repair.reached = reached
        record.schedule = self._repair.schedule
        self.mode = REPAIR

    def _find_percept(self, successes: list[EpisodeTrace], failures: list[EpisodeTrace],
                      handled: set[tuple[int, int]]) -> tuple[DataSet, TreeResult | None]:
        """Step 4 on D of these activations: D and g (None: no percept predicts the failures).
        A g that rejects the reading a merged contingency restores
        (``classifier.rejects_restored``) is left out and the tree learned again: a contingency
        on it would press that one's button back, and the two would take turns."""
        restored = [(cell, bit, c.reject_value) for c in self.contingencies if not c.retired
                    for cell, bit in c.features.items()]
        while True:
            d = DataSet.of(successes, failures, self.n_indicators, self.rc, exclude=handled)
            g = find_percept(d, self.width, self.rc, self.rng)
            if g is None or not rejects_restored(d, g, restored, self.width, self.rc):
                return d, g
            self._event('percept_refused', x=g.x, y=g.y, bit=g.bit, reject_value=g.reject_value)
            handled = handled | {(g.y * self.width + g.x, g.bit)}

    # -- steps 6-8 again: an earlier trigger for a merged contingency ---------------------------
    def _note_takeovers(self, frame: _Frame) -> None:
        """A successful activation of a policy, kept by each of its contingencies: cut where it
        first took over, or whole if it did not take over."""
        if not self.rc.refine_after:
            return
        whole = None
        for c in self.contingencies:
            if c.parent != frame.key or c.retired or c.lookups >= self.rc.refine_lookups:
                continue
            cut = frame.took_over.get(c.index)
            if cut is not None:
                c.fired.append(cut)
                c.new_firings += 1
            else:
                if whole is None:
                    whole = EpisodeTrace(frame.own, True, False, frame.first_step,
                                         frame.first_bits)
                c.unfired.append(whole)

    def _look_earlier(self) -> None:
        """Every ``refine_after`` takeovers of a contingency (``refine_lookups`` times at most),
        look for an earlier trigger (``_search_earlier``); one search at a time. A look needs
        its parent's activations with and without a takeover (a contingency learned while a
        stage keeps its door shut takes over in every one): until it has both, none is made,
        and none is counted."""
        if not self.rc.refine_after:
            return
        for c in self.contingencies:
            if (not c.retired and c.new_firings >= self.rc.refine_after
                    and c.lookups < self.rc.refine_lookups):
                c.new_firings = 0
                if len(c.fired) < 2 or len(c.unfired) < 2 or c.restore_cell is None:
                    continue
                c.lookups += 1
                if self._search_earlier(c):
                    return

    def _search_earlier(self, c: Contingency) -> bool:
        """The trigger search (steps 6-8) widened past what D showed. A contingency learned
        from failures that began late along its parent (a door the robot closed itself on
        its way, P12) knows only the percepts after that point, so it may take over long
        after the door could be seen shut. Its parent's activations since the merge tell
        more: the percepts that predict its takeover before it happens
        (``classifier.earlier_triggers``) are candidates, measured against the trigger it has
        (greedy runs, the same measure as step 8); pi_g goes on learning from them. True if a
        search started. (``c`` has a restore cell and activations with and without a takeover:
        ``_look_earlier`` asks before it counts a look.)"""
        w = self.width
        parent = self._policy_of(c.parent)
        known = set(c.features.items()) | parent.futile
        for k in self._handlers(c.parent):
            known |= set(k.features.items())
        for r in self.repairs:
            if r.policy == c.parent:
                known |= {(k.y * w + k.x, k.bit) for k in r.candidates}
        d = DataSet.of(list(c.unfired), list(c.fired), self.n_indicators, self.rc,
                       exclude=known)
        found, cells = [], set(c.features)
        for k in earlier_triggers(d, c.reject_value, c.zone, w, self.rc, known,
                                  c.restore_cell, parent.path, c.trigger):
            if k.y * w + k.x not in cells:  # one bit per cell arms it
                cells.add(k.y * w + k.x)
                found.append(k)
        if not found:
            return False
        last = self.rc.measure_last
        now = Candidate(*c.trigger, order=max(k.order for k in found) + 1.0, is_g=True,
                        restore_steps=[c.measured_steps] * last,
                        fire_steps=[c.fire_step] * last,
                        lengths=[c.measured_length] * last)
        record = RepairRecord(index=len(self.repairs), policy=c.parent, failure_episodes=[],
                              tree_episode=self.episode, refines=c.index)
        record.candidates = [*found, now]
        rs = TriggerSearch(record, c, d.places(), w, self.rc, good_enough=parent.budget(),
                           parent=c.parent)
        rs.saved_features = dict(c.features)
        for k in found:
            c.features[k.y * w + k.x] = k.bit  # they arm it while measured
        self._plain.features_changed()
        rs.zones = [z | c.zone for z in rs.zones[:-1]] + [c.zone]
        rs.restore_known(c.restore_cell)
        record.schedule = rs.schedule
        self.repairs.append(record)
        self._repair = rs
        self.mode = REPAIR
        self._event('trigger_search', repair=record.index, contingency=c.index,
                    candidates=len(found))
        return True

    def _end_search_earlier(self) -> None:
        """Step 9 for a search for an earlier trigger: the cheapest measured trigger (with the
        same slack as step 9) becomes the contingency's, with its zone; else it keeps its own.
        Of the new candidates' percepts only the chosen one's is kept among its features (they
        read like its trigger in D, which does not prove they show its door; the chosen one was
        measured restoring it)."""
        rs = self._repair
        record, c = rs.record, rs.contingency
        self._repair = None
        self.mode = EXECUTE
        best = choose_trigger(record.candidates, self.rc)
        # (its own percepts as before the search, less any the search found to show another door)
        c.features = {cell: bit for cell, bit in rs.saved_features.items()
                      if c.features.get(cell) == bit}
        moved = best is not None and best != len(record.candidates) - 1
        if moved:
            record.chosen = best
            record.merged_episode = self.episode + 1
            set_trigger(c, rs, best, self.rc)
        self._plain.features_changed()
        if not moved:
            self._event('trigger_kept', repair=record.index, contingency=c.index,
                        episodes=rs.episodes)
            return
        c.fired.clear()
        c.unfired.clear()
        self._event('trigger_moved', repair=record.index, contingency=c.index,
                    trigger=list(c.trigger), measured_steps=c.measured_steps,
                    zone_cells=len(c.zone))

    # -- step 9: choose the trigger, merge pi_g into the failing policy -------------------------
    def _merge(self) -> None:
        """Keep the trigger whose measured path is shortest and merge pi_g as a contingency of
        the policy that failed; without any restore, give the repair up. Back to step 3."""
        rs = self._repair
        record = rs.record
        if record.refines is not None:
            self._end_search_earlier()
            return
        self._repair = None
        self.mode = EXECUTE
        best = choose_trigger(record.candidates, self.rc)
        # A pi_g whose percept comes back at the button of a policy it would serve (its parent,
        # or theirs) presses that policy's own button: it cannot open another door for it, only
        # toggle the door that policy opens (both readings of one door became percepts).
        own_button = best is not None and record.restore_cell in self._served_buttons(
            record.policy)
        if best is None or own_button:
            record.abandoned = True
            # No candidate pi_g was learned from restored the percept (or only at such a
            # button): the failing policy's later trees leave those out (a door its pi_g could
            # not open from there). The candidates never tried stay: g may have been another
            # door's percept (read alike in D), and theirs may be the failure's own.
            tried = {(c.y * self.width + c.x, c.bit)
                     for c in (record.candidates[i] for i in set(record.schedule))}
            failing = self._policy_of(record.policy)
            failing.futile |= tried
            failing.given_up |= tried
            self._event('repair_abandoned', repair=record.index, policy=record.policy,
                        episodes=rs.episodes, **({'restored_at_served_button': list(
                            record.restore_cell)} if own_button else {}))
            return
        record.chosen = best
        record.merged_episode = self.episode + 1
        c = rs.contingency
        merge_contingency(c, rs, best, self.rc)
        c.rejoin = self._rejoin_cells(c, rs.reached)
        self._plain.features_changed()
        self.contingencies.append(c)
        self._event('contingency_added', repair=record.index, contingency=c.index,
                    parent=c.parent, trigger=list(c.trigger), measured_steps=c.measured_steps,
                    measured_length=c.measured_length, zone_cells=len(c.zone))

    def _rejoin_cells(self, c: Contingency, reached: frozenset[int]) -> frozenset[int]:
        """Where the new contingency's pi_g may hand back without its percept restored: the
        cells of its parent's path further along it (by the median step of their first visits
        in the parent's reference successes) than any cell of that path the failures it was
        learned from reached. The parent's way on from there does not pass the door (else the
        failures would have come there), so a pi_g that comes to one has gone round it. None of
        its features (they arm it) and not its button's cell."""
        parent = self._policy_of(c.parent)
        visits: dict[int, list[int]] = {}
        for trace in parent.snapshot:
            for cell in parent.path:
                step = trace.first_step.get(cell)
                if step is not None:
                    visits.setdefault(cell, []).append(step)
        order = {cell: float(np.median(steps)) for cell, steps in visits.items()}
        front = max((order[cell] for cell in reached if cell in order), default=None)
        if front is None:
            return frozenset()
        out = {cell for cell, o in order.items() if o > front and cell not in reached}
        out.difference_update(c.features)
        if c.restore_cell is not None:
            out.discard(c.restore_cell[1] * self.width + c.restore_cell[0])
        return frozenset(out)

    def _served_buttons(self, key: int) -> set[tuple[int, int]]:
        """The restore cells (buttons) of policy ``key`` and of every contingency above it."""
        out = set()
        while key != PI:
            c = self.contingencies[key]
            if c.restore_cell is not None:
                out.add(c.restore_cell)
            key = c.parent
        return out

    def _event(self, kind: str, **data: object) -> None:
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
        rs = self._repair
        if rs is not None and rs.saved_features is not None:
            # (a search for an earlier trigger under way: the contingency as it was before)
            twin.contingencies[rs.contingency.index].features = dict(rs.saved_features)
        twin._plain = PlainCache(self.n_cells)
        return twin

    def summary(self) -> dict:
        return {'mode': self.mode, 'contingencies': [
            {'index': c.index, 'parent': c.parent, 'trigger': list(c.trigger),
             'reject_value': c.reject_value, 'measured_steps': c.measured_steps,
             'measured_length': c.measured_length, 'zone_cells': len(c.zone),
             'features': len(c.features), 'activations': c.activations,
             'rejoin_cells': len(c.rejoin), 'rejoins': c.rejoins,
             'held_back': {'needed': c.needed, 'not_needed': c.not_needed},
             'retired': c.retired}
            for c in self.contingencies], 'repairs': [r.to_dict() for r in self.repairs]}
