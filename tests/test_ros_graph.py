"""``cli/ros_graph.py``: the picture of the ROS graph draws (the live view's test compares the
table with the graph of a running stack)."""

from __future__ import annotations

from prospective_repair.cli.ros_graph import draw

from conftest import REPO_ROOT


def test_the_graph_picture_draws(tmp_path):
    draw(tmp_path / 'graph.png')
    assert (tmp_path / 'graph.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert (REPO_ROOT / 'docs' / 'figures' / 'ros_graph.png').is_file()
