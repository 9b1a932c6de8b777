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
repair:                   # prospective repair (Algorithm 1); see RepairConfig for each field
  probe_after: 30         # after 30 successes in a row in the first context, every
  probe_every: 20         #   20th episode runs pi greedily without learning (P7)
  failure_factor: 3.0     # failure = more than 3x the schema's recent mean steps (SPEC P8)
  repeated_failures: 3    # consecutive failures before a repair starts (step 3)
  baseline_window: 50     # recent successes that set that mean
  snapshot: 50            # successes of the first context kept in D
  success_memory: 100     # later successes kept in D
  coverage: 0.5           # a cell enters D when visited in half of the failures
  success_coverage: 0.1   #   and in 10% of the successes
  tree_max_depth: 3       # the C4.5-style tree (entropy criterion), step 4
  max_candidates: 8       # most candidate triggers (states where g rejects) tried, steps 6-8
  rounds: 5               # learning episodes per candidate, nearest the failure first
  measure_last: 2         # last sub-episodes that measure a candidate's cost (P2)
  patience: 2             # stop widening the search after this many candidates no better
  subgoal_reward: 1.0     # R' on restoring the watched percept (step 5, P1)
  replay_sweeps: 3        # replay each successful pi_g sub-episode backwards 3 times
  replay_alpha: 1.0       #   at this learning rate (a deviation from the paper; see README)
  max_repair_episodes: 120  # most episodes one repair (steps 6-8) may take
