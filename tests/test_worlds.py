"""``cli/worlds.py``: the prospective-worlds report, the table of an any_world.sh run."""

from __future__ import annotations

import json

from conftest import SUITE


# --- prospective-worlds report: the table of an any_world.sh run ---------------------------------

def test_report_tabulates_prospective_against_flat_full(tmp_path, capsys):
    """Two real runs on a suite map (few trials, short), then the report: one row with both
    methods' convergence and their ratio, a Markdown file and its JSON beside it; a folder
    without results is refused with exit 2."""
    from prospective_repair.cli import experiment, worlds
    m = SUITE / 'd1_side_room.txt'
    out = tmp_path / 'results'
    for method, episodes in (('prospective', None), ('flat-full', 3000)):
        argv = ['--method', method, '--trials', '2', '--map', str(m), '--workers', '1',
                '--out', str(out / 'd1_side_room' / method), '--quiet']
        if episodes:
            argv += ['--episodes', str(episodes)]
        assert experiment.main(argv) == 0
    capsys.readouterr()
    assert worlds.main(['report', str(out), '--out', str(tmp_path / 'table.md')]) == 0
    table = capsys.readouterr().out
    lines = table.splitlines()
    assert lines[0].startswith('| map | size | doors |') and len(lines) == 3
    row = [c.strip() for c in lines[2].strip('|').split('|')]
    assert row[0] == 'd1_side_room' and row[4] == '2'
    assert (tmp_path / 'table.md').read_text() == table
    (saved,) = json.loads((tmp_path / 'table.json').read_text())
    assert saved['map'] == 'd1_side_room' and saved['flat_full']['budget'] == 3000
    if saved['episodes']['median'] and saved['flat_full']['episodes']['median']:
        ratio = saved['flat_full']['episodes']['median'] / saved['episodes']['median']
        assert row[-3] == f'{ratio:.1f}'
    assert row[-1] == ('met' if not saved['missed_targets']
                       else 'missed: ' + ', '.join(saved['missed_targets']))
    empty = tmp_path / 'empty'
    empty.mkdir()
    assert worlds.main(['report', str(empty)]) == 2
    assert 'no MAP/prospective/summary.json' in capsys.readouterr().err


def test_missed_targets_names_each_target_a_row_misses():
    """The generality issue's targets on report rows: greedy success in the worst trial, mean
    steps over the optimum, every trial converged (within 2,000 episodes up to 6 doors), and
    on the paper map its median and the ratios to flat-full."""
    from prospective_repair.cli.worlds import missed_targets
    ok = {'greedy_success_min': 1.0, 'steps_over_optimum': 1.05, 'trials': 2,
          'converged_trials': 2, 'episodes_per_trial': [900, 950], 'doors': 6,
          'episodes': {'median': 925}, 'agent_steps': {'median': 5e5},
          'flat_full': {'episodes': {'median': 18000}, 'agent_steps': {'median': 2e7}}}
    assert missed_targets(ok, paper=True) == []
    assert missed_targets({**ok, 'greedy_success_min': 0.98, 'steps_over_optimum': None},
                          paper=False) == ['greedy', 'steps']
    assert missed_targets({**ok, 'converged_trials': 1}, paper=False) == ['convergence']
    late = {**ok, 'episodes_per_trial': [900, 2100]}
    assert missed_targets(late, paper=False) == ['2,000 episodes']
    assert missed_targets({**late, 'doors': 7}, paper=False) == []
    slow = {**ok, 'episodes': {'median': 1900}}  # 18,000 is under 10 times that
    assert missed_targets(slow, paper=True) == ['1,500 episodes', '10x flat-full']
    assert missed_targets(slow, paper=False) == []
    assert missed_targets({**ok, 'flat_full': None}, paper=True) == ['10x flat-full']
