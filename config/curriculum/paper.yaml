# The paper's curriculum (SPEC section 3), for prospective_repair.core.curriculum.
# Doors are named by their map digit. A stage sets `closed` (doors closed at every episode start,
# or "all") or `p_closed` (each door closed with this probability), and `buttons_live`;
# `require_event` holds the stage until the learner has reported that event (here: a greedy
# probe of its general policy reached the goal, SPEC P7).
name: paper
episodes: 2000            # the run's episode budget; the last stage fills what is left
advance:                  # a stage has settled when, over its last two windows of episodes,
  window: 30              #   (episodes per window)
  success_rate: 0.95      #   the last window's success rate is at least this,
  max_improvement: 0.05   #   its mean steps dropped by at most this fraction from the window
  max_spread: 0.5         #   before, and the std of its steps is at most this times their mean
  budget_share: 2.0       # a stage that waits for no event ends anyway after this many times its
                          #   share of the budget left (episodes left / stages left, itself included)
defaults:
  min_episodes: 60        # never advance before this many episodes in a stage
  max_episodes: 1500      # advance anyway after this many (the per-stage cap)
stages:
  - {name: all_open, closed: [], buttons_live: false, require_event: general_policy_acquired}
  - {name: close_door_1, closed: [1]}
  - {name: close_door_2, closed: [2]}
  - {name: close_door_3, closed: [3]}
  - {name: close_door_4, closed: [4]}
  - {name: close_door_5, closed: [5]}
  - {name: close_door_6, closed: [6]}
  - {name: random, p_closed: 0.5}
