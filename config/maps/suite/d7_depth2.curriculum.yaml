# Curriculum for d7_depth2.txt, written by prospective-worlds: the stages
# core.curriculum.derive_stages derives from the map (what `stages: from_map`
# gives), with the advance rule and stage defaults of derived.yaml.
# Doors are named by their map digit; edit freely.
name: d7_depth2
episodes: 2300  # derived.yaml: auto
advance:
  window: 30
  success_rate: 0.95
  max_improvement: 0.05
  max_spread: 0.5
  budget_share: 2.0
defaults:
  min_episodes: 60
  max_episodes: 1500
stages:
  - {name: all_open, closed: [], buttons_live: false, require_event: general_policy_acquired}
  - {name: close_door_2, closed: [2]}  # depth 0, +10 optimal steps
  - {name: close_door_5, closed: [5]}  # depth 0, +10 optimal steps
  - {name: close_door_6, closed: [6]}  # depth 0, +30 optimal steps
  - {name: close_door_7, closed: [7]}  # depth 0, +14 optimal steps
  - {name: close_doors_6_1, closed: [6, 1]}  # depth 1, +26 optimal steps
  - {name: close_doors_1_6_3, closed: [1, 6, 3]}  # depth 2, +4 optimal steps
  - {name: close_door_4, closed: [4]}  # never lengthens the optimum
  - {name: random, p_closed: 0.5}
