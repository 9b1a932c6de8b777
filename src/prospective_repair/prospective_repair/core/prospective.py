"""Batch runs of prospective repair: the teacher, the world and the learner in one process.

The loop is the one the ROS nodes run across processes: the teacher picks each episode's doors,
the world steps, the learner sees percepts only. While the learner is still acquiring its
general policy pi (the first, all-open context), episodes run in the compiled kernel, which is
exact (tested against the Python step), and their traces are handed to the learner.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import numba
import numpy as np

from .config import LearningConfig
from .curriculum import Curriculum, Teacher
from .executor import DECLINED, ENDED, plain_step
from .gridmap import GridMap
from .kernel import KernelWorld, obs_table, run_episodes
from .repair import (ACQUIRE, Decision, EpisodeTrace, I_A, I_ENDED, I_N, I_WANTS, I_WATCH,
                     ProspectiveLearner, watch_code)
from .rules import indicator_bits, move_reward, world_move
from .results import write_json, write_npz
from .seeding import TrialStreams
from .world import GridWorld, draw_indicators, Percept


# run_plain's world state slots (W_BUMPED: its last move bumped)
W_CELL, W_MASK, W_LIVE, W_STEP, W_BUMPED = range(5)


@numba.njit(cache=True, nogil=True)
def run_plain(move: np.ndarray, door_of: np.ndarray, button_of: np.ndarray,
              ind_doors: np.ndarray, goal: int, step_cap: int, step_reward: float,
              goal_reward: float, ret: float, wst: np.ndarray, qs: object, paths: np.ndarray,
              tried: np.ndarray,
              features: np.ndarray, reject: np.ndarray, armed: np.ndarray, fires: np.ndarray,
              zones: np.ndarray, child_i: np.ndarray, child_f: np.ndarray, seen: np.ndarray,
              start: np.ndarray, ist: np.ndarray, fst: np.ndarray, cells: np.ndarray,
              prev: np.ndarray, rewards: np.ndarray, visits: np.ndarray, src: tuple,
              knows: np.ndarray, sav_i: np.ndarray, sav_f: np.ndarray, events: np.ndarray
              ) -> float:  # pragma: no cover - compiled
    """World steps and the learner's plain steps (``executor.plain_step``) until one is
    declined, the episode ends (``ist[I_ENDED]``) or the random block runs low; returns
    ``ret`` plus their rewards, added one by one. The world's state is ``wst`` (W_* slots);
    the learner sees only the percepts, and the indicator it keeps in view
    (``ist[I_WATCH]``)."""
    draws, pos = src
    while pos[0] + 2 <= draws.shape[0]:
        nxt, mask, bump = world_move(move, door_of, button_of, wst[W_CELL], wst[W_MASK],
                                     wst[W_LIVE], ist[I_A])
        step = wst[W_STEP] + 1
        at_goal = nxt == goal
        reward = move_reward(at_goal, step_reward, goal_reward)
        watch = ist[I_WATCH]
        watched = -1 if watch < 0 else (mask >> ind_doors[watch // 16, watch % 16]) & 1
        bits = indicator_bits(ind_doors, nxt, mask)
        action = plain_step(nxt, bits, reward, watched, step, at_goal or step >= step_cap,
                            at_goal, qs, paths, tried, features, reject, armed, fires, zones,
                            seen, start, ist, fst, cells, prev, rewards, visits, src, child_i,
                            child_f, knows, sav_i, sav_f, events)
        if action == DECLINED:
            break
        wst[W_CELL], wst[W_MASK], wst[W_STEP], wst[W_BUMPED] = nxt, mask, step, bump
        ret += reward
        if action == ENDED:
            break
    return ret


# A hand-over to the executor that makes fewer plain steps than this is short: its cost
# (the learner's state as arrays, and back) outweighs what it saves. After a short one the next
# steps are the Python step's, 1, 2, 4 and at most BACKOFF_MAX of them, before the executor is
# tried again; a long one ends the back-off. Which of the two makes a plain step does not
# change it (the executor declines whatever is not plain), so the results are the same.
SHORT_RUN = 2
BACKOFF_MAX = 8
# A policy that has just taken control may decline its first hand-over every time (a
# contingency that fires next to its button restores its percept at its first step). After one
# first hand-over of a policy that made no plain step, its next FIRST_SKIPS first steps are the
# Python step's; the one after that is handed over again, to see whether that still holds.
FIRST_SKIPS = 3


class Executor:
    """Runs a learner's plain steps compiled in one world (batch runs): ``run`` makes as many
    as it can, from the decision the learner last returned, and returns the decision to act on
    next and the rewards' sum; the step after that is the learner's Python step. Where the
    plain runs are short (contingencies firing and restoring at almost every step) it backs
    off (``SHORT_RUN``), and so for policies whose first hand-over is declined (``FIRST_SKIPS``).
    """

    def __init__(self, world: GridWorld) -> None:
        gmap = world.map
        self.world = world
        self.move = np.ascontiguousarray(gmap.move, dtype=np.int64).ravel()
        self.door_of = np.asarray(gmap.door_of, dtype=np.int64)
        self.button_of = np.asarray(gmap.button_of, dtype=np.int64)
        self.ind_doors = np.ascontiguousarray(world.indicator_doors, dtype=np.int64)
        self.goal, self.step_cap = gmap.goal, world.cfg.step_cap
        self.step_reward = float(world.cfg.step_reward)
        self.goal_reward = float(world.cfg.goal_reward)
        self.wst = np.zeros(5, dtype=np.int64)
        self.width = gmap.width
        self.skip = self.backoff = 0
        self.first_skips: dict[int, int] = {}  # policy key -> first steps left to the Python step

    def run(self, learner: ProspectiveLearner, decision: Decision, ret: float
            ) -> tuple[Decision, float, Percept | None]:
        """Plain steps from ``decision``: the decision to act on next, ``ret`` plus their
        rewards, and the last percept if the episode ended in them (else None)."""
        if self.skip:
            self.skip -= 1
            return decision, ret, None
        first = learner.just_took_control()
        if first is not None and self.first_skips.get(first, 0) > 0:
            self.first_skips[first] -= 1
            return decision, ret, None
        run = learner.plain_run()
        if run is None:
            return decision, ret, None
        h = self.world.hidden_state()
        wst = self.wst
        wst[W_CELL], wst[W_MASK], wst[W_LIVE], wst[W_STEP] = (h.cell, h.closed_mask,
                                                              h.buttons_live, h.step)
        w = decision.watch
        run.ist[I_WATCH] = watch_code(w, self.width)
        while True:
            run.draws.ready(2)
            ret = run_plain(self.move, self.door_of, self.button_of, self.ind_doors, self.goal,
                            self.step_cap, self.step_reward, self.goal_reward, ret, wst,
                            run.qs, run.paths,
                            run.tried, run.features, run.reject, run.armed, run.fires, run.zones,
                            run.child_i, run.child_f, run.seen, run.start, run.ist, run.fst,
                            run.cells, run.prev, run.rewards, run.visits, run.source,
                            run.knows, run.sav_i, run.sav_f, run.events)
            draws, pos = run.source
            if pos[0] + 2 > draws.shape[0]:
                continue  # the random block ran low
            j = int(run.ist[I_WANTS])
            if j < 0:
                break  # declined
            run.ist[I_WANTS] = -1  # a contingency may take over: if the learner lets it, on
            if not learner.plain_take_over(run, j):
                break
        slots = wst.tolist()
        h.cell, h.closed_mask, h.step = slots[W_CELL], slots[W_MASK], slots[W_STEP]
        ended = bool(run.ist[I_ENDED])
        watch = learner.plain_run_done(run)
        if watch is not None:
            w = watch  # contingencies took over or handed back: what is kept in view now
        if ended:
            p = self.world.moved(bool(slots[W_BUMPED]), w)
            learner.episode_ended(p)
            return decision, ret, p
        made, action = int(run.ist[I_N]), int(run.ist[I_A])
        if first is not None:
            if made == 0:
                self.first_skips[first] = FIRST_SKIPS
            else:
                self.first_skips.pop(first, None)
        if made < SHORT_RUN:
            self.backoff = min(2 * self.backoff or 1, BACKOFF_MAX)
            self.skip = self.backoff
        else:
            self.backoff = 0
        return Decision(action, w), ret, None


def run_episode(world: GridWorld, learner: ProspectiveLearner, mask: int, buttons_live: bool,
                executor: Executor | None = None) -> tuple[float, int, bool]:
    """One episode; returns (reward, steps, reached goal). With an ``executor`` the plain steps
    run compiled, and every other step through ``GridWorld.step`` and the learner's Python step.
    """
    p = world.reset(mask, buttons_live)
    d = learner.start_episode(p)
    ret = 0.0
    while d is not None:
        if executor is not None:
            d, ret, end = executor.run(learner, d, ret)
            if end is not None:
                return ret, end.step, end.reached_goal
        p = world.step(d.action, d.watch)
        ret += p.reward
        d = learner.step(p)
    return ret, p.step, p.reached_goal


class FastAcquire:
    """Episodes of the first context in the compiled kernel, on the learner's own pi and rng."""

    def __init__(self, gmap: GridMap, indicators: np.ndarray, cfg: LearningConfig) -> None:
        self.kw = KernelWorld.build(gmap, indicators, 'xy')
        self.ind_table = obs_table(gmap, indicators, 'indicators')[0]
        self.cfg = cfg

    def run(self, learner: ProspectiveLearner, mask: int, buttons_live: bool
            ) -> tuple[float, int, bool]:
        probe = learner.begin_episode()
        reward, steps, ok, first_step, first_bits = run_episodes(
            self.kw, learner.pi, learner.rng, np.array([mask]), buttons_live, self.cfg.world,
            self.cfg.q_learning, epsilon=0.0 if probe else None, learn=not probe,
            record=self.ind_table)
        seen = np.nonzero(first_step[0] >= 0)[0]
        trace = EpisodeTrace(int(steps[0]), bool(ok[0]), not bool(ok[0]),
                             dict(zip(seen.tolist(), first_step[0, seen].tolist())),
                             dict(zip(seen.tolist(), first_bits[0, seen].tolist())))
        learner.absorb(trace, probe=probe)
        return float(reward[0]), int(steps[0]), bool(ok[0])


