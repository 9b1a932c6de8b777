"""``python -m prospective_repair.cli.bench``: how fast the core's Q-learning kernel runs.

All in one run, on one pinned core: agent steps per second of the compiled kernel
(``kernel.run_episodes``), of a plain C loop doing the same work (``bench/qloop.c``, compiled
here with ``gcc -O2``), and of a textbook Python learner (``core.textbook``), on two workloads:

- ``open_grid``: a 30 x 30 grid with walls on the border only, S and G in opposite corners, the
  ``xy`` state (900 states);
- ``paper_flat_full``: the paper map with the ``flat-full`` state (x, y, 6 door bits: 57,600
  states), random door configurations, buttons live.

Each kernel and C measurement repeats a whole trial (fresh Q, then ``--episodes`` episodes) until
``--min-seconds`` have passed; JIT compilation is done before the clock starts. The textbook
learner runs the same trial's first episodes for ``--min-seconds``, and its ratio is taken
against the kernel on those same episodes (the early, exploring part of a trial). Then, on all
cores, the wall time of ``prospective-experiment --method flat-full --trials 100 --episodes
30000`` (``--quick``: 10 trials, extrapolated to 100 and labeled so).

Prints one JSON object on stdout; progress goes to stderr.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import json
import os
from pathlib import Path
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import numba
import numpy as np

from . import quiet_on_closed_stdout, raise_terminated, stopped_status
from ..core import textbook
from ..core.config import LearningConfig, load_learning_config
from ..core.gridmap import GridMap, load_map, parse_map
from ..core.kernel import KernelWorld, run_episodes
from ..core.paths import default_learning_config, default_map
from ..core.qlearning import init_q
from ..core.seeding import random_door_masks, TrialStreams
from ..core.world import draw_indicators

TARGETS = {'kernel_over_c_min': 0.5, 'kernel_over_textbook_min': 100.0,
           'experiment_wall_s_max': 120.0}
FULL_TRIALS, QUICK_TRIALS, FULL_EPISODES = 100, 10, 30000


def log(msg: str) -> None:
    sys.stderr.write(f'bench: {msg}\n')
    sys.stderr.flush()


def sig(x: float | None, digits: int = 4) -> float | None:
    return None if x is None else float(f'{x:.{digits}g}')


def ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b <= 0 else sig(a / b)


def open_grid_map(size: int = 30) -> GridMap:
    """Walls on the border only, S top-left and G bottom-right (shortest path 2 * (size - 3))."""
    rows = ['#' * size] + ['#' + '.' * (size - 2) + '#' for _ in range(size - 2)] + ['#' * size]
    rows[1] = '#S' + rows[1][2:]
    rows[-2] = rows[-2][:-2] + 'G#'
    return parse_map('\n'.join(rows), name=f'open_{size}x{size}')


@dataclass
class Workload:
    """One learning trial to time: a map, a state encoding and its episodes' start masks."""

    name: str
    description: str
    gmap: GridMap
    encoding: str
    buttons_live: bool
    masks: np.ndarray
    indicators: np.ndarray

    @property
    def n_states(self) -> int:
        return self.gmap.n_cells * (1 << self.gmap.n_doors if self.encoding == 'doors' else 1)


def make_workloads(paper: GridMap, cfg: LearningConfig, episodes: int, seed: int
                   ) -> list[Workload]:
    streams = TrialStreams.make(seed, 0)
    grid = open_grid_map()
    k = cfg.world.indicators_per_cell
    return [
        Workload('open_grid', '30x30, walls on the border only, S and G in opposite corners, '
                 "'xy' state", grid, 'xy', False, np.zeros(episodes, dtype=np.int64),
                 draw_indicators(grid, streams.layout, k)),
        Workload('paper_flat_full', "paper map, flat-full ('doors') state, random door "
                 'configurations, buttons live', paper, 'doors', True,
                 random_door_masks(streams.doors, episodes, paper.n_doors),
                 draw_indicators(paper, streams.layout, k)),
    ]


