# The curriculum a teacher derives from any map (the default when no curriculum is given).
# prospective_repair.core.curriculum.derive_stages builds the stages from the map:
#   1. all_open: every door open, buttons inert, until the learner reports its general policy
#      acquired (a greedy probe of pi reached the goal, SPEC P7);
#   2. one stage per door, in teaching order: first the doors that cut the all-open path, in the
#      order the path meets them (close_door_<k>); then each door that matters only once such a
#      door is closed too (it guards the way to that door's button: close_doors_<j>_<k> closes
#      both); doors that never lengthen the optimal episode (a dead-end room) last, alone;
#   3. random: every door closed with probability 0.5 (the task itself).
# On the paper map this gives exactly config/curriculum/paper.yaml's stages.
name: derived
episodes: auto            # 2000 for up to 6 doors, 300 more per further door
advance:                  # as paper.yaml: a stage has settled when, over its last two windows,
  window: 30              #   (episodes per window)
  success_rate: 0.95      #   the last window's success rate is at least this,
  max_improvement: 0.05   #   its mean steps dropped by at most this fraction from the window
  max_spread: 0.5         #   before, and the std of its steps is at most this times their mean
  budget_share: 2.0       # a stage that waits for no event ends anyway after this many times its
                          #   share of the budget left (episodes left / stages left, itself included)
defaults:
  min_episodes: 60        # never advance before this many episodes in a stage
  max_episodes: 1500      # advance anyway after this many (the per-stage cap)
stages: from_map
