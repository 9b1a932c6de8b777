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
  check_every: 10         # later, every 10th episode runs pi' greedily (a check), and
  check_failures: 2       #   2 failed checks of a policy in a row start its repair
  ablation_tests: 2       # a new contingency held back in 2 checks without harm is removed
  feature_strikes: 2      # a percept that armed 2 failed activations and no restore is dropped
  undo_handoffs: 2        # two contingencies that each took over 2 times right after the
                          #   other's restore in one activation undo each other: the newer goes
  failure_factor: 3.0     # an activation fails after 3x its policy's mean own steps (SPEC P8)
  failure_margin: 10.0    #   plus 10 steps (a few random moves cost as much on a short path)
  repeated_failures: 3    # a policy's repair starts (step 3) after 3 failures
  failure_window: 10      #   among its last 10 activations (a failure rate, SPEC P11)
  failure_memory: 30      # a policy's most recent failures kept for D
  baseline_window: 50     # recent successes that set that mean
  snapshot: 50            # successes of the first context kept in D
  success_memory: 100     # later successes kept in D
  coverage: 0.5           # a cell enters D when visited in half of the failures
  success_coverage: 0.1   #   and in 10% of the successes
  tree_max_depth: 3       # the C4.5-style tree (entropy criterion), step 4
  significance: 0.01      # g's split: one-sided Fisher test at 0.01 / (percepts that vary in D)
  candidate_agreement: 0.9  # a candidate trigger reads like g (the same door) on 90% of D
  rounds: 5               # most episodes pi_g is tried from one candidate trigger (steps 6-8)
  measure_last: 2         # greedy runs that measure a candidate's cost (P2)
  trigger_slack: 0.05     # keep a later trigger if it costs at most 5% more than the cheapest
  subgoal_reward: 1.0     # R' on restoring the watched percept (step 5, P1)
  button_cost: 0.03       # R' charged for a step onto another contingency's button (a deviation)
  known_visits: 10        # pi_g then retraces its steps to a cell 10 of its parent's successes passed
  replay_sweeps: 3        # replay each successful pi_g sub-episode backwards 3 times
  replay_alpha: 1.0       #   at this learning rate (a deviation from the paper; see README)
  max_repair_episodes: 120  # most episodes one repair (steps 6-8) may take
  refine_after: 20        # after 20 takeovers of a contingency, look for percepts earlier along
  refine_lookups: 3       #   its parent that predict them (at most 3 looks): an earlier trigger
