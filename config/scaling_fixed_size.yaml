# The scaling study at one map size: does prospective repair's cost grow with the doors, or with
# the map? The suite's maps grow with their doors (16x10 at 1 door, 30x24 at 9), so its growth
# per door mixes the two. Here every world is 28x18 with 10 rooms, and only the doors change:
# 1 to 9 doors, nesting depth 0 (every door cuts the all-open path), buttons off the path,
# 3 worlds per count (the generator's seeds 1-3). Run it with
#   launch_scripts/scaling_study.sh --sweep config/scaling_fixed_size.yaml --out results/scaling_fixed
# (the README's "The scaling study at one map size").
name: scaling_fixed_size
seed: 0
trials: {prospective: 20, flat-full: 5}   # flat-full's cells cost 10-60 s each at 7-9 doors
methods: [prospective, flat-full]
episodes:
  flat-full: 200000
overrides:
  evaluation: {episodes_per_config: 2}
maps:
  - {name: f1, seeds: [1, 2, 3], generate: {width: 28, height: 18, rooms: 10, doors: 1}}
  - {name: f2, seeds: [1, 2, 3], generate: {width: 28, height: 18, rooms: 10, doors: 2}}
  - {name: f3, seeds: [1, 2, 3], generate: {width: 28, height: 18, rooms: 10, doors: 3}}
  - {name: f4, seeds: [1, 2, 3], generate: {width: 28, height: 18, rooms: 10, doors: 4}}
  - {name: f5, seeds: [1, 2, 3], generate: {width: 28, height: 18, rooms: 10, doors: 5}}
  - {name: f6, seeds: [1, 2, 3], generate: {width: 28, height: 18, rooms: 10, doors: 6}}
  - {name: f7, seeds: [1, 2, 3], generate: {width: 28, height: 18, rooms: 10, doors: 7}}
  - {name: f8, seeds: [1, 2, 3], generate: {width: 28, height: 18, rooms: 10, doors: 8}}
  - {name: f9, seeds: [1, 2, 3], generate: {width: 28, height: 18, rooms: 10, doors: 9}}
