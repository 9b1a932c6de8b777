"""``prospective-worlds``: generate worlds (map, derived curriculum, oracle), check any map,
regenerate the committed suite, and draw worlds nobody has seen.

    prospective-worlds generate --seed S [--width W ...] --out DIR [--name NAME]
    prospective-worlds check MAP [MAP ...] [--json]
    prospective-worlds suite --out config/maps/suite [--recipe config/maps/suite.yaml]
    prospective-worlds sample --count N [--seed S] [--max-doors D] --out DIR
    prospective-worlds report RESULTS [--out FILE]

Exit codes: 0 done (check: every door configuration solvable); 1 check found a configuration
with no solution (the map is valid and was described); 2 bad input: a broken map (one line
``file:line:column: message``), bad parameters, or no world found for them.
"""

from __future__ import annotations

import argparse
from dataclasses import fields, replace
import json
from pathlib import Path
import secrets
import shlex
import sys

from ..core import paths
from ..core.config import ConfigError
from ..core.gridmap import load_map, MapError
from ..core.mapinfo import describe, format_report
from ..core.results import write_json, write_text
from ..core.worldgen import (BUTTON_MODES, generate_world, GenerationError, World, world_files,
                             WorldParams, WorldParamsError)
from ..core.worldsample import recipe_text, sample_worlds
from ..core.worldsuite import load_recipe, NAME, readme

PROG = 'prospective-worlds'


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split('\n\n', 1)[1])
    sub = p.add_subparsers(dest='command', required=True, metavar='COMMAND')
    gen = sub.add_parser('generate', help='write a world: MAP.txt, MAP.curriculum.yaml, '
                                          'MAP.optimal.json, MAP.json')
    gen.add_argument('--seed', type=int, required=True, help='the world seed (>= 0)')
    for f in fields(WorldParams):
        default = 'doors - depth' if f.default is None else f.default
        extra = {'choices': BUTTON_MODES} if f.name == 'buttons' else {'type': int}
        gen.add_argument(f'--{f.name.replace("_", "-")}', dest=f.name, default=None,
                         help=f'{f.metadata["doc"]} (default: {default})', **extra)
    gen.add_argument('--out', type=Path, required=True, help='output folder')
    gen.add_argument('--name', default=None,
                     help='file stem (default w<W>x<H>_<D>doors_depth<K>_s<SEED>)')
    chk = sub.add_parser('check', help='validate maps and print what they contain')
    chk.add_argument('maps', nargs='+', type=Path, metavar='MAP')
    chk.add_argument('--json', action='store_true', help='print the report as JSON')
    suite = sub.add_parser('suite', help='regenerate the suite of worlds from its recipe')
    suite.add_argument('--out', type=Path, required=True, help='output folder')
    suite.add_argument('--recipe', type=Path, default=None,
                       help='the recipe (default: config/maps/suite.yaml)')
    smp = sub.add_parser('sample', help='draw worlds at random (parameters and seeds), for a '
                                         'held-out check of the learner')
    smp.add_argument('--count', type=int, required=True, help='worlds to draw (>= 1)')
    smp.add_argument('--seed', type=int, default=None,
                     help='the sample seed (default: a fresh one, printed and kept in the recipe)')
    smp.add_argument('--max-doors', type=int, default=9,
                     help='most doors of a world (1..9; default 9)')
    smp.add_argument('--out', type=Path, required=True, help='output folder')
    rep = sub.add_parser('report', help='the table of a launch_scripts/any_world.sh run: per '
                                        'map, prospective against flat-full')
    rep.add_argument('results', type=Path, help='folder with MAP/prospective/, MAP/flat-full/')
    rep.add_argument('--out', type=Path, default=None,
                     help='also write the table (Markdown) here')
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return {'generate': cmd_generate, 'check': cmd_check, 'suite': cmd_suite,
                'sample': cmd_sample, 'report': cmd_report}[args.command](args)
    except (WorldParamsError, GenerationError, ConfigError) as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2


def cmd_generate(args: argparse.Namespace) -> int:
    given = {f.name: getattr(args, f.name) for f in fields(WorldParams)
             if getattr(args, f.name) is not None}
    params = WorldParams(**given).resolved()
    if args.out.exists() and not args.out.is_dir():
        raise WorldParamsError(f'--out {args.out} exists and is not a folder')
    name = args.name or (f'w{params.width}x{params.height}_{params.doors}doors_'
                         f'depth{params.depth}_s{args.seed}')
    if not NAME.match(name):
        raise WorldParamsError(f'--name {name!r}: expected a file stem (letters, digits, _ . -)')
    world = generate_world(params, args.seed)
    written = write_world(world, name, args.out)
    print(format_report(replace(world.report, map=str(written[0]))))
    print(f'wrote {", ".join(str(p) for p in written)}')
    return 0


