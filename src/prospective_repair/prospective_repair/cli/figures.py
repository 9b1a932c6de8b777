"""``prospective-figures``: the paper's figures and a results table from saved results.

Reads ``OUT/flat-paper``, ``OUT/flat-full`` and ``OUT/prospective`` (each written by
``prospective-experiment``); whichever exist are drawn. Nothing is rerun.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from . import quiet_on_closed_stdout
from ..core.plots import learning_curve
from ..core.prospective_figures import comparison, write_run_figures
from ..core.results import write_text

METHODS = ('flat-paper', 'flat-full', 'prospective')


def results_table(runs: dict[str, Path]) -> str:
    """A Markdown table of the headline numbers of each method."""
    head = ('| method | trials | episodes | episodes to convergence (median, IQR) | agent steps '
            'to convergence (median) | converged trials | first reading | final mean reward | '
            'greedy success | greedy steps / optimum | epsilon-greedy success | '
            'epsilon-greedy steps / optimum | agent steps | wall s |')
    lines = [head, '|' + '---|' * (head.count('|') - 1)]
    for method, out in runs.items():
        s = json.loads((out / 'summary.json').read_text(encoding='utf-8'))
        g, e = s['final_evaluation']['greedy'], s['final_evaluation']['epsilon']
        cv = s['convergence']

        def f(v: float | None, fmt: str) -> str:
            return 'n/a' if v is None else format(v, fmt)

        def never(v: float | None, fmt: str = ',') -> str:
            return 'never' if v is None else format(v, fmt)
        ep = cv['episodes']
        lines.append(
            f"| {method} | {s['trials']} | {s['episodes']} | {never(ep['median'])} "
            f"({never(ep['q25'])}-{never(ep['q75'])}) | "
            f"{never(cv['agent_steps']['median'], '.3g')} | "
            f"{cv['converged_trials']}/{cv['trials']} | {s['episodes_to_convergence']} | "
            f"{s['final_mean_reward']:.3f} | {f(g['success_rate'], '.3f')} | "
            f"{f(g['mean_steps_over_optimum'], '.3f')} | {f(e['success_rate'], '.3f')} | "
            f"{f(e['mean_steps_over_optimum'], '.3f')} | {s['agent_steps']:.3g} | "
            f"{s['wall_s']:.1f} |")
    return '\n'.join(lines) + '\n'


@quiet_on_closed_stdout
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='prospective-figures', description=__doc__.splitlines()[0])
    p.add_argument('--out', type=Path, required=True,
                   help='folder holding flat-paper/, flat-full/ and prospective/')
    args = p.parse_args(argv)
    runs = {m: args.out / m for m in METHODS if (args.out / m / 'summary.json').is_file()}
    if not runs:
        print(f'prospective-figures: error: no results under {args.out} (expected '
              f'{", ".join(METHODS)} folders with summary.json)', file=sys.stderr)
        return 2
    flats = [(m, np.load(runs[m] / 'curves.npz')['reward']) for m in METHODS[:2] if m in runs]
    if flats:
        learning_curve(flats, args.out / 'figure3_flat.png',
                       'Figure 3: flat Q-learning, average cumulative reward (95% band)')
    if 'prospective' in runs:
        write_run_figures(runs['prospective'])
    comparison(runs, args.out / 'comparison.png')
    table = results_table(runs)
    write_text(args.out / 'results.md', table)
    print(table)
    print(f'figures in {args.out}/ (figure3_flat.png, comparison.png) and '
          f'{args.out}/prospective/ (figure4, figure5, figure6)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
