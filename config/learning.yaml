# Learning parameters shared by every method (the paper's values unless noted).
# Loaded into prospective_repair.core.config.LearningConfig; unknown keys are refused.
world:
  step_cap: 2000          # an episode that reaches this many steps ends as a failure (SPEC P6)
  step_reward: -0.01      # paper: -0.01 per action
  goal_reward: 1.0        # paper: +1 on reaching the goal
  indicators_per_cell: 3  # paper: 3 door-status bits per cell
q_learning:
  gamma: 1.0              # paper
  alpha: 0.1              # paper
  epsilon: 0.1            # paper
  q_init_scale: 1.0e-4    # "initialised randomly with small values": uniform in [0, 1e-4)
evaluation:
  epsilon: 0.1            # the epsilon-greedy half of the final evaluation
  episodes_per_config: 10 # epsilon-greedy episodes per door configuration (greedy runs once)
