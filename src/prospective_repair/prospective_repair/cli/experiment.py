"""``prospective-experiment``: run many trials of one method and write curves, summary and plot.

Every input (map, learning config, curriculum) is loaded and validated before anything is written,
and each output file is written atomically, so a bad input or a crash leaves no half file in --out.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from . import (ignore_stops, quiet_on_closed_stdout, raise_terminated, stopped_status,
               Terminated)
from ..core import paths
from ..core.config import ConfigError, load_learning_config
from ..core.curriculum import load_curriculum
from ..core.experiment import (DEFAULT_EPISODES, episode_budget, Experiment, run_experiment,
                               write_results)
from ..core.gridmap import MapError, load_map
from ..core.methods import METHODS, get_method
from ..core.plots import learning_curve_from_npz


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='prospective-experiment',
        description='Batch experiments: trials of one learner, results written to --out.')
    p.add_argument('--method', required=True, choices=sorted(METHODS),
                   help='the learner to run')
    p.add_argument('--trials', type=int, default=100, help='independent trials (default 100)')
    p.add_argument('--episodes', type=int, default=None,
                   help=f'episodes per trial (default {DEFAULT_EPISODES} for flat methods; '
                        'prospective runs its curriculum and stops when it ends)')
    p.add_argument('--seed', type=int, default=0, help='root seed (default 0)')
    p.add_argument('--map', type=Path, default=None, help='map file (default: the paper map)')
    p.add_argument('--config', type=Path, default=None,
                   help='learning parameters (default config/learning.yaml)')
    p.add_argument('--curriculum', type=Path, default=None,
                   help='teacher curriculum for prospective (default: derived from the map, '
                        'config/curriculum/derived.yaml)')
    p.add_argument('--out', type=Path, required=True, help='output folder')
    p.add_argument('--workers', type=int, default=None, help='processes (default: all cores)')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    return p


@quiet_on_closed_stdout
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        exp = load_experiment(args)
    except (MapError, ConfigError, ValueError) as exc:
        print(f'prospective-experiment: error: {exc}', file=sys.stderr)
        return 2
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGTERM, raise_terminated)  # a kill stops it as Ctrl-C does
    try:
        result = run_experiment(exp, workers=args.workers, show_progress=not args.quiet)
    except KeyboardInterrupt as exc:
        ignore_stops()  # (until the workers are gone and this is said)
        how = 'stopped (SIGTERM)' if isinstance(exc, Terminated) else 'interrupted'
        print(f'\nprospective-experiment: {how}; nothing written', file=sys.stderr)
        return stopped_status(exc)
    finally:
        for s, handler in handlers.items():
            signal.signal(s, handler)
    summary = write_results(result, args.out)
    learning_curve_from_npz(args.out / 'curves.npz', args.out / 'learning_curve.png',
                            f'{exp.method} on {Path(exp.map_path).name}')
    method = get_method(exp.method)
    if method.draw_figures is not None:
        method.draw_figures(args.out)
    print(json.dumps(headline(summary), indent=1))
    print(f'results in {args.out}/ (curves.npz, summary.json, learning_curve.png)')
    return 0


def load_experiment(args: argparse.Namespace) -> Experiment:
    """Load and validate every input; raise MapError, ConfigError or ValueError on a bad one."""
    if args.trials < 1:
        raise ValueError(f'--trials must be at least 1, got {args.trials}')
    if args.episodes is not None and args.episodes < 1:
        raise ValueError(f'--episodes must be at least 1, got {args.episodes}')
    if args.workers is not None and args.workers < 1:
        raise ValueError(f'--workers must be at least 1, got {args.workers}')
    if args.out.exists() and not args.out.is_dir():
        raise ValueError(f'--out {args.out} exists and is not a folder')
    map_path = args.map or paths.default_map()
    gmap = load_map(map_path)
    cfg = load_learning_config(args.config or paths.default_learning_config())
    extra = {}
    if get_method(args.method).curriculum:
        extra['curriculum'] = load_curriculum(args.curriculum or paths.default_curriculum(), gmap)
    elif args.curriculum is not None:
        follow = ', '.join(m.name for m in METHODS.values() if m.curriculum)
        raise ValueError(f'--curriculum applies to --method {follow} only, not {args.method}')
    episodes = episode_budget(args.method, args.episodes, extra.get('curriculum'))
    return Experiment(method=args.method, gmap=gmap, cfg=cfg, trials=args.trials,
                      episodes=episodes, seed=args.seed, map_path=str(map_path), extra=extra)


def headline(summary: dict) -> dict:
    keys = ('method', 'trials', 'episodes', 'episodes_to_convergence', 'final_mean_reward',
            'agent_steps', 'wall_s', 'steps_per_s')
    out = {k: summary[k] for k in keys}
    ev = summary['final_evaluation']
    out['greedy_success_rate'] = ev['greedy']['success_rate']
    out['greedy_steps_over_optimum'] = ev['greedy']['mean_steps_over_optimum']
    cv = summary['convergence']
    out['convergence_episodes_median'] = cv['episodes']['median']
    out['convergence_agent_steps_median'] = cv['agent_steps']['median']
    out['converged_trials'] = cv['converged_trials']
    return out


if __name__ == '__main__':
    sys.exit(main())
