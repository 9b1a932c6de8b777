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
        assert row[-2] == f'{ratio:.1f}'
    empty = tmp_path / 'empty'
    empty.mkdir()
    assert worlds.main(['report', str(empty)]) == 2
    assert 'no MAP/prospective/summary.json' in capsys.readouterr().err
