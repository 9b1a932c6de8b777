"""Bags: the project's runs recorded as MCAP files in the rosbag2 layout, read without ROS.

- ``writer``: the rosbag2-layout MCAP writer (profile ``ros2``, CDR messages, ``ros2msg``
  schemas with the full definition text, ``offered_qos_profiles`` per channel, a ``rosbag2``
  metadata record). The ``recorder`` node and the tests write with it.
- ``reader``: reads a bag with the ``mcap`` and ``mcap_ros2`` packages only (no ROS runtime),
  also a truncated one up to its last complete chunk; every problem is a ``BagError``.
- ``analyze``: ``prospective-analyze BAG...``, the summary and learning curve of recorded runs.
- ``player``: ``bag_player``, which republishes a bag onto its topics (an rclpy node).

``writer``, ``reader`` and ``analyze`` never import rclpy.
"""

from __future__ import annotations

# The project's topics (relative names, as the nodes declare them) and their types, in the
# order of the README table. The recorder records these; the analyzer reads the JSON ones.
PROJECT_TOPICS: dict[str, str] = {
    'observation': 'std_msgs/msg/Float64MultiArray',
    'action': 'std_msgs/msg/Int32MultiArray',
    'command': 'std_msgs/msg/Int32MultiArray',
    'episode_stats': 'std_msgs/msg/String',
    'learner_events': 'std_msgs/msg/String',
    'curriculum_status': 'std_msgs/msg/String',
    'map': 'nav_msgs/msg/OccupancyGrid',
    'world_markers': 'visualization_msgs/msg/MarkerArray',
    'policy_markers': 'visualization_msgs/msg/MarkerArray',
}


# The MCAP metadata record the recorder writes at the start of each file (run_id, part,
# started_ns, finished 'false') and again when it finishes it (finished 'true', finished_ns,
# lost, incompatible_qos: 'topic=count,...'); rosbag2 readers ignore it.
RECORDING_METADATA = 'prospective_repair_recording'


class BagError(Exception):
    """A bag cannot be written or read as asked; the text says what is wrong and where."""
