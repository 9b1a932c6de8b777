"""The paper's Figures 4, 5 and 6 and the three-method comparison, drawn from saved results.

Each function reads files that ``prospective-experiment`` wrote; none reruns anything. The map is
read to draw walls, doors and buttons (figures are for people, not for the learner).
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
from matplotlib.axes import Axes  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .gridmap import ACTION_DELTAS, BUTTON_CHARS, DOOR_CHARS, GridMap, load_map  # noqa: E402
from .plots import _save, learning_curve  # noqa: E402


def _load(out: Path) -> tuple[dict, dict, np.lib.npyio.NpzFile]:
    summary = json.loads((out / 'summary.json').read_text(encoding='utf-8'))
    repairs = json.loads((out / 'repairs.json').read_text(encoding='utf-8'))
    return summary, repairs, np.load(out / 'schema_trial0.npz')


def figure4(out: Path, png: Path) -> None:
    """Prospective learning curve with the stage changes marked (median over trials)."""
    summary, repairs, _ = _load(out)
    with np.load(out / 'curves.npz') as c:
        reward = c['reward']
    starts = [t['stage_starts'] for t in repairs['trials']]
    marks = []
    for i, name in enumerate(repairs['stages'][1:], start=1):
        at = [s[i] for s in starts if len(s) > i]
        if at:
            marks.append((int(np.median(at)), name))
    learning_curve([(f'prospective, {reward.shape[0]} trials', reward)], png,
                   'Figure 4: prospective repair (stage changes: median over trials)',
                   stage_starts=marks)


def _draw_map(ax: Axes, gmap: GridMap) -> None:
    img = np.ones((gmap.height, gmap.width, 3))
    for y, row in enumerate(gmap.rows):
        for x, ch in enumerate(row):
            if ch == '#':
                img[y, x] = (0.25, 0.25, 0.25)
            elif ch in DOOR_CHARS:
                img[y, x] = (0.85, 0.45, 0.2)
            elif ch in BUTTON_CHARS:
                img[y, x] = (0.3, 0.6, 0.95)
    ax.imshow(img, interpolation='nearest')
    for y, row in enumerate(gmap.rows):
        for x, ch in enumerate(row):
            if ch in DOOR_CHARS + BUTTON_CHARS + 'SG':
                ax.text(x, y, ch, ha='center', va='center', fontsize=7, fontweight='bold')
    ax.set_xticks([])
    ax.set_yticks([])


def greedy_path(gmap: GridMap, q: np.ndarray, start: int, goal: int,
                limit: int = 500) -> list[int]:
    """pi's greedy route with every door open (ties: lowest action), for drawing only."""
    path, cell, seen = [start], start, {start}
    for _ in range(limit):
        if cell == goal:
            break
        cell = int(gmap.move[cell, int(np.argmax(q[cell]))])
        if cell in seen:
            break
        seen.add(cell)
        path.append(cell)
    return path


def figure5(out: Path, map_path: Path, png: Path) -> None:
    """The general policy pi of trial 0: greedy arrows on the visited cells and its route."""
    gmap = load_map(map_path)
    _, _, schema = _load(out)
    pi = schema['pi_stage1'] if 'pi_stage1' in schema else schema['pi']
    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    _draw_map(ax, gmap)
    visited = np.abs(pi).max(axis=1) > 1e-3
    for cell in np.nonzero(visited & gmap.passable)[0]:
        x, y = gmap.xy(int(cell))
        dx, dy = ACTION_DELTAS[int(np.argmax(pi[cell]))]
        ax.arrow(x - 0.25 * dx, y - 0.25 * dy, 0.4 * dx, 0.4 * dy, head_width=0.22,
                 head_length=0.18, color='0.55', length_includes_head=True, lw=0.4)
    route = greedy_path(gmap, pi, gmap.start, gmap.goal)
    xs, ys = zip(*(gmap.xy(c) for c in route))
    ax.plot(xs, ys, color='crimson', lw=2, label=f'greedy route of pi ({len(route) - 1} steps)')
    ax.legend(loc='lower left', fontsize=7)
    ax.set_title('Figure 5: general policy pi after stage 1 (trial 0, all doors open)', fontsize=9)
    _save(fig, png)


