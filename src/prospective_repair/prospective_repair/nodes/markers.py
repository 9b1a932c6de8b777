"""The map frame of the markers (1 m cells, row 0 of the map's text at the top) and their
colours: what gridworld_sim's world markers and the learner's policy markers share.
"""

from __future__ import annotations

from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA

def cell_point(x: float, y: float, height: int, z: float = 0.0) -> Point:
    """The centre of cell (x, y) in the map frame: 1 m cells, row 0 of the text at the top."""
    return Point(x=float(x) + 0.5, y=float(height - 1 - y) + 0.5, z=z)


def color(r: float, g: float, b: float, a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=r, g=g, b=b, a=a)
