"""The scaling study's analysis, from a sweep's table only (``DIR/results.parquet``).

Per method and number of doors: the trials that converged (the common efficiency measure of
``measures``), the median and quartiles of the episodes and agent steps to convergence (a trial
that never converged counts as later than any that did), and the final greedy success. Per
method, how its median agent steps grow with the doors, fitted two ways over the door counts
whose median is a number:

- a power law, log y = a + k log d: y grows like d^k, so k <= 1 is "at most linear";
- an exponential, log y = a + b d: y grows by a factor e^b per door.

The fit that explains more of the variance (R^2 of log y) is the reading. ``draw`` makes the
figures, ``markdown`` the tables; nothing here reruns a cell.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .measures import quantiles  # noqa: E402
from .plots import _save  # noqa: E402

# The group entries of summarize_group and the row columns they summarize.
COLUMN = {'episodes': 'episodes_to_convergence', 'agent_steps': 'agent_steps_to_convergence'}
COLORS = {'prospective': 'tab:blue', 'flat-full': 'tab:red', 'flat-paper': 'tab:gray'}


def _ok(rows: Iterable[dict]) -> list[dict]:
    return [r for r in rows if r['status'] == 'ok']


def methods_of(rows: Sequence[dict]) -> list[str]:
    """The methods of the rows, in the order they first appear."""
    return list(dict.fromkeys(r['method'] for r in rows))


def summarize_group(rows: Sequence[dict]) -> dict:
    """One group of finished cells (a map, or every map with the same doors, of one method)."""
    ok = _ok(rows)
    greedy = [r['greedy_success_rate'] for r in ok]
    over = [r['greedy_steps_over_optimum'] for r in ok if r['greedy_steps_over_optimum']]
    return {
        'trials': len(ok), 'failed_cells': len(rows) - len(ok),
        'maps': len({r['map'] for r in rows}),
        'budget': max((r['episodes'] for r in rows), default=None),
        'converged': sum(bool(r['converged']) for r in ok),
        'episodes': quantiles([r['episodes_to_convergence'] for r in ok]),
        'agent_steps': quantiles([r['agent_steps_to_convergence'] for r in ok]),
        'greedy_success_mean': float(np.mean(greedy)) if greedy else None,
        'greedy_success_min': float(np.min(greedy)) if greedy else None,
        'trials_greedy_099': sum(g >= 0.99 for g in greedy),
        'steps_over_optimum_mean': float(np.mean(over)) if over else None,
    }


def by_doors(rows: Sequence[dict]) -> dict[str, dict[int, dict]]:
    """method -> doors -> summarize_group over every map with that many doors."""
    groups: dict[tuple[str, int], list[dict]] = defaultdict(list)
    for r in rows:
        groups[r['method'], r['doors']].append(r)
    out: dict[str, dict[int, dict]] = {m: {} for m in methods_of(rows)}
    for (m, d), g in sorted(groups.items(), key=lambda kv: kv[0][1]):
        out[m][d] = summarize_group(g)
    return out


def by_map(rows: Sequence[dict]) -> dict[str, dict]:
    """map -> {doors, depth, method -> summarize_group}, in the table's order."""
    out: dict[str, dict] = {}
    for r in rows:
        m = out.setdefault(r['map'], {'doors': r['doors'], 'depth': r['depth'], 'rows': {}})
        m['rows'].setdefault(r['method'], []).append(r)
    for m in out.values():
        m['methods'] = {k: summarize_group(v) for k, v in m.pop('rows').items()}
    return out


