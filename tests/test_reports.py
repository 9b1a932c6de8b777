"""``nodes/reports.py``: the learning curve's points, and bad episode statistics."""

from __future__ import annotations

import pytest

from prospective_repair.nodes.messages import BadMessage
from prospective_repair.nodes.reports import learning_curve_point


def test_learning_curve_points_and_bad_episode_stats():
    p = learning_curve_point({'episode': 4, 'reward': 0.5, 'steps': 50, 'success': True,
                              'stage': 1, 'stage_name': 'close_door_1', 'wall_s': 0.1})
    assert p == {'episode': 4, 'reward': 0.5, 'steps': 50, 'success': True, 'stage': 1,
                 'stage_name': 'close_door_1'}
    assert learning_curve_point({'episode': 0, 'reward': -1, 'steps': 9, 'success': False,
                                 'stage': 2})['stage_name'] == '2'
    for bad in ({'episode': 1}, {'episode': 'x', 'reward': 0, 'steps': 1, 'success': True,
                                 'stage': 0}):
        with pytest.raises(BadMessage, match='episode_stats without a usable'):
            learning_curve_point(bad)
