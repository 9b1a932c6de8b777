"""``prospective-sweep-report DIR``: the scaling study's tables, fits and figures, drawn from a
sweep's ``DIR/results.parquet`` only (nothing is rerun).

Writes ``scaling.md`` (growth readings, a table per number of doors and one per map),
``scaling.json`` (the same numbers) and three figures (episodes and agent steps to convergence
against the doors, log scale; final greedy success against the doors) to ``--out`` (default
DIR).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import quiet_on_closed_stdout
from ..core import scaling
from ..core.results import write_json, write_text
from ..core.sweep_store import read_table, TABLE


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='prospective-sweep-report',
                                description='Tables, growth fits and figures of a sweep, from '
                                            f'DIR/{TABLE}.')
    p.add_argument('dir', type=Path, metavar='DIR', help='a prospective-sweep --out folder')
    p.add_argument('--out', type=Path, default=None, help='where to write (default DIR)')
    p.add_argument('--title', default='Scaling study', help='the heading of scaling.md')
    return p


@quiet_on_closed_stdout
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        rows = read_table(args.dir)
    except (OSError, ValueError) as exc:  # pyarrow's errors derive from these
        print(f'prospective-sweep-report: error: {args.dir / TABLE}: {exc}', file=sys.stderr)
        return 2
    if not rows:
        print(f'prospective-sweep-report: error: {args.dir / TABLE} has no rows',
              file=sys.stderr)
        return 2
    out = args.out or args.dir
    out.mkdir(parents=True, exist_ok=True)
    groups = scaling.by_doors(rows)
    write_json(out / 'scaling.json', {
        'by_doors': {m: {str(d): g for d, g in doors.items()} for m, doors in groups.items()},
        'growth': {m: {k: scaling.growth(doors, k) for k in ('episodes', 'agent_steps')}
                   for m, doors in groups.items()},
        'by_map': scaling.by_map(rows)})
    write_text(out / 'scaling.md', scaling.markdown(rows, args.title))
    files = scaling.draw(rows, out)
    print(f'prospective-sweep-report: {len(rows)} rows; {out / "scaling.md"}, '
          f'{out / "scaling.json"}, ' + ', '.join(str(f) for f in files))
    return 0


if __name__ == '__main__':
    sys.exit(main())
