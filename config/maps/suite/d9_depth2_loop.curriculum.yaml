# Curriculum for d9_depth2_loop.txt, written by prospective-worlds: the stages
# core.curriculum.derive_stages derives from the map (what `stages: from_map`
# gives), with the advance rule and stage defaults of derived.yaml.
# Doors are named by their map digit; edit freely.
name: d9_depth2_loop
episodes: 2900  # derived.yaml: auto
advance:
  window: 30
  success_rate: 0.95
  max_improvement: 0.05
  max_spread: 0.5
defaults:
  min_episodes: 60
  max_episodes: 1500
stages:
  - {name: all_open, closed: [], buttons_live: false, require_event: general_policy_acquired}
  - {name: close_door_2, closed: [2]}  # depth 0, +4 optimal steps
  - {name: close_door_4, closed: [4]}  # depth 0, +4 optimal steps
  - {name: close_door_5, closed: [5]}  # depth 0, +8 optimal steps
  - {name: close_door_6, closed: [6]}  # depth 0, +4 optimal steps
  - {name: close_door_8, closed: [8]}  # depth 0, +18 optimal steps
  - {name: close_door_9, closed: [9]}  # depth 0, +22 optimal steps
  - {name: close_doors_9_3, closed: [9, 3]}  # depth 1, +62 optimal steps
  - {name: close_doors_3_9_7, closed: [3, 9, 7]}  # depth 2, +4 optimal steps
  - {name: close_door_1, closed: [1]}  # never lengthens the optimum
  - {name: random, p_closed: 0.5}
