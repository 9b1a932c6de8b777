# Curriculum for d2_anywhere.txt, written by prospective-worlds: the stages
# core.curriculum.derive_stages derives from the map (what `stages: from_map`
# gives), with the advance rule and stage defaults of derived.yaml.
# Doors are named by their map digit; edit freely.
name: d2_anywhere
episodes: 2000  # derived.yaml: auto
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
  - {name: close_door_1, closed: [1]}  # depth 0, +0 optimal steps
  - {name: close_door_2, closed: [2]}  # depth 0, +0 optimal steps
  - {name: random, p_closed: 0.5}