def write_world(world: World, name: str, out: Path) -> list[Path]:
    """The world's four files in ``out``, each written atomically; the map's path first."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for file_name, text in world_files(world, name).items():
        path = out / file_name
        write_text(path, text)
        written.append(path)
    return written


def cmd_check(args: argparse.Namespace) -> int:
    code, docs = 0, []
    for path in args.maps:
        try:
            gmap = load_map(path)
        except MapError as exc:
            print(exc, file=sys.stderr)
            docs.append({'map': str(path), 'error': str(exc)})
            code = 2
            continue
        rep = describe(gmap)
        if rep.unsolvable:
            code = max(code, 1)
        if args.json:
            docs.append(rep.to_json())
        else:
            print(format_report(rep))
    if args.json:
        print(json.dumps(docs[0] if len(docs) == 1 else docs, indent=1))
    return code


def cmd_suite(args: argparse.Namespace) -> int:
    recipe = args.recipe or paths.config_dir() / 'maps' / 'suite.yaml'
    entries = load_recipe(recipe)
    worlds, names = [], {'README.md'}
    for e in entries:
        world = generate_world(e.params, e.seed)
        names |= {p.name for p in write_world(world, e.name, args.out)}
        rep = world.report
        print(f'{e.name}: {rep.width}x{rep.height}, {len(rep.doors)} doors, '
              f'{rep.doors_on_path} on the path, depth {rep.depth}, buttons {e.params.buttons}, '
              f'optimum {rep.all_open_optimum} (mean {rep.mean_optimum:.2f})', flush=True)
        worlds.append(world)
    command = f'{PROG} suite --out {shlex.quote(str(args.out))}'
    if args.recipe is not None:
        command += f' --recipe {shlex.quote(str(args.recipe))}'
    shown = str(args.recipe) if args.recipe is not None else 'config/maps/suite.yaml'
    text = readme(entries, worlds, shown, command)
    write_text(args.out / 'README.md', text)
    stale = sorted(p.name for p in args.out.iterdir() if p.is_file() and p.name not in names)
    if stale:
        print(f'{PROG}: note: {args.out} also holds files the recipe does not make: '
              f'{", ".join(stale)}', file=sys.stderr)
    print(f'wrote {len(entries)} worlds and README.md to {args.out}')
    return 0


def cmd_sample(args: argparse.Namespace) -> int:
    seed = secrets.randbelow(2**31) if args.seed is None else args.seed
    if args.out.exists() and not args.out.is_dir():
        raise WorldParamsError(f'--out {args.out} exists and is not a folder')
    command = (f'{PROG} sample --count {args.count} --seed {seed} --max-doors {args.max_doors} '
               f'--out {shlex.quote(str(args.out))}')
    print(f'drawing: {command}', flush=True)  # (the seed first: a run stopped early keeps it)
    entries, worlds, failed = sample_worlds(args.count, seed, args.max_doors)
    for e, world in zip(entries, worlds):
        write_world(world, e.name, args.out)
        rep = world.report
        print(f'{e.name}: {rep.width}x{rep.height}, {len(rep.doors)} doors, '
              f'{rep.doors_on_path} on the path, depth {rep.depth}, loops {e.params.loops}, '
              f'buttons {e.params.buttons}', flush=True)
    recipe = args.out / 'recipe.yaml'
    write_text(recipe, recipe_text(entries, command))
    write_text(args.out / 'README.md',
               readme(entries, worlds, str(recipe), command, sample=True))
    print(f'wrote {len(entries)} worlds, recipe.yaml and README.md to {args.out} (seed {seed}; '
          f'{failed} draws the generator could not make were drawn again)')
    return 0


def _load_summary(folder: Path) -> dict | None:
    path = folder / 'summary.json'
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding='utf-8'))
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f'{path}: cannot read: {exc}') from None


def _fmt(v: float | None, spec: str = ',') -> str:
    return 'never' if v is None else format(v, spec)


# The generality issue's targets, as the report checks them (README, *Any world, measured*).
GREEDY_LEVEL = 0.99  # greedy success over every door configuration, in every trial
STEPS_LEVEL = 1.15  # mean greedy steps over the optimum
EPISODES_UP_TO_6_DOORS = 2000  # every trial converged within, on maps with up to 6 doors
PAPER_EPISODES = 1500  # the paper map: median episodes to convergence
PAPER_RATIO = 10.0  # the paper map: flat-full's median episodes and agent steps over these


def missed_targets(row: dict, paper: bool) -> list[str]:
    """The targets a report row misses (empty: it meets them all). ``paper``: the row is the
    paper map's, which has targets of its own against flat-full."""
    missed = []
    if row['greedy_success_min'] < GREEDY_LEVEL:
        missed.append('greedy')
    if row['steps_over_optimum'] is None or row['steps_over_optimum'] > STEPS_LEVEL:
        missed.append('steps')
    per_trial = row['episodes_per_trial']
    if row['converged_trials'] < row['trials']:
        missed.append('convergence')
    elif row['doors'] <= 6 and max(per_trial) > EPISODES_UP_TO_6_DOORS:
        missed.append('2,000 episodes')
    if paper:
        e, a = row['episodes']['median'], row['agent_steps']['median']
        ff = row.get('flat_full')
        if e is None or e > PAPER_EPISODES:
            missed.append('1,500 episodes')
        if (ff is None or e is None or ff['episodes']['median'] is None
                or ff['episodes']['median'] < PAPER_RATIO * e
                or ff['agent_steps']['median'] < PAPER_RATIO * a):
            missed.append('10x flat-full')
    return missed


