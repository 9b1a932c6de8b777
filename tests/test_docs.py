"""The documentation stands alone: every link and image in README.md, docs/*.md and the other
READMEs resolves to a file inside the repository (and each #anchor to a heading of that file);
none leaves it, none points at the design folder users do not have; the walk-through's map and
curriculum load; the node and topic picture is there."""

from __future__ import annotations

from pathlib import Path
import re

import pytest
import yaml

from prospective_repair.core.curriculum import parse_curriculum
from prospective_repair.core.gridmap import parse_map

from conftest import REPO_ROOT

DOCS = sorted([REPO_ROOT / 'README.md', REPO_ROOT / 'launch_scripts' / 'README.md',
               REPO_ROOT / 'bags' / 'README.md', *(REPO_ROOT / 'docs').glob('*.md')])
# [text](target) and ![alt](target); not inside code spans or blocks.
LINK = re.compile(r'!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(([^)\s]+)(?:\s+"[^"]*")?\)')


def prose(text: str) -> str:
    """The text without fenced code blocks and inline code."""
    text = re.sub(r'^```.*?^```', '', text, flags=re.S | re.M)
    return re.sub(r'`[^`\n]*`', '', text)


def slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r'`', '', heading.strip().lower())
    return re.sub(r'[^\w\- ]', '', text).replace(' ', '-')


def anchors(md: Path) -> set[str]:
    return {slug(m.group(1)) for m in re.finditer(r'^#{1,6}\s+(.+?)\s*#*$',
                                                   prose(md.read_text(encoding='utf-8')), re.M)}


def links(md: Path) -> list[str]:
    return LINK.findall(prose(md.read_text(encoding='utf-8')))


def test_the_pages_exist():
    names = {p.relative_to(REPO_ROOT).as_posix() for p in DOCS}
    assert {'docs/design.md', 'docs/ros_graph.md', 'docs/bring_your_own_map.md'} <= names
    assert (REPO_ROOT / 'docs' / 'figures' / 'ros_graph.png').is_file()


@pytest.mark.parametrize('md', DOCS, ids=lambda p: p.relative_to(REPO_ROOT).as_posix())
def test_every_link_resolves_inside_the_repository(md):
    found = links(md)
    if md.name == 'README.md' and md.parent == REPO_ROOT:
        assert len(found) > 20  # the parser sees the README's links
    root = REPO_ROOT.resolve()
    for target in found:
        assert not re.match(r'[a-z][a-z0-9+.-]*:', target, re.I), \
            f'{md.name}: {target} leaves the repository'
        path, _, anchor = target.partition('#')
        dest = (md.parent / path).resolve() if path else md.resolve()
        assert dest == root or root in dest.parents, f'{md.name}: {target} is outside the repo'
        assert dest.exists(), f'{md.name}: {target} does not exist'
        if anchor:
            assert dest.suffix == '.md', f'{md.name}: {target}: an anchor into a non-page'
            assert anchor in anchors(dest), f'{md.name}: {target}: no such heading'


@pytest.mark.parametrize('md', DOCS, ids=lambda p: p.relative_to(REPO_ROOT).as_posix())
def test_nothing_points_at_the_design_folder(md):
    text = md.read_text(encoding='utf-8')
    assert '../shared' not in text and 'shared/design' not in text, md


def test_the_link_checker_catches_what_it_should(tmp_path):
    page = tmp_path / 'p.md'
    page.write_text('# Top\n[a](#top) [b](https://example.invalid/x) `[c](nope.md)`\n'
                    '```\n[d](nope2.md)\n```\n![e](fig.png)\n', encoding='utf-8')
    assert links(page) == ['#top', 'https://example.invalid/x', 'fig.png']
    assert anchors(page) == {'top'}
    assert slug('Recording, replay and offline analysis (MCAP)') == \
        'recording-replay-and-offline-analysis-mcap'
    assert slug('Design notes P1-P16') == 'design-notes-p1-p16'


def test_the_walk_through_map_and_curriculum_load():
    text = (REPO_ROOT / 'docs' / 'bring_your_own_map.md').read_text(encoding='utf-8')
    map_text = re.search(r'<!-- byom-map -->\s*```text\n(.*?)```', text, re.S).group(1)
    gmap = parse_map(map_text, name='my_world.txt')
    assert gmap.door_labels == ('1', '2', '3') and (gmap.width, gmap.height) == (17, 9)
    cur_text = re.search(r'<!-- byom-curriculum -->\s*```yaml\n(.*?)```', text, re.S).group(1)
    cur = parse_curriculum(yaml.safe_load(cur_text), gmap, 'my_curriculum.yaml')
    assert [s.name for s in cur.stages] == ['all_open', 'close_door_1', 'close_door_2',
                                            'close_door_3', 'random']
    from prospective_repair.core.oracle import optimal_steps
    assert list(optimal_steps(gmap)[:4]) == [17, 19, 23, 25]  # the numbers the page gives


def test_the_walk_through_sweep_loads(tmp_path):
    """The sweep of the walk-through, beside its map, loads: its cells are what it says."""
    from prospective_repair.core.sweep import load_sweep
    text = (REPO_ROOT / 'docs' / 'bring_your_own_map.md').read_text(encoding='utf-8')
    map_text = re.search(r'<!-- byom-map -->\s*```text\n(.*?)```', text, re.S).group(1)
    sweep_text = re.search(r'<!-- byom-sweep -->\s*```yaml\n(.*?)```', text, re.S).group(1)
    (tmp_path / 'my_world.txt').write_text(map_text, encoding='utf-8')
    (tmp_path / 'my_sweep.yaml').write_text(sweep_text, encoding='utf-8')
    sweep = load_sweep(tmp_path / 'my_sweep.yaml')
    assert [m.name for m in sweep.maps] == ['my_world', 'like_it_s1', 'like_it_s2']
    assert [m.doors for m in sweep.maps] == [3, 3, 3]
    assert len(sweep.cells()) == 3 * 2 * 20
