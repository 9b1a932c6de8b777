"""core.scaling and prospective-sweep-report: groups, growth fits, tables and figures from a
sweep's table; and launch_scripts/scaling_study.sh end to end on a small sweep."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from PIL import Image

from conftest import REPO_ROOT
from prospective_repair.cli import sweep_report
from prospective_repair.core import scaling
from prospective_repair.core.sweep_store import read_table, ROW_COLUMNS
from sweep_support import write_sweep


def fake_row(method: str, doors: int, trial: int, steps: int | None, greedy: float = 1.0,
             world: int = 0) -> dict:
    r = dict.fromkeys(ROW_COLUMNS)
    r.update(map=f'w{doors}_{world}', method=method, trial=trial, seed=0, doors=doors, depth=0,
             episodes=2000, status='ok', converged=steps is not None,
             episodes_to_convergence=None if steps is None else steps // 100,
             agent_steps_to_convergence=steps, agent_steps=10 ** 6,
             greedy_success_rate=greedy, greedy_steps_over_optimum=1.05, cell='x', digest='y',
             wall_s=1.0)
    return r


def rows_growing(method: str, f, trials: int = 5) -> list[dict]:
    return [fake_row(method, d, t, int(f(d) * (1 + 0.01 * t)), world=w)
            for d in range(1, 10) for w in range(2) for t in range(trials)]


def test_linear_growth_reads_at_most_linear_and_doubling_reads_exponential():
    lin = scaling.growth(scaling.by_doors(rows_growing('p', lambda d: 10000 * d))['p'])
    assert lin['power_exponent'] == pytest.approx(1.0, abs=0.02)
    assert lin['reading'].startswith(('at most linear', 'faster than linear'))
    assert 'like d^1.0' in lin['reading'] or 'like d^0.99' in lin['reading']
    sub = scaling.growth(scaling.by_doors(rows_growing('p', lambda d: 10000 * d ** 0.7))['p'])
    assert sub['reading'].startswith('at most linear')
    exp = scaling.growth(scaling.by_doors(rows_growing('f', lambda d: 1000 * 2.0 ** d))['f'])
    assert exp['reading'].startswith('exponential')
    assert exp['exp_factor_per_door'] == pytest.approx(2.0, rel=0.02)
    quad = scaling.growth(scaling.by_doors(rows_growing('q', lambda d: 1000 * d ** 2))['q'])
    assert quad['reading'].startswith('faster than linear')


def test_trials_that_never_converge_count_as_later_than_any_and_are_not_fitted():
    rows = [fake_row('p', 1, t, 1000) for t in range(5)]
    rows += [fake_row('p', 2, t, 2000 if t < 2 else None, greedy=0.5) for t in range(5)]
    groups = scaling.by_doors(rows)['p']
    assert groups[2]['converged'] == 2 and groups[2]['episodes']['median'] is None
    assert groups[2]['agent_steps']['q25'] == 2000
    assert groups[2]['greedy_success_mean'] == 0.5 and groups[2]['trials_greedy_099'] == 0
    g = scaling.growth(groups)
    assert g['never'] == [2] and g['points'] == [(1, 1000)]
    text = scaling.markdown(rows)
    assert 'no median (most trials never converged) at 2 doors' in text
    assert '| p | 2 | 1 | 5 | 2/5 | never (20-never) |' in text


def test_failed_cells_are_counted_apart():
    rows = [fake_row('p', 1, t, 1000) for t in range(3)]
    rows[1].update(status='failed', error='boom', converged=None)
    rows += [fake_row('p', 2, t, None) for t in range(2)]
    for r in rows[3:]:
        r.update(status='failed', error='boom', converged=None)
    groups = scaling.by_doors(rows)['p']
    assert (groups[1]['trials'], groups[1]['failed_cells']) == (2, 1)
    assert '5 cells, 2 finished, 3 failed' in scaling.markdown(rows)
    assert scaling.growth(groups)['never'] == []  # every cell failed: not "never converged"


def test_the_figures_are_drawn_from_the_rows(tmp_path):
    rows = (rows_growing('prospective', lambda d: 10000 * d, trials=3)
            + rows_growing('flat-full', lambda d: 1000 * 2.0 ** d, trials=3))
    rows.append(fake_row('flat-full', 9, 9, None, greedy=0.3, world=5))
    files = scaling.draw(rows, tmp_path)
    assert [f.name for f in files] == ['episodes_vs_doors.png', 'agent_steps_vs_doors.png',
                                       'greedy_success_vs_doors.png']
    for f in files:
        img = np.asarray(Image.open(f).convert('L'))
        assert img.shape[0] > 300 and img.std() > 5  # a drawn figure, not a blank page


def test_the_report_command_writes_tables_and_figures_and_refuses_a_missing_table(tmp_path,
                                                                                capsys):
    assert sweep_report.main([str(tmp_path)]) == 2
    assert 'results.parquet' in capsys.readouterr().err
    import pyarrow as pa
    import pyarrow.parquet as pq
    from prospective_repair.core.sweep_store import SCHEMA
    rows = rows_growing('prospective', lambda d: 10000 * d, trials=2)
    pq.write_table(pa.Table.from_pylist(rows, schema=SCHEMA), tmp_path / 'results.parquet')
    assert sweep_report.main([str(tmp_path), '--title', 'T']) == 0
    md = (tmp_path / 'scaling.md').read_text()
    assert md.startswith('# T') and '| prospective | 9 | 2 | 4 | 4/4 |' in md
    assert (tmp_path / 'scaling.json').stat().st_size > 0
    assert (tmp_path / 'greedy_success_vs_doors.png').is_file()


@pytest.mark.xdist_group('ray')  # one Ray cluster at a time (test_sweep_ray.py)
def test_the_scaling_study_script_runs_a_sweep_and_reports_it(tmp_path):
    path = write_sweep(tmp_path / 'in', trials=1, methods=('flat-full', 'flat-paper'))
    out = tmp_path / 'out'
    p = subprocess.run([str(REPO_ROOT / 'launch_scripts' / 'scaling_study.sh'), '--sweep',
                        str(path), '--out', str(out), '--workers', '2'],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    assert len(read_table(out)) == 6
    assert '| flat-full | 1 | 2 | 2 | 2/2 |' in (out / 'scaling.md').read_text()
    assert (out / 'agent_steps_vs_doors.png').is_file()
