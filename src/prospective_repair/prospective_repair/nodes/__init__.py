"""The ROS 2 nodes: thin rclpy layers over the core (simulator, teacher, learner).

``common`` holds what they share: message layouts and their validation, QoS profiles, parameter
declaration, markers and the spin loop. Each node module has a Jazzy-style ``main``.
"""
