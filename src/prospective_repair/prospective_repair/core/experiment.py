"""Batch experiments: many trials of one method on all cores, raw results to files.

``run_experiment`` computes; ``write_results`` writes ``curves.npz`` (byte-identical for the same
seed) and ``summary.json`` through ``results``; ``plots.learning_curve`` draws from the saved file.
What differs between methods (the trial, extra summary entries and files) is the method's record
in ``methods``, which this module follows without asking which method it runs.
"""

from __future__ import annotations

from collections.abc import Callable
import ctypes
import multiprocessing as mp
from multiprocessing.queues import SimpleQueue
import os
import signal
import sys
import time
from concurrent.futures import ProcessPoolExecutor, wait, FIRST_COMPLETED
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import measures
from .config import LearningConfig
from .flat import run_flat_trial
from .gridmap import GridMap
from .methods import get_method
from .oracle import exploring_optimal_steps, optimal_steps
from .results import write_json, write_npz

# Per episode: outcome, and the door configuration and button liveness it started with.
CURVE_KEYS = ('reward', 'steps', 'success', 'mask', 'buttons_live')
# Episodes per trial of a method without a curriculum, unless told otherwise (SPEC section 4).
DEFAULT_EPISODES = 30000
PR_SET_PDEATHSIG = 1  # prctl(2): the signal a process gets when its parent ends


def episode_budget(method: str, episodes: int | None, curriculum: object | None) -> int:
    """The episodes of a trial: ``episodes`` if given, else the curriculum's budget for a method
    that follows one, else ``DEFAULT_EPISODES``."""
    if episodes is not None:
        return episodes
    if get_method(method).curriculum and curriculum is not None:
        return curriculum.total_episode_cap()
    return DEFAULT_EPISODES


@dataclass
class Experiment:
    """What to run."""

    method: str
    gmap: GridMap
    cfg: LearningConfig
    trials: int
    episodes: int
    seed: int
    map_path: str
    extra: dict = field(default_factory=dict)  # method-specific inputs (the curriculum)


@dataclass
class ExperimentResult:
    experiment: Experiment
    trials: list[dict]
    wall_s: float


_progress_queue = None


def _init_worker(queue: SimpleQueue, parent: int) -> None:
    global _progress_queue
    _progress_queue = queue
    # Not the parent's handlers (fork copies them): a Ctrl-C in a terminal reaches the whole
    # process group, and the parent, not each worker, decides what stops (``_end_workers``);
    # a SIGTERM ends a worker.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _end_with_parent(parent)