def measure_kernel(wl: Workload, cfg: LearningConfig, min_seconds: float, seed: int,
                   episodes: int | None = None) -> dict:
    """Whole trials (fresh Q, then the workload's episodes, or its first ``episodes``) until
    ``min_seconds`` have passed."""
    masks = wl.masks if episodes is None else wl.masks[:episodes]
    kw = KernelWorld.build(wl.gmap, wl.indicators, wl.encoding)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    run_episodes(kw, init_q(kw.n_states, cfg.q_learning, rng), rng, wl.masks[:2],
                 wl.buttons_live, cfg.world, cfg.q_learning)  # JIT compile or cache load
    warmup = time.perf_counter() - t0
    steps = reps = 0
    seconds = 0.0
    while reps == 0 or seconds < min_seconds:
        q = init_q(kw.n_states, cfg.q_learning, rng)
        t0 = time.perf_counter()
        _, st, _ = run_episodes(kw, q, rng, masks, wl.buttons_live, cfg.world, cfg.q_learning)
        seconds += time.perf_counter() - t0
        steps += int(st.sum())
        reps += 1
    return {'steps_per_s': sig(steps / seconds), 'steps': steps, 'seconds': round(seconds, 3),
            'reps': reps, 'episodes_per_rep': len(masks), 'jit_warmup_s': round(warmup, 3)}


def measure_textbook(wl: Workload, cfg: LearningConfig, min_seconds: float, seed: int) -> dict:
    """The textbook learner on the same trial, from its first episode, for ``min_seconds``."""
    res = textbook.train(wl.gmap, cfg.world, cfg.q_learning, wl.encoding, wl.buttons_live,
                         wl.masks, seed, min_seconds=min_seconds)
    return {'steps_per_s': sig(res['steps'] / res['seconds']), 'steps': res['steps'],
            'seconds': round(res['seconds'], 3), 'episodes': res['episodes']}


def find_qloop_source() -> Path | None:
    """``bench/qloop.c`` of the checkout this module runs from."""
    for parent in Path(__file__).resolve().parents:
        candidate = parent / 'bench' / 'qloop.c'
        if candidate.is_file():
            return candidate
    return None


def compile_qloop(src: Path, workdir: Path, pcg64: bool = False) -> tuple[Path | None, str]:
    """``gcc -O2`` into ``workdir``; returns (binary or None, the command or why not)."""
    gcc = shutil.which('gcc')
    if gcc is None:
        return None, 'gcc not found'
    exe = workdir / ('qloop_pcg64' if pcg64 else 'qloop')
    cmd = [gcc, '-O2', *(['-DQLOOP_PCG64'] if pcg64 else []), '-o', str(exe), str(src)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        return None, f'gcc failed: {proc.stderr.strip().splitlines()[-1:]}'
    return exe, ' '.join(['gcc', *cmd[1:-3], '-o', exe.name, src.name])


def write_tables(path: Path, wl: Workload, cfg: LearningConfig) -> None:
    """The kernel's arrays for one workload, in the layout ``qloop.c`` reads."""
    kw = KernelWorld.build(wl.gmap, wl.indicators, wl.encoding)
    w, qc = cfg.world, cfg.q_learning
    header = np.array([kw.table.shape[0], kw.table.shape[1], kw.stride, kw.start, kw.goal,
                       w.step_cap, len(wl.masks), int(wl.buttons_live)], dtype='<i8')
    params = np.array([qc.alpha, qc.gamma, qc.epsilon, w.step_reward, w.goal_reward,
                       qc.q_init_scale], dtype='<f8')
    with path.open('wb') as fh:
        for arr in (header, params, kw.move.astype('<i4'), kw.door_of.astype('<i8'),
                    kw.button_of.astype('<i8'), kw.table.astype('<i4'),
                    wl.masks.astype('<i8')):
            fh.write(np.ascontiguousarray(arr).tobytes())


def measure_c(exe: Path, wl: Workload, cfg: LearningConfig, min_seconds: float, seed: int,
              workdir: Path) -> dict:
    tables = workdir / f'{wl.name}.bin'
    write_tables(tables, wl, cfg)
    proc = subprocess.run([str(exe), str(tables), str(min_seconds), str(seed + 1)],
                          capture_output=True, text=True, check=True)
    out = json.loads(proc.stdout)
    return {'steps_per_s': sig(out['steps'] / out['seconds']), 'steps': out['steps'],
            'seconds': round(out['seconds'], 3), 'reps': out['reps'],
            'episodes_per_rep': len(wl.masks), 'rng': out['rng']}


def experiment_command() -> list[str]:
    script = Path(sys.executable).with_name('prospective-experiment')
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    return [sys.executable, '-m', 'prospective_repair.cli.experiment']


def measure_experiment(trials: int, episodes: int, full_trials: int = FULL_TRIALS,
                       progress: bool = True) -> dict:
    """Wall time of a flat-full batch experiment on all cores, run as a user runs it."""
    with tempfile.TemporaryDirectory(prefix='prospective-bench-') as tmp:
        out = Path(tmp) / 'out'
        cmd = [*experiment_command(), '--method', 'flat-full', '--trials', str(trials),
               '--episodes', str(episodes), '--seed', '0', '--out', str(out)]
        if not progress:
            cmd.append('--quiet')
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=None if progress else
                              subprocess.PIPE, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f'experiment failed ({proc.returncode}): {proc.stderr}')
        summary = json.loads((out / 'summary.json').read_text(encoding='utf-8'))
    res = {
        'command': (f'prospective-experiment --method flat-full --trials {trials} '
                    f'--episodes {episodes} --seed 0 --out TMPDIR'),
        'trials': trials,
        'episodes': episodes,
        'cores': len(os.sched_getaffinity(0)),
        'wall_s': round(wall, 2),
        'compute_wall_s': summary['wall_s'],
        'agent_steps': summary['agent_steps'],
        'steps_per_s': summary['steps_per_s'],
        'episodes_to_convergence': summary['episodes_to_convergence'],
        'final_mean_reward': summary['final_mean_reward'],
    }
    if trials != full_trials:
        res['extrapolated'] = True
        res[f'wall_s_{full_trials}_trials_extrapolated'] = round(wall * full_trials / trials, 1)
        res['note'] = (f'ran {trials} of {full_trials} trials (--quick) and scaled the wall '
                       f'time, start-up included, by {full_trials}/{trials}: an estimate, '
                       'not a measurement')
    else:
        res['extrapolated'] = False
    return res