def evaluate_learner(world: GridWorld, learner: ProspectiveLearner, cfg: LearningConfig,
                     rng: np.random.Generator, n_doors: int,
                     executor: Executor | None = None) -> dict[str, np.ndarray]:
    """Final performance of pi' from the start in every door configuration (SPEC section 5)."""
    masks = np.arange(1 << n_doors)
    out = {}
    ev = cfg.evaluation
    for name, eps, reps in (('greedy', 0.0, 1), ('epsilon', ev.epsilon, ev.episodes_per_config)):
        policy = learner.frozen(rng, eps)
        steps = np.empty((len(masks), reps), dtype=np.int32)
        ok = np.empty((len(masks), reps), dtype=bool)
        for i, m in enumerate(masks):
            for r in range(reps):
                _, steps[i, r], ok[i, r] = run_episode(world, policy, int(m), True, executor)
        rng = policy.rng  # the stream where the twin's draws left it (it draws in blocks)
        out[f'{name}_steps'] = steps[:, 0] if reps == 1 else steps
        out[f'{name}_success'] = ok[:, 0] if reps == 1 else ok
    return out


def run_prospective_trial(method: str, gmap: GridMap, cfg: LearningConfig, seed: int, trial: int,
                          episodes: int, progress: Callable[[int], None] | None = None,
                          curriculum: Curriculum | None = None, fast: bool = True,
                          evaluate: bool = True) -> dict:
    """One trial of the whole curriculum; returns curves, evaluation and the repair decisions."""
    if curriculum is None:
        raise ValueError('prospective needs a curriculum')
    streams = TrialStreams.make(seed, trial)
    indicators = draw_indicators(gmap, streams.layout, cfg.world.indicators_per_cell)
    world = GridWorld(gmap, indicators, cfg.world)
    learner = ProspectiveLearner(gmap.width, gmap.height, world.n_indicators, cfg, streams.agent)
    teacher = Teacher(curriculum, gmap.n_doors, streams.doors, budget=episodes)
    fast_path = FastAcquire(gmap, indicators, cfg) if fast else None
    executor = Executor(world) if fast else None
    reward = np.empty(episodes)
    steps = np.empty(episodes, dtype=np.int32)
    success = np.empty(episodes, dtype=bool)
    stage = np.empty(episodes, dtype=np.int16)
    masks = np.empty(episodes, dtype=np.int32)
    lives = np.empty(episodes, dtype=bool)
    learner.set_stage(0)
    seen_events = 0
    for e in range(episodes):
        mask, live = teacher.episode_config()
        stage[e], masks[e], lives[e] = teacher.stage_index, mask, live
        if fast_path is not None and learner.mode == ACQUIRE:
            reward[e], steps[e], success[e] = fast_path.run(learner, mask, live)
        else:
            reward[e], steps[e], success[e] = run_episode(world, learner, mask, live, executor)
        new_events = [ev['event'] for ev in learner.events[seen_events:]]
        seen_events = len(learner.events)
        if teacher.record(int(steps[e]), bool(success[e]), new_events):
            learner.set_stage(teacher.stage_index)
        if progress is not None and (e + 1) % 100 == 0:
            progress(100)
    if progress is not None and episodes % 100:
        progress(episodes % 100)
    result = {'reward': reward, 'steps': steps, 'success': success, 'stage': stage,
              'mask': masks, 'buttons_live': lives}
    if evaluate:
        result.update(evaluate_learner(world, learner, cfg, streams.evaluation, gmap.n_doors,
                                       executor))
    result['details'] = {
        'stage_starts': teacher.stage_starts,
        'curriculum_finished': teacher.finished,
        'learner': learner.summary(),
        'events': learner.events,
        'pi': learner.pi,
        'pi_stage1': learner.pi if learner.pi_frozen is None else learner.pi_frozen,
        'pi_g': [c.q for c in learner.contingencies],
        'indicators': indicators,
        'candidate_paths': [[[list(xy) for xy in c.last_path] for c in r.candidates]
                            for r in learner.repairs],
    }
    return result


