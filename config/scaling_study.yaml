# The scaling study: does prospective repair scale where flat learning cannot?
# Run it with launch_scripts/scaling_study.sh (prospective-sweep, then prospective-sweep-report).
# Paths are read from this file's folder. See the README's "Scaling study" section.
name: scaling
seed: 0
trials: 20                      # per map and method
methods: [prospective, flat-full, flat-paper]
episodes:                       # prospective: the derived curriculum's budget (2,000 episodes up
  flat-full: 200000             #   to 6 doors, 300 more per further door); flat-full a large
  flat-paper: 30000             #   budget; flat-paper the paper's 30,000
overrides:
  # The final evaluation's epsilon-greedy half: 2 episodes per door configuration instead of 10
  # (a 9-door map has 512 configurations; the study reads the greedy half).
  evaluation: {episodes_per_config: 2}
maps:
  # The committed suite of generated worlds: 1 to 9 doors, 2 or 3 worlds per count, nesting
  # depth 0 to 2 (config/maps/suite/README.md describes each).
  - maps/suite/*.txt
