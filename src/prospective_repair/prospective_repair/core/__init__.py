"""The pure core: world, learners, repair algorithm, curriculum, experiments. Never imports rclpy."""