def _fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Least squares y = a + b x; returns (a, b, R^2)."""
    b, a = np.polyfit(x, y, 1)
    res = y - (a + b * x)
    tot = ((y - y.mean()) ** 2).sum()
    return float(a), float(b), float(1.0 - (res ** 2).sum() / tot) if tot > 0 else 1.0


def growth(doors: dict[int, dict], key: str = 'agent_steps') -> dict:
    """How the median ``key`` grows with the doors (see the module's docstring)."""
    ran = {d: g for d, g in sorted(doors.items()) if g['trials']}  # not every cell failed
    pts = [(d, g[key]['median']) for d, g in ran.items()
           if g[key]['median'] is not None and g[key]['median'] > 0]
    never = [d for d, g in ran.items() if g[key]['median'] is None]
    out = {'points': pts, 'never': never}
    if len(pts) < 3:
        out['reading'] = 'too few door counts with a median to fit'
        return out
    d = np.array([p[0] for p in pts], dtype=np.float64)
    logy = np.log(np.array([p[1] for p in pts], dtype=np.float64))
    _, k, r2_power = _fit(np.log(d), logy)
    _, b, r2_exp = _fit(d, logy)
    out.update(power_exponent=k, power_r2=r2_power, exp_factor_per_door=float(np.exp(b)),
               exp_r2=r2_exp, span=(pts[0][0], pts[-1][0]),
               ratio=pts[-1][1] / pts[0][1])
    if r2_exp > r2_power and np.exp(b) > 1.0:
        out['reading'] = (f'exponential: x{np.exp(b):.2f} per door (R^2 {r2_exp:.2f}; '
                          f'power law d^{k:.2f}, R^2 {r2_power:.2f})')
    else:
        shape = 'at most linear' if k <= 1.0 else 'faster than linear'
        out['reading'] = (f'{shape}: like d^{k:.2f} (R^2 {r2_power:.2f}; exponential '
                          f'x{np.exp(b):.2f} per door, R^2 {r2_exp:.2f})')
    return out


# --- tables ---------------------------------------------------------------------------------

def _never(v: int | None) -> str:
    return 'never' if v is None else f'{v:,}'


def _q(q: dict) -> str:
    return f'{_never(q["median"])} ({_never(q["q25"])}-{_never(q["q75"])})'


def _f(v: float | None, fmt: str = '.3f') -> str:
    return 'n/a' if v is None else format(v, fmt)


def doors_table(groups: dict[str, dict[int, dict]]) -> str:
    """A Markdown table: one line per method and number of doors (``by_doors``)."""
    head = ('| method | doors | maps | trials | converged | episodes to convergence, median '
            '(IQR) | agent steps to convergence, median (IQR) | greedy success (mean, min) | '
            'trials at greedy >= 0.99 | greedy steps / optimum | budget (episodes) |')
    lines = [head, '|' + '---|' * (head.count('|') - 1)]
    for m, doors in groups.items():
        for d, g in doors.items():
            lines.append(
                f'| {m} | {d} | {g["maps"]} | {g["trials"]} | {g["converged"]}/{g["trials"]} | '
                f'{_q(g["episodes"])} | {_q(g["agent_steps"])} | '
                f'{_f(g["greedy_success_mean"])}, {_f(g["greedy_success_min"])} | '
                f'{g["trials_greedy_099"]}/{g["trials"]} | {_f(g["steps_over_optimum_mean"])} | '
                f'{g["budget"]:,} |')
    return '\n'.join(lines)


def maps_table(maps: dict[str, dict], methods: Sequence[str]) -> str:
    """A Markdown table: one line per map (``by_map``), a cell per method."""
    head = ('| map | doors | depth | ' + ' | '.join(
        f'{m}: converged, median episodes, median agent steps, greedy' for m in methods) + ' |')
    lines = [head, '|' + '---|' * (head.count('|') - 1)]
    for name, m in maps.items():
        cells = []
        for method in methods:
            g = m['methods'].get(method)
            cells.append('-' if g is None else
                         f'{g["converged"]}/{g["trials"]}, {_never(g["episodes"]["median"])}, '
                         f'{_never(g["agent_steps"]["median"])}, '
                         f'{_f(g["greedy_success_mean"], ".2f")}')
        depth = '-' if m['depth'] is None else m['depth']
        lines.append(f'| `{name}` | {m["doors"]} | {depth} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def markdown(rows: Sequence[dict], title: str = 'Scaling study') -> str:
    """``scaling.md``: the growth readings, on every map and on the maps of depth 0, then the
    table per number of doors and the table per map."""
    groups = by_doors(rows)
    lines = [f'# {title}', '', f'{len(rows)} cells, {len(_ok(rows))} finished, '
             f'{len(rows) - len(_ok(rows))} failed.', '',
             '## Growth with the doors', '',
             'Fitted over the door counts whose median trial converged (see '
             '`core/scaling.py`).', '']
    flat = [r for r in rows if r['depth'] in (0, None)]
    subsets = [('every map', groups)]
    if flat and len(flat) < len(rows):
        subsets.append(('maps of nesting depth 0', by_doors(flat)))
    for key, what in (('agent_steps', 'agent steps'), ('episodes', 'episodes')):
        for label, subset in subsets:
            lines.append(f'Median {what} to convergence, on {label}:')
            lines.append('')
            for m, doors in subset.items():
                g = growth(doors, key)
                lines.append(f'- {m}: {g["reading"]}{_never_note(g["never"])}')
            lines.append('')
    lines += ['## Per number of doors', '', doors_table(groups), '',
              '## Per map', '', maps_table(by_map(rows), list(groups)), '']
    return '\n'.join(lines)


def _never_note(never: list[int]) -> str:
    return '' if not never else (f'; no median (most trials never converged) at '
                                 f'{", ".join(map(str, never))} doors')


# --- figures --------------------------------------------------------------------------------

def convergence_figure(rows: Sequence[dict], key: str, png: Path, ylabel: str) -> None:
    """Median ``key`` ('episodes' or 'agent_steps' to convergence) against the doors, log scale:
    a line through the medians per door count, a dot per map (its median over its trials), a
    cross at the top for a map whose median trial never converged within its budget."""
    maps = by_map(rows)
    groups = by_doors(rows)
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    top = max([r[COLUMN[key]] or 0 for r in _ok(rows)] + [1]) * 3
    for i, (m, doors) in enumerate(groups.items()):
        color = COLORS.get(m)
        off = (i - (len(groups) - 1) / 2) * 0.12
        xs = [d for d, g in doors.items() if g[key]['median'] is not None]
        line, = ax.plot(xs, [doors[d][key]['median'] for d in xs], '-o', color=color, lw=1.5,
                        ms=4, label=m)
        for mp in maps.values():
            g = mp['methods'].get(m)
            if g is None or not g['trials']:
                continue
            v = g[key]['median']
            ax.plot(mp['doors'] + off, top if v is None else v,
                    'x' if v is None else '.', color=line.get_color(), alpha=0.5, ms=6)
    ax.axhline(top, color='k', lw=0.5, ls=':')
    ax.text(0.99, top, 'x: median trial never converged', ha='right', va='bottom', fontsize=7,
            transform=ax.get_yaxis_transform())
    ax.set_yscale('log')
    ax.set_xlabel('doors')
    ax.set_ylabel(ylabel)
    ax.set_xticks(sorted({r['doors'] for r in rows}))
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(loc='upper left', fontsize=8)
    _save(fig, png)


def greedy_figure(rows: Sequence[dict], png: Path) -> None:
    """Final greedy success over every door configuration against the doors: the mean per
    door count (line) and per map (dots)."""
    maps = by_map(rows)
    groups = by_doors(rows)
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for i, (m, doors) in enumerate(groups.items()):
        off = (i - (len(groups) - 1) / 2) * 0.12
        xs = [d for d, g in doors.items() if g['greedy_success_mean'] is not None]
        line, = ax.plot(xs, [doors[d]['greedy_success_mean'] for d in xs], '-o',
                        color=COLORS.get(m), lw=1.5, ms=4, label=m)
        for mp in maps.values():
            g = mp['methods'].get(m)
            if g is not None and g['greedy_success_mean'] is not None:
                ax.plot(mp['doors'] + off, g['greedy_success_mean'], '.',
                        color=line.get_color(), alpha=0.5)
    ax.set_ylim(-0.03, 1.03)
    ax.set_xlabel('doors')
    ax.set_ylabel('final greedy success (every door configuration)')
    ax.set_xticks(sorted({r['doors'] for r in rows}))
    ax.grid(True, alpha=0.3)
    ax.legend(loc='lower left', fontsize=8)
    _save(fig, png)


def draw(rows: Sequence[dict], out: Path) -> list[Path]:
    """The study's three figures in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    files = [out / 'episodes_vs_doors.png', out / 'agent_steps_vs_doors.png',
             out / 'greedy_success_vs_doors.png']
    convergence_figure(rows, 'episodes', files[0], 'episodes to convergence (median)')
    convergence_figure(rows, 'agent_steps', files[1],
                       'agent steps to convergence (median)')
    greedy_figure(rows, files[2])
    return files