def _end_with_parent(parent: int) -> None:
    """Ask the kernel to send this worker SIGTERM when its parent ends (Linux's
    ``PR_SET_PDEATHSIG``), however it ends: a trial no one will collect is not run on. Where
    that call does not exist, the parent still ends its workers when it is stopped
    (``run_experiment``), but not when it is SIGKILLed."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # it ended before the call: no signal will come
        os._exit(1)


def run_one_trial(exp: Experiment, trial: int,
                  progress: Callable[[int], None] | None = None) -> dict:
    """Trial ``trial`` of ``exp``: the same arrays whoever runs it and whatever else runs (its
    random streams depend only on the seed and the trial index)."""
    return get_method(exp.method).run_trial(exp.method, exp.gmap, exp.cfg, exp.seed, trial,
                                            exp.episodes, progress=progress, **exp.extra)


def _run_trial(args: tuple[Experiment, int]) -> tuple[int, dict]:
    exp, trial = args
    queue = _progress_queue
    progress = (lambda n: queue.put(n)) if queue is not None else None
    return trial, run_one_trial(exp, trial, progress)


class Progress:
    """A one-line progress bar on stderr: trials done and episodes done."""

    def __init__(self, trials: int, episodes: int, label: str, enabled: bool = True) -> None:
        self.trials, self.total = trials, trials * episodes
        self.label, self.enabled = label, enabled
        self.done_trials = self.done_episodes = 0
        self.t0 = time.perf_counter()
        self._last = 0.0
        self._tty = sys.stderr.isatty()
        self._last_tenth = -1

    def add(self, episodes: int = 0, trials: int = 0) -> None:
        self.done_episodes += episodes
        self.done_trials += trials
        now = time.perf_counter()
        frac = self.done_episodes / self.total if self.total else 1.0
        if not self.enabled:
            return
        if self._tty:  # redraw in place at most five times a second
            if now - self._last < 0.2 and self.done_trials < self.trials:
                return
            end = '\r'
        else:  # a log file: one line per tenth
            if int(10 * frac) == self._last_tenth and self.done_trials < self.trials:
                return
            self._last_tenth = int(10 * frac)
            end = '\n'
        self._last = now
        bar = '#' * int(30 * frac)
        line = (f'{self.label} [{bar:<30}] trials {self.done_trials}/{self.trials}'
                f'  episodes {self.done_episodes}/{self.total}  {now - self.t0:6.1f}s')
        sys.stderr.write(f'\r{line}' if end == '\r' else f'{line}\n')
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self._tty:
            sys.stderr.write('\n')


def run_experiment(exp: Experiment, workers: int | None = None,
                   show_progress: bool = True) -> ExperimentResult:
    """Run all trials, in parallel on ``workers`` processes (all cores by default)."""
    get_method(exp.method)  # an unknown method is refused before any worker starts
    workers = max(1, min(workers or os.cpu_count() or 1, exp.trials))
    jobs = [(exp, t) for t in range(exp.trials)]
    bar = Progress(exp.trials, exp.episodes, exp.method, show_progress)
    t0 = time.perf_counter()
    results: dict[int, dict] = {}
    if workers == 1:
        global _progress_queue
        _progress_queue = None
        for job in jobs:
            trial, res = _run_trial_inline(job, bar)
            results[trial] = res
            bar.add(trials=1)
    else:
        _warm_up(exp)
        ctx = mp.get_context('fork')
        queue = ctx.SimpleQueue()
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                 initargs=(queue, os.getpid())) as pool:
            try:
                pending = {pool.submit(_run_trial, job) for job in jobs}
                while pending:
                    finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                    while not queue.empty():
                        bar.add(episodes=queue.get())
                    for fut in finished:
                        trial, res = fut.result()
                        results[trial] = res
                        bar.add(trials=1)
                while not queue.empty():
                    bar.add(episodes=queue.get())
            except BaseException:  # Ctrl-C, SIGTERM, a trial that raised: end the others now
                _end_workers(pool)
                raise
    bar.close()
    return ExperimentResult(exp, [results[t] for t in range(exp.trials)],
                            time.perf_counter() - t0)


def _end_workers(pool: ProcessPoolExecutor) -> None:
    """Stop the pool's workers at once (leaving the ``with`` block would wait for the trials
    they run). ``concurrent.futures`` has no public call for this before Python 3.14
    (``terminate_workers``); its ``_processes`` has held the worker processes since 3.2."""
    for proc in list((getattr(pool, '_processes', None) or {}).values()):
        proc.terminate()  # first: a second Ctrl-C here must not leave them running
    pool.shutdown(wait=False, cancel_futures=True)


def _run_trial_inline(job: tuple[Experiment, int], bar: Progress) -> tuple[int, dict]:
    exp, trial = job
    return trial, run_one_trial(exp, trial, lambda n: bar.add(episodes=n))


def _warm_up(exp: Experiment) -> None:
    """Compile the kernel in the parent so forked workers do not each compile it."""
    run_flat_trial('flat-paper', exp.gmap, exp.cfg, 0, 0, 1)


def curves(result: ExperimentResult) -> dict[str, np.ndarray]:
    """Per trial and episode arrays, shape (trials, episodes); ``stage`` for curricula."""
    keys = [*CURVE_KEYS, *(['stage'] if 'stage' in result.trials[0] else [])]
    return {k: np.stack([t[k] for t in result.trials]) for k in keys}


def summarize(result: ExperimentResult) -> dict:
    exp = result.experiment
    c = curves(result)
    mean_reward = c['reward'].mean(axis=0)
    optimum = optimal_steps(exp.gmap)
    # Configurations without a solution (a button only behind its own door) are left out of
    # the final evaluation and counted apart; the generator never writes such a map.
    solvable = optimum >= 0
    greedy_steps = np.stack([t['greedy_steps'] for t in result.trials])[:, solvable]
    greedy_ok = np.stack([t['greedy_success'] for t in result.trials])[:, solvable]
    eps_steps = np.stack([t['epsilon_steps'] for t in result.trials])[:, solvable]
    eps_ok = np.stack([t['epsilon_success'] for t in result.trials])[:, solvable]
    optimum = optimum[solvable]
    eps = exp.cfg.q_learning.epsilon
    cap = float(exp.cfg.world.step_cap)
    reference = np.where(c['buttons_live'],
                         exploring_optimal_steps(exp.gmap, eps, True, trapped=cap)[c['mask']],
                         exploring_optimal_steps(exp.gmap, eps, False, trapped=cap)[c['mask']])
    eff = measures.efficiency(c['steps'], c['success'], reference)
    agent_steps = int(c['steps'].sum()) + sum(int(t.get('extra_steps', 0)) for t in result.trials)
    summary = {
        'method': exp.method,
        'map': exp.map_path,
        'trials': exp.trials,
        'episodes': exp.episodes,
        'seed': exp.seed,
        'episode_cap': exp.cfg.world.step_cap,
        'convergence': measures.convergence_summary(eff, c['steps']),
        'episodes_to_convergence': measures.episodes_to_convergence(mean_reward),
        'final_mean_reward': measures.final_value(mean_reward),
        'final_success_rate': measures.final_value(c['success'].mean(axis=0)),
        'final_evaluation': {
            'door_configurations': int(len(optimum)),
            'unsolvable_configurations': int((~solvable).sum()),
            'mean_optimal_steps': float(optimum.mean()),
            'greedy': measures.performance(
                greedy_steps, greedy_ok, np.broadcast_to(optimum, greedy_steps.shape)).to_dict(),
            'greedy_per_trial': [measures.performance(s, ok, optimum).to_dict()
                                 for s, ok in zip(greedy_steps, greedy_ok)],
            'epsilon': {'epsilon': exp.cfg.evaluation.epsilon, **measures.performance(
                eps_steps, eps_ok, np.broadcast_to(optimum[:, None], eps_steps.shape)).to_dict()},
        },
        'agent_steps': agent_steps,
        'wall_s': round(result.wall_s, 3),
        'steps_per_s': round(agent_steps / result.wall_s, 1) if result.wall_s > 0 else None,
        'config': asdict(exp.cfg),
    }
    method = get_method(exp.method)
    if method.summarize_extra is not None:
        summary.update(method.summarize_extra(exp, result))
    return summary


def write_results(result: ExperimentResult, out: Path) -> dict:
    """``curves.npz``, the method's own files, then ``summary.json`` (last: a folder with a
    summary is a finished run)."""
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(result)
    write_npz(out / 'curves.npz', curves(result))
    method = get_method(result.experiment.method)
    if method.write_extra is not None:
        method.write_extra(result, out)
    write_json(out / 'summary.json', summary)
    return summary