def pick_core(requested: int | None) -> int:
    allowed = sorted(os.sched_getaffinity(0))
    if requested is None:
        return allowed[-1]
    if requested not in allowed:
        raise ValueError(f'--cpu {requested} is not one of the allowed cores {allowed}')
    return requested


def single_core_measurements(workloads: list[Workload], cfg: LearningConfig, min_seconds: float,
                             seed: int, core: int, with_c: bool = True) -> dict:
    """Kernel, C and textbook on each workload, this process and its children pinned to
    ``core``."""
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {core})
    try:
        results: dict = {}
        with tempfile.TemporaryDirectory(prefix='prospective-bench-c-') as tmp:
            workdir = Path(tmp)
            src = find_qloop_source()
            exes: dict[str, Path | None] = {'c': None, 'c_pcg64': None}
            c_info = {'source': None if src is None else 'bench/qloop.c'}
            if not with_c:
                c_info['unavailable'] = 'skipped'
            elif src is None:
                c_info['unavailable'] = 'bench/qloop.c not found'
            else:
                for key, pcg in (('c', False), ('c_pcg64', True)):
                    exes[key], how = compile_qloop(src, workdir, pcg64=pcg)
                    c_info[f'{key}_build' if exes[key] else 'unavailable'] = how
            results['c_loop'] = c_info
            for wl in workloads:
                log(f'{wl.name}: kernel ({min_seconds:g} s or more)')
                r: dict = {'description': wl.description, 'states': wl.n_states}
                r['kernel'] = measure_kernel(wl, cfg, min_seconds, seed)
                for key in ('c', 'c_pcg64'):
                    if exes[key] is not None:
                        log(f'{wl.name}: {key} loop')
                        r[key] = measure_c(exes[key], wl, cfg, min_seconds, seed, workdir)
                    else:
                        r[key] = None
                log(f'{wl.name}: textbook Python')
                r['textbook'] = tb = measure_textbook(wl, cfg, min_seconds, seed)
                # The textbook learner only gets through a trial's first episodes, which run
                # at another speed than a whole trial: its ratio compares the same episodes.
                log(f'{wl.name}: kernel on the textbook learner\'s {tb["episodes"]} episodes')
                r['kernel_same_episodes_as_textbook'] = same = measure_kernel(
                    wl, cfg, min_seconds, seed, episodes=tb['episodes'])
                k = r['kernel']['steps_per_s']
                r['kernel_steps_per_s'] = k
                r['c_steps_per_s'] = r['c'] and r['c']['steps_per_s']
                r['c_pcg64_steps_per_s'] = r['c_pcg64'] and r['c_pcg64']['steps_per_s']
                r['textbook_steps_per_s'] = r['textbook']['steps_per_s']
                r['kernel_over_c'] = ratio(k, r['c_steps_per_s'])
                r['kernel_over_c_pcg64'] = ratio(k, r['c_pcg64_steps_per_s'])
                r['kernel_over_textbook'] = ratio(same['steps_per_s'], tb['steps_per_s'])
                results[wl.name] = r
        return results
    finally:
        os.sched_setaffinity(0, before)


