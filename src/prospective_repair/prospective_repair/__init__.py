"""Prospective repair of robot behaviour (Ou & Grupen) as a ROS 2 package.

``prospective_repair.core`` is the pure core (numpy, numba, scikit-learn; never rclpy);
``prospective_repair.cli`` holds the command lines; the ROS nodes are thin layers over the core.
"""
