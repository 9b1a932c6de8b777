# Curriculum for d8_depth2_loops.txt, written by prospective-worlds: the stages
# core.curriculum.derive_stages derives from the map (what `stages: from_map`
# gives), with the advance rule and stage defaults of derived.yaml.
# Doors are named by their map digit; edit freely.
name: d8_depth2_loops
episodes: 2600  # derived.yaml: auto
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
  - {name: close_door_1, closed: [1]}  # depth 0, +4 optimal steps
  - {name: close_door_4, closed: [4]}  # depth 0, +4 optimal steps
  - {name: close_door_5, closed: [5]}  # depth 0, +4 optimal steps
  - {name: close_door_7, closed: [7]}  # depth 0, +12 optimal steps
  - {name: close_door_8, closed: [8]}  # depth 0, +10 optimal steps
  - {name: close_doors_7_3, closed: [7, 3]}  # depth 1, +46 optimal steps
  - {name: close_doors_3_7_6, closed: [3, 7, 6]}  # depth 2, +4 optimal steps
  - {name: close_door_2, closed: [2]}  # never lengthens the optimum
  - {name: random, p_closed: 0.5}