def run_bench(min_seconds: float = 2.0, episodes: int = 30000, quick: bool = False,
              seed: int = 0, cpu: int | None = None, experiment: bool = True,
              experiment_trials: int | None = None, experiment_episodes: int = FULL_EPISODES,
              with_c: bool = True, progress: bool = True) -> dict:
    """Every measurement; returns the report that ``main`` prints."""
    cfg = load_learning_config(default_learning_config())
    paper = load_map(default_map())
    core = pick_core(cpu)
    workloads = make_workloads(paper, cfg, episodes, seed)
    report: dict = {
        'machine': {'cpu': _cpu_model(), 'cores': len(os.sched_getaffinity(0)),
                    'python': platform.python_version(), 'numpy': np.__version__,
                    'numba': numba.__version__,
                    'load_average_1min_at_start': round(os.getloadavg()[0], 2)},
        'single_core': {'pinned_core': core, 'min_seconds': min_seconds,
                        'episodes_per_trial': episodes, 'step_cap': cfg.world.step_cap},
    }
    single = single_core_measurements(workloads, cfg, min_seconds, seed, core, with_c)
    report['c_loop'] = single.pop('c_loop')
    report.update(single)
    if experiment:
        trials = experiment_trials or (QUICK_TRIALS if quick else FULL_TRIALS)
        log(f'experiment: flat-full, {trials} trials x {experiment_episodes} episodes, '
            'all cores')
        report['experiment'] = measure_experiment(trials, experiment_episodes,
                                                  progress=progress)
    else:
        report['experiment'] = None
    report['targets'] = TARGETS
    report['meets_targets'] = _verdict(report)
    return report


def _verdict(report: dict) -> dict:
    out = {}
    for name in ('open_grid', 'paper_flat_full'):
        r = report[name]
        c, t = r['kernel_over_c'], r['kernel_over_textbook']
        out[f'{name}_kernel_over_c'] = None if c is None else c >= TARGETS['kernel_over_c_min']
        out[f'{name}_kernel_over_textbook'] = t >= TARGETS['kernel_over_textbook_min']
    ex = report.get('experiment')
    if ex:
        wall = ex.get(f'wall_s_{FULL_TRIALS}_trials_extrapolated', ex['wall_s'])
        # Only the target's own run (or its --quick extrapolation) says anything about it.
        relevant = ex['episodes'] == FULL_EPISODES and ex['trials'] in (FULL_TRIALS, QUICK_TRIALS)
        out['experiment_wall_s'] = wall < TARGETS['experiment_wall_s_max'] if relevant else None
    return out


def _cpu_model() -> str:
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or 'unknown'


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='prospective-bench', description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true',
                   help=f'experiment with {QUICK_TRIALS} trials, extrapolated to {FULL_TRIALS}')
    p.add_argument('--min-seconds', type=float, default=2.0,
                   help='least time of each single-core measurement (default 2)')
    p.add_argument('--episodes', type=int, default=30000,
                   help='episodes of one timed trial (default 30000)')
    p.add_argument('--cpu', type=int, default=None,
                   help='core for the single-core measurements (default: the last allowed)')
    p.add_argument('--no-experiment', action='store_true', help='skip the batch experiment')
    p.add_argument('--seed', type=int, default=0)
    return p


@quiet_on_closed_stdout
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.min_seconds <= 0 or args.episodes < 1:
        print('prospective-bench: error: --min-seconds and --episodes must be positive',
              file=sys.stderr)
        return 2
    # A kill stops it as Ctrl-C does: subprocess.run then ends the program it measures.
    signal.signal(signal.SIGTERM, raise_terminated)
    try:
        report = run_bench(min_seconds=args.min_seconds, episodes=args.episodes,
                           quick=args.quick, seed=args.seed, cpu=args.cpu,
                           experiment=not args.no_experiment)
    except (ValueError, RuntimeError, OSError, subprocess.CalledProcessError) as exc:
        print(f'prospective-bench: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        print('prospective-bench: stopped; nothing measured', file=sys.stderr)
        return stopped_status(exc)
    print(json.dumps(report, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