def figure6(out: Path, map_path: Path, png: Path, repair: int = 0) -> None:
    """Compensatory paths to one button from the candidate triggers (trial 0), chosen marked."""
    gmap = load_map(map_path)
    _, repairs, _ = _load(out)
    trial = repairs['trials'][0]
    if repair >= len(trial['repairs']):
        fig, ax = plt.subplots(figsize=(6.4, 6.4))
        _draw_map(ax, gmap)
        ax.set_title('Figure 6: trial 0 made no repair', fontsize=9)
        _save(fig, png)
        return
    rec = trial['repairs'][repair]
    paths = repairs['trial_0_candidate_paths'][repair]
    # The legend gets its own column beside the map, so that it hides no cell.
    fig, (ax, key) = plt.subplots(1, 2, figsize=(8.6, 6.4),
                                  gridspec_kw={'width_ratios': [6.4, 2.2]})
    _draw_map(ax, gmap)
    cmap = plt.get_cmap('viridis')
    tried = rec['schedule']
    for n, i in enumerate(tried):
        cand, path = rec['candidates'][i], paths[i]
        chosen = i == rec['chosen']
        color = 'crimson' if chosen else cmap(n / max(1, len(tried) - 1))
        if path:
            xs, ys = zip(*[(cand['x'], cand['y']), *path])
            ax.plot(xs, ys, color=color, lw=2.4 if chosen else 1.0, alpha=0.9)
        m = np.mean(cand['restore_steps'][-2:]) if cand['restore_steps'] else float('nan')
        ax.plot(cand['x'], cand['y'], 'o', color=color, ms=7 if chosen else 4,
                label=f"({cand['x']},{cand['y']}) bit {cand['bit']}: {m:.0f} steps"
                      + (' (chosen)' if chosen else ''))
    for c in rec['candidates']:
        ax.plot(c['x'], c['y'], 's', mfc='none', mec='black', ms=5, mew=0.6)
    key.axis('off')
    handles, labels = ax.get_legend_handles_labels()
    key.legend(handles, labels, loc='upper left', fontsize=7, title='trigger: steps to restore',
               title_fontsize=7, frameon=False)
    tree = rec['tree']
    what = (f"an earlier trigger for contingency {rec['refines']}" if tree is None else
            f"g: indicator ({tree['x']},{tree['y']}) bit {tree['bit']}, depth "
            f"{tree['depth']}, accuracy {tree['accuracy']:.2f}")
    ax.set_title(f'Figure 6: paths of pi_g from the candidate triggers (trial 0, '
                 f'repair {repair})\n{what}; squares: all candidates', fontsize=8)
    _save(fig, png)


def write_run_figures(out: Path, map_path: Path | None = None) -> list[Path]:
    """Figures 4, 5 and 6 of a prospective run folder."""
    out = Path(out)
    if map_path is None:
        map_path = Path(json.loads((out / 'summary.json').read_text())['map'])
    pngs = [out / 'figure4_prospective.png', out / 'figure5_general_policy.png',
            out / 'figure6_compensatory_paths.png']
    figure4(out, pngs[0])
    figure5(out, map_path, pngs[1])
    figure6(out, map_path, pngs[2])
    return pngs


def comparison(runs: dict[str, Path], png: Path) -> None:
    """flat-paper, flat-full and prospective on one axis (log episodes)."""
    data = []
    for label, out in runs.items():
        with np.load(Path(out) / 'curves.npz') as c:
            data.append((label, c['reward']))
    learning_curve(data, png, 'Average cumulative reward per episode (95% band)', xlog=True,
                   ylim_low=-21.0)
