"""The pure core: world, learners, repair algorithm, curriculum, experiments.

It never imports rclpy.
"""
