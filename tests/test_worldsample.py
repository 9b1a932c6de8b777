"""Worlds drawn at random (``core/worldsample.py``, ``prospective-worlds sample``): the same seed
draws the same worlds, every draw is a valid parameter set and the draws cover what a held-out
check needs (1-9 doors, depth 0-2, corridors, parallel routes, every button mode), every sampled
world is solvable in every door configuration, the recipe written beside them makes the same
bytes again, and bad arguments are refused (exit 2) without writing anything; and
``launch_scripts/unseen_worlds.sh`` end to end on one small world."""

from __future__ import annotations

import re
import subprocess

import numpy as np
import pytest

from conftest import REPO_ROOT
from prospective_repair.cli import worlds as cli
from prospective_repair.core import worldsample
from prospective_repair.core.worldgen import BUTTON_MODES, GenerationError
from prospective_repair.core.worldsample import draw_params, sample_worlds


def test_same_seed_same_worlds_other_seed_other_worlds():
    a_entries, a_worlds, _ = sample_worlds(3, 5, max_doors=4)
    b_entries, b_worlds, _ = sample_worlds(3, 5, max_doors=4)
    assert a_entries == b_entries
    assert [w.text for w in a_worlds] == [w.text for w in b_worlds]
    c_entries, _, _ = sample_worlds(3, 6, max_doors=4)
    assert c_entries != a_entries


def test_draws_are_valid_and_cover_the_parameters():
    rng = np.random.default_rng(0)
    draws = [draw_params(rng, 9) for _ in range(300)]  # each resolved: valid, or it raised
    assert {p.doors for p in draws} == set(range(1, 10))
    assert {p.depth for p in draws} == {0, 1, 2}
    assert {p.buttons for p in draws} == set(BUTTON_MODES)
    assert {p.loops for p in draws} == {0, 1, 2}
    assert any(p.height == 5 for p in draws)  # corridors
    assert any(p.doors_on_path < p.doors - p.depth for p in draws)  # doors off the path
    assert all(p.depth < p.doors for p in draws)
    assert all(draw_params(rng, 2).doors <= 2 for _ in range(50))


def test_sampled_worlds_are_solvable_and_within_the_door_limit():
    entries, worlds, _ = sample_worlds(5, 21, max_doors=5)
    assert len(entries) == len(worlds) == 5
    for e, w in zip(entries, worlds):
        assert len(w.report.doors) == e.params.doors <= 5
        assert not w.report.unsolvable
        assert re.fullmatch(rf'u\d\d_d{e.params.doors}_k{e.params.depth}', e.name)


def test_cli_sample_writes_a_recipe_that_makes_the_same_files(tmp_path, capsys):
    out, again = tmp_path / 'drawn', tmp_path / 'again'
    argv = ['sample', '--count', '3', '--max-doors', '4', '--seed', '17']
    assert cli.main([*argv, '--out', str(out)]) == 0
    assert 'drawing: prospective-worlds sample --count 3 --seed 17 ' in capsys.readouterr().out
    assert '--seed 17 ' in (out / 'recipe.yaml').read_text()
    readme = (out / 'README.md').read_text()
    assert readme.startswith('# Worlds drawn at random')
    assert 'prospective-worlds suite --recipe recipe.yaml --out OTHER_DIR' in readme
    assert len(list(out.glob('*.txt'))) == 3
    assert cli.main(['suite', '--recipe', str(out / 'recipe.yaml'), '--out', str(again)]) == 0
    made = {p.name for p in out.iterdir()} - {'README.md', 'recipe.yaml'}
    assert made == {p.name for p in again.iterdir()} - {'README.md'}
    for name in made:
        assert (out / name).read_bytes() == (again / name).read_bytes(), name


def test_without_a_seed_a_fresh_one_is_drawn_printed_and_kept(tmp_path, capsys):
    out, third = tmp_path / 'fresh', tmp_path / 'third'
    assert cli.main(['sample', '--count', '1', '--max-doors', '2', '--out', str(out)]) == 0
    printed = capsys.readouterr().out
    seed = int(re.search(r'--seed (\d+) ', printed).group(1))
    assert f'--seed {seed} ' in (out / 'recipe.yaml').read_text(), printed
    assert cli.main(['sample', '--count', '1', '--max-doors', '2', '--seed', str(seed),
                     '--out', str(third)]) == 0
    names = {p.name for p in out.glob('u01_*')}
    assert names and all((third / n).read_bytes() == (out / n).read_bytes() for n in names), seed


def test_a_draw_the_generator_cannot_make_is_drawn_again_up_to_a_cap(monkeypatch):
    real, calls = worldsample.generate_world, []

    def every_other_fails(params, seed):
        calls.append(seed)
        if len(calls) % 2:
            raise GenerationError('no candidate passed')
        return real(params, seed)
    monkeypatch.setattr(worldsample, 'generate_world', every_other_fails)
    entries, worlds, failed = sample_worlds(2, 9, max_doors=2)
    # (every other draw refused here; the real generator may refuse some of the others too)
    assert len(worlds) == 2 and failed == len(calls) - 2 >= 2
    assert {e.seed for e in entries} <= set(calls[1::2])

    def never(params, seed):
        raise GenerationError('no candidate passed')
    monkeypatch.setattr(worldsample, 'generate_world', never)
    with pytest.raises(GenerationError, match=r'41 draws of seed 9 made no world'):
        sample_worlds(2, 9, max_doors=2)


def test_bad_arguments_are_refused_and_nothing_is_written(tmp_path, capsys):
    out = tmp_path / 'o'
    for argv, phrase in ((['--count', '0'], 'count 0: must be at least 1'),
                         (['--count', '2', '--max-doors', '10'], 'max_doors 10: must be 1..9'),
                         (['--count', '2', '--seed', '-3'], 'seed -3: must be')):
        assert cli.main(['sample', *argv, '--out', str(out)]) == 2
        err = capsys.readouterr().err
        assert err.startswith('prospective-worlds: error: ') and phrase in err, err
        assert not out.exists()
    afile = tmp_path / 'file'
    afile.write_text('x')
    assert cli.main(['sample', '--count', '1', '--out', str(afile)]) == 2
    assert 'is not a folder' in capsys.readouterr().err


def test_the_unseen_worlds_script_draws_runs_and_reports(tmp_path):
    out = tmp_path / 'unseen'
    script = str(REPO_ROOT / 'launch_scripts' / 'unseen_worlds.sh')
    p = subprocess.run([script, '--count', '1', '--max-doors', '1', '--trials', '1',
                        '--seed', '3', '--out', str(out)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert '--seed 3 ' in (out / 'worlds' / 'recipe.yaml').read_text()
    table = (out / 'results.md').read_text()
    assert re.search(r'^\| u01_d1_k0 \| \d+x\d+ \| 1 \| 0 \| 1 \| ', table, re.M), table
    for argv, phrase in ((['--count', '1', '--out', str(out)], 'exists and is not empty'),
                         (['--out', str(tmp_path / 'a b')], 'a folder without spaces'),
                         (['--count'], '--count needs a value'),
                         (['--bogus'], 'unknown argument --bogus')):
        refused = subprocess.run([script, *argv], capture_output=True, text=True, timeout=60)
        assert refused.returncode == 2 and phrase in refused.stderr, refused.stderr
    assert not (tmp_path / 'a b').exists()
