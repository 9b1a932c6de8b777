"""The Foxglove view's parameters (``foxglove_view --help``, README *Live view in Foxglove*),
its name and description: the one definition ``foxglove_view`` declares.
"""

from __future__ import annotations

from .cpus import CPUS_PARAM
from .params import Param

NODE_NAME = 'foxglove_view'
DESCRIPTION = ('A Foxglove WebSocket server that streams the map, the world and policy '
               'markers, the observations (rate-limited), the curriculum status and the '
               'learning curve of a running stack.')

PARAMS = [
    Param('host', '127.0.0.1', "address the WebSocket server listens on ('0.0.0.0' = every "
          'interface; the default keeps it on this machine)'),
    Param('port', 8765, 'TCP port of the WebSocket server (0 = any free port, logged)', 0,
          65535),
    Param('observation_rate', 30.0, 'observations forwarded per second at most (0 = none); '
          "the simulator's observation_sample_rate (10) bounds them first", 0.0, 1000.0,
          read_only=False),
    Param('observation_topic', 'observation_sampled',
          "percepts in (Float64MultiArray): the simulator's sampled copy, so that the viewer "
          'is no reader of the lock step; it is streamed as observation_channel'),
    Param('observation_channel', 'observation',
          'Foxglove channel of the observations (the name they have in a bag)'),
    Param('map_topic', 'map', 'the map in (OccupancyGrid, latched)'),
    Param('markers_topic', 'world_markers', 'doors, buttons, robot in (MarkerArray, latched)'),
    Param('policy_topic', 'policy_markers', 'pi and contingencies in (MarkerArray, latched)'),
    Param('status_topic', 'curriculum_status', 'current stage in (String, JSON, latched)'),
    Param('stats_topic', 'episode_stats', 'per-episode statistics in (String, JSON)'),
    Param('learning_curve_channel', 'learning_curve',
          'Foxglove channel of the per-episode learning curve (JSON); relative names are '
          'resolved like ROS topics (namespace)'),
    CPUS_PARAM,
]


def all_params() -> list[Param]:
    return list(PARAMS)
