"""What gridworld_sim shows of the world to RViz or Foxglove: the map as an ``OccupancyGrid``
and the doors, buttons, start, goal and robot as a ``MarkerArray``. These read the world's
hidden state (which doors are closed), so only the simulator imports this module.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from nav_msgs.msg import OccupancyGrid
from visualization_msgs.msg import Marker, MarkerArray

from .markers import cell_point, color
from ..core.gridmap import BUTTON_CHARS, GridMap

if TYPE_CHECKING:
    from builtin_interfaces.msg import Time

    from ..core.world import HiddenState


def occupancy_grid(g: GridMap, frame_id: str, stamp: Time) -> OccupancyGrid:
    """Walls 100, everything else 0, 1 m cells."""
    msg = OccupancyGrid()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    msg.info.resolution = 1.0
    msg.info.width, msg.info.height = g.width, g.height
    msg.info.origin.orientation.w = 1.0
    data = []
    for row in reversed(g.rows):  # row 0 of the grid is the bottom of the text
        data.extend(100 if ch == '#' else 0 for ch in row)
    msg.data = data
    return msg


def world_markers(g: GridMap, h: HiddenState, stage_name: str, frame_id: str,
                  stamp: Time) -> MarkerArray:
    """Doors (red closed, green open), buttons, start, goal, the robot and the stage, from the
    world's hidden state ``h``."""
    out = []

    def marker(ns: str, i: int, kind: int, cell: int, scale: tuple[float, float, float],
               rgba: tuple[float, ...], z: float = 0.0, text: str = '') -> Marker:
        m = Marker(ns=ns, id=i, type=kind, action=Marker.ADD, text=text)
        m.header.frame_id = frame_id
        m.header.stamp = stamp
        x, y = g.xy(cell)
        m.pose.position = cell_point(x, y, g.height, z)
        m.pose.orientation.w = 1.0
        m.scale.x, m.scale.y, m.scale.z = scale
        m.color = color(*rgba)
        out.append(m)
        return m

    for k, cell in enumerate(g.door_cells):
        closed = (h.closed_mask >> k) & 1
        marker('doors', k, Marker.CUBE, cell, (1.0, 1.0, 1.0 if closed else 0.1),
               (0.8, 0.1, 0.1, 0.9) if closed else (0.1, 0.8, 0.1, 0.5), 0.5 if closed else 0)
        marker('door_labels', k, Marker.TEXT_VIEW_FACING, cell, (0.0, 0.0, 0.6),
               (1.0, 1.0, 1.0, 1.0), 1.2, g.door_labels[k])
    for k, cell in enumerate(g.button_cells):
        marker('buttons', k, Marker.CYLINDER, cell, (0.6, 0.6, 0.2),
               (0.9, 0.7, 0.1, 1.0) if h.buttons_live else (0.5, 0.5, 0.5, 1.0), 0.1)
        label = BUTTON_CHARS['123456789'.index(g.door_labels[k])]
        marker('button_labels', k, Marker.TEXT_VIEW_FACING, cell, (0.0, 0.0, 0.6),
               (1.0, 1.0, 1.0, 1.0), 0.8, label)
    marker('start', 0, Marker.CUBE, g.start, (0.9, 0.9, 0.05), (0.2, 0.4, 1.0, 0.6))
    marker('goal', 0, Marker.CUBE, g.goal, (0.9, 0.9, 0.05), (1.0, 0.8, 0.0, 0.9))
    marker('robot', 0, Marker.SPHERE, h.cell, (0.7, 0.7, 0.7), (0.1, 0.3, 1.0, 1.0), 0.35)
    marker('status', 0, Marker.TEXT_VIEW_FACING, g.goal, (0.0, 0.0, 0.8),
           (1.0, 1.0, 1.0, 1.0), 2.0, f'stage {stage_name}  episode {h.episode}  step {h.step}')
    return MarkerArray(markers=out)