class RunSpec(Protocol):
    """What ``summarize_details`` reads of an ``experiment.Experiment`` (not imported: the
    dependencies run experiment -> methods -> prospective)."""

    episodes: int
    extra: dict


class RunResult(Protocol):
    """What ``summarize_details`` and ``write_details`` read of an ``ExperimentResult``."""

    experiment: RunSpec
    trials: list[dict]


def summarize_details(exp: RunSpec, result: RunResult) -> dict:
    """The prospective entries of summary.json: stages, dips, contingencies, convergence."""
    stages = [s.name for s in exp.extra['curriculum'].stages]
    per_stage = []
    for t in result.trials:
        starts = t['details']['stage_starts']
        ends = [*starts[1:], exp.episodes]
        per_stage.append({stages[i]: ends[i] - starts[i] for i in range(len(starts))})
    mean_per_stage = {s: float(np.mean([p.get(s, 0) for p in per_stage])) for s in stages}
    reached = {s: int(sum(s in p for p in per_stage)) for s in stages}
    records = [t['details']['learner']['repairs'] for t in result.trials]
    # (a search for an earlier trigger of a merged contingency is a record too: counted apart)
    repairs = [[r for r in rs if r.get('refines') is None] for rs in records]
    contingencies = [t['details']['learner']['contingencies'] for t in result.trials]
    dips = find_dips(np.stack([t['reward'] for t in result.trials]),
                     [t['details']['stage_starts'] for t in result.trials], stages)
    learn_eps = [r['episodes_learn'] for rs in repairs for r in rs if r['episodes_learn']]
    return {
        'curriculum': exp.extra['curriculum'].source,
        'stages': stages,
        'episodes_per_stage_mean': mean_per_stage,
        'trials_reaching_stage': reached,
        'trials_finishing_curriculum': int(sum(t['details']['curriculum_finished']
                                               for t in result.trials)),
        'curriculum_episodes_mean': float(np.mean([t['details']['stage_starts'][-1]
                                                   for t in result.trials])),
        'dips': dips,
        'stage_starts_per_trial': [t['details']['stage_starts'] for t in result.trials],
        # in the final schema (a contingency found not needed is removed, and counted apart)
        'contingencies_per_trial_mean': float(np.mean([_live(c) for c in contingencies])),
        'contingencies_per_trial': [_live(c) for c in contingencies],
        'contingencies_removed_per_trial': [len(c) - _live(c) for c in contingencies],
        'nested_contingencies_per_trial': [sum(x['parent'] != -1 and not x['retired']
                                               for x in c) for c in contingencies],
        'repairs_per_trial_mean': float(np.mean([len(r) for r in repairs])),
        'triggers_moved_per_trial': [sum(r.get('refines') is not None and r['chosen'] is not None
                                         for r in rs) for rs in records],
        'repair_learning_episodes_mean': float(np.mean(learn_eps)) if learn_eps else None,
        'trial_0': {'contingencies': contingencies[0], 'repairs': records[0],
                    'stage_starts': result.trials[0]['details']['stage_starts']},
    }