def report_rows(results: Path) -> list[dict]:
    """One row per map folder of a results folder: what the targets of the generality issue
    ask, for prospective and flat-full."""
    rows = []
    for folder in sorted(p for p in results.iterdir() if p.is_dir()):
        pr = _load_summary(folder / 'prospective')
        if pr is None:
            continue
        ff = _load_summary(folder / 'flat-full')
        gmap = load_map(pr['map'])
        info = describe(gmap)
        per = pr['final_evaluation']['greedy_per_trial']
        row = {'map': folder.name, 'size': f'{gmap.width}x{gmap.height}', 'doors': gmap.n_doors,
               'depth': info.depth, 'trials': pr['trials'],
               'greedy_success_min': min(t['success_rate'] for t in per),
               'greedy_success': pr['final_evaluation']['greedy']['success_rate'],
               'steps_over_optimum': pr['final_evaluation']['greedy']['mean_steps_over_optimum'],
               'steps_over_optimum_max': max((t['mean_steps_over_optimum'] or float('inf'))
                                             for t in per),
               'episodes': pr['convergence']['episodes'],
               'episodes_per_trial': pr['convergence']['episodes_per_trial'],
               'agent_steps': pr['convergence']['agent_steps'],
               'converged_trials': pr['convergence']['converged_trials'],
               'budget': pr['episodes'],
               'contingencies': pr.get('contingencies_per_trial_mean')}
        if ff is not None:
            row['flat_full'] = {
                'episodes': ff['convergence']['episodes'],
                'agent_steps': ff['convergence']['agent_steps'],
                'converged_trials': ff['convergence']['converged_trials'],
                'greedy_success': ff['final_evaluation']['greedy']['success_rate'],
                'steps_over_optimum':
                    ff['final_evaluation']['greedy']['mean_steps_over_optimum'],
                'budget': ff['episodes']}
        paper = Path(pr['map']).resolve() == paths.default_map().resolve()
        row['missed_targets'] = missed_targets(row, paper)
        rows.append(row)
    return rows


def report_table(rows: list[dict]) -> str:
    head = ('| map | size | doors | depth | trials | greedy success (min trial) | steps / optimum '
            '(worst trial) | converged trials | episodes to convergence (median, IQR) | agent '
            'steps to convergence | flat-full episodes | flat-full agent steps | flat-full '
            'greedy success | ratio episodes | ratio agent steps | targets |')
    lines = [head, '|' + '---|' * (head.count('|') - 1)]
    for r in rows:
        e, a = r['episodes'], r['agent_steps']
        ff = r.get('flat_full')
        ratio_e = ratio_s = fe = fs = fg = 'n/a'
        if ff is not None:
            fe = _fmt(ff['episodes']['median']) + f" ({ff['converged_trials']}/{r['trials']})"
            fs = _fmt(ff['agent_steps']['median'], '.3g')
            fg = f"{ff['greedy_success']:.3f}"
            if ff['episodes']['median'] and e['median']:
                ratio_e = f"{ff['episodes']['median'] / e['median']:.1f}"
            if ff['agent_steps']['median'] and a['median']:
                ratio_s = f"{ff['agent_steps']['median'] / a['median']:.1f}"
        sm = r['steps_over_optimum']
        lines.append(
            f"| {r['map']} | {r['size']} | {r['doors']} | {r['depth']} | {r['trials']} | "
            f"{r['greedy_success']:.3f} ({r['greedy_success_min']:.3f}) | "
            f"{'n/a' if sm is None else format(sm, '.3f')} "
            f"({r['steps_over_optimum_max']:.3f}) | {r['converged_trials']}/{r['trials']} | "
            f"{_fmt(e['median'])} ({_fmt(e['q25'])}-{_fmt(e['q75'])}) | "
            f"{_fmt(a['median'], '.3g')} | {fe} | {fs} | {fg} | {ratio_e} | {ratio_s} | "
            f"{'missed: ' + ', '.join(r['missed_targets']) if r['missed_targets'] else 'met'} |")
    return '\n'.join(lines) + '\n'


def cmd_report(args: argparse.Namespace) -> int:
    if not args.results.is_dir():
        raise ConfigError(f'{args.results}: not a folder of results')
    rows = report_rows(args.results)
    if not rows:
        raise ConfigError(f'{args.results}: no MAP/prospective/summary.json in it')
    table = report_table(rows)
    print(table, end='')
    if args.out is not None:
        write_text(args.out, table)
        # allow_nan: a trial without a greedy success has an infinite worst steps-over-optimum
        write_json(args.out.with_suffix('.json'), rows, allow_nan=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
