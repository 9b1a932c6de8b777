"""RViz/Foxglove markers: the map frame (1 m cells, row 0 of the map's text at the top) and
colours that gridworld_sim's world markers (``world_markers``) and the learner's policy
markers share, and the policy markers themselves. Nothing here names the world: the learner
imports it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from geometry_msgs.msg import Point
import numpy as np
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from ..core.gridmap import ACTION_DELTAS  # what the four actions mean, no map

if TYPE_CHECKING:
    from collections.abc import Iterable

    from builtin_interfaces.msg import Time

    from ..core.repair import ProspectiveLearner

def cell_point(x: float, y: float, height: int, z: float = 0.0) -> Point:
    """The centre of cell (x, y) in the map frame: 1 m cells, row 0 of the text at the top."""
    return Point(x=float(x) + 0.5, y=float(height - 1 - y) + 0.5, z=z)


def color(r: float, g: float, b: float, a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=r, g=g, b=b, a=a)


PALETTE = [(1.0, 0.5, 0.0), (0.0, 0.8, 1.0), (1.0, 0.0, 1.0), (0.6, 1.0, 0.0),
           (1.0, 1.0, 0.0), (0.5, 0.5, 1.0), (1.0, 0.3, 0.3), (0.3, 1.0, 0.6)]


def policy_markers(learner: ProspectiveLearner, visited: Iterable[int], width: int,
                   height: int, frame_id: str, stamp: Time) -> MarkerArray:
    """pi's greedy move in every visited cell (white lines from the centre), and for each
    contingency its zone (points) and trigger (a sphere), one colour per contingency: what
    the learner knows, drawn from its percepts only."""
    def base(ns: str, i: int, kind: int) -> Marker:
        m = Marker(ns=ns, id=i, type=kind, action=Marker.ADD)
        m.header.frame_id = frame_id
        m.header.stamp = stamp
        m.pose.orientation.w = 1.0
        return m

    lines = base('pi', 0, Marker.LINE_LIST)
    lines.scale.x = 0.08
    lines.color = color(1.0, 1.0, 1.0, 0.8)
    greedy = np.argmax(learner.pi, axis=1)
    for cell in sorted(visited):
        x, y = cell % width, cell // width
        dx, dy = ACTION_DELTAS[int(greedy[cell])]
        lines.points.append(cell_point(x, y, height, 0.2))
        lines.points.append(cell_point(x + 0.4 * dx, y + 0.4 * dy, height, 0.2))
    out = [lines]
    for c in learner.contingencies:
        if c.retired:  # removed (not needed, or undoing another): not in the schema
            continue
        rgb = PALETTE[c.index % len(PALETTE)]
        zone = base('contingency_zone', c.index, Marker.POINTS)
        zone.scale.x = zone.scale.y = 0.25
        zone.color = color(*rgb, 0.8)
        zone.points = [cell_point(cell % width, cell // width, height, 0.3)
                       for cell in sorted(c.zone)]
        trig = base('contingency_trigger', c.index, Marker.SPHERE)
        trig.pose.position = cell_point(c.trigger[0], c.trigger[1], height, 0.4)
        trig.scale.x = trig.scale.y = trig.scale.z = 0.6
        trig.color = color(*rgb, 1.0)
        out += [zone, trig]
    return MarkerArray(markers=out)