def _live(contingencies: list[dict]) -> int:
    return sum(not c['retired'] for c in contingencies)


def find_dips(reward: np.ndarray, stage_starts: list[list[int]], stages: list[str],
              threshold: float = 1.0, before: int = 10, after: int = 3) -> list[dict]:
    """The dips of Figure 4, per trial: a stage whose first ``after`` episodes average more
    than ``threshold`` below the ``before`` episodes that preceded it. Returns, for each stage
    with a dip in at least half of the trials, the share of trials and the mean depth."""
    depths: dict[int, list[float]] = {}
    for t, starts in enumerate(stage_starts):
        for i, start in enumerate(starts[1:], start=1):
            if start < before or start + after > reward.shape[1]:
                continue
            drop = reward[t, start - before:start].mean() - reward[t, start:start + after].mean()
            if drop > threshold:
                depths.setdefault(i, []).append(float(drop))
    n = len(stage_starts)
    return [{'stage': stages[i], 'trials_with_dip': len(d) / n, 'mean_depth': float(np.mean(d)),
             'median_episode': int(np.median([s[i] for s in stage_starts if len(s) > i]))}
            for i, d in sorted(depths.items()) if len(d) >= n / 2]


def write_details(result: RunResult, out: Path) -> None:
    """Beside curves.npz: ``repairs.json`` (every trial's decisions and events) and
    ``schema_trial0.npz`` (trial 0's pi, each pi_g and its indicator layout) for the figures."""
    trials = []
    for i, t in enumerate(result.trials):
        d = t['details']
        trials.append({'trial': i, 'stage_starts': d['stage_starts'],
                       'curriculum_finished': d['curriculum_finished'], **d['learner'],
                       'events': d['events']})
    d0 = result.trials[0]['details']
    doc = {'stages': [s.name for s in result.experiment.extra['curriculum'].stages],
           'trial_0_candidate_paths': d0['candidate_paths'], 'trials': trials}
    write_json(out / 'repairs.json', doc)
    arrays = {'pi': d0['pi'], 'pi_stage1': d0['pi_stage1'], 'indicators': d0['indicators']}
    for k, q in enumerate(d0['pi_g']):
        arrays[f'pi_g_{k}'] = q
    write_npz(out / 'schema_trial0.npz', arrays)
