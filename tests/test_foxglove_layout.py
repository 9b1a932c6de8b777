"""``cli/foxglove_layout.py``: the shipped layout is the generator's output and names only topics
that a live view or a bag has."""

from __future__ import annotations

import json
import re

from prospective_repair.bag import PROJECT_TOPICS
from prospective_repair.cli import foxglove_layout
from prospective_repair.cli.ros_graph import GRAPH

from conftest import REPO_ROOT
from ros_support import VIEW_CHANNELS


def layout_topics(doc: dict) -> set[str]:
    """Every topic a layout's panels read (3D topics, plot series and x paths, raw paths)."""
    found = set()
    for config in doc['configById'].values():
        found |= set((config.get('topics') or {}))
        paths = [s.get('value') for s in config.get('paths') or []]
        paths += [s.get('xValuePath') for s in config.get('paths') or []]
        paths += [(config.get('xAxisPath') or {}).get('value'), config.get('topicPath')]
        for path in filter(None, paths):
            found.add(re.match(r'(/[\w/]+?)(\.|$)', path).group(1))
    return found


def test_the_shipped_layout_is_generated_and_names_only_known_topics():
    shipped = (REPO_ROOT / 'config' / 'foxglove_layout.json').read_text(encoding='utf-8')
    assert shipped == foxglove_layout.layout_json(), \
        'config/foxglove_layout.json is stale: python -m prospective_repair.cli.foxglove_layout' \
        ' --out config/foxglove_layout.json'
    doc = json.loads(shipped)
    kinds = {pid.split('!')[0] for pid in doc['configById']}
    assert kinds == {'3D', 'Plot', 'RawMessages'}
    bag_topics = {f'/{t}' for t in PROJECT_TOPICS}
    assert set(GRAPH['recorder'][1]) == set(PROJECT_TOPICS)  # the picture's recorder
    script = doc['userNodes']['learning_curve']['sourceCode']
    outputs = set(re.findall(r'export const output = "([^"]+)"', script))
    inputs = set(re.findall(r'export const inputs = \["([^"]+)"\]', script))
    assert outputs == {foxglove_layout.SCRIPT_CURVE} and inputs <= bag_topics
    used = layout_topics(doc)
    assert used <= VIEW_CHANNELS | bag_topics | outputs, used
    assert {'/map', '/world_markers', '/policy_markers', '/learning_curve',
            '/curriculum_status', '/observation'} <= used
    # The 3D panel sees the map from above, centred on it.
    three_d = next(c for k, c in doc['configById'].items() if k.startswith('3D!'))
    assert three_d['cameraState']['perspective'] is False
    assert three_d['cameraState']['targetOffset'] == [15.0, 15.0, 0.0]
    # Other maps: the camera follows the map given.
    small = json.loads(foxglove_layout.layout_json(REPO_ROOT / 'config' / 'maps'
                                                   / 'paper_30x30.txt', 'sdk'))
    assert small['version'] == 1 and small['userScripts']
