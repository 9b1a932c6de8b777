# The recipe of the committed suite of generated worlds (config/maps/suite/). Regenerate with
#   prospective-worlds suite --out config/maps/suite
# Each entry is a file stem, a seed and the generator's parameters (prospective-worlds generate
# --help names them; `defaults` fills what an entry leaves out). The suite covers 1 to 9 doors
# (each at least twice), nesting depth 0, 1 and 2, buttons off the path (most maps), next to it
# and on it, parallel routes (loops) and doors in series; sizes stay moderate, since the learner is
# tabular and every map is trained many times in tests and benchmarks.
defaults: {loops: 0, buttons: off-path}
maps:
  # one door
  - {name: d1_side_room, seed: 101, width: 12, height: 8, rooms: 3, doors: 1}
  - {name: d1_near, seed: 102, width: 16, height: 10, rooms: 4, doors: 1, buttons: near-path}
  # two doors
  - {name: d2_series, seed: 201, width: 16, height: 10, rooms: 4, doors: 2}
  - {name: d2_nested, seed: 202, width: 18, height: 12, rooms: 5, doors: 2, depth: 1}
  - {name: d2_anywhere, seed: 203, width: 14, height: 10, rooms: 4, doors: 2, buttons: anywhere}
  # three doors
  - {name: d3_loop, seed: 301, width: 20, height: 12, rooms: 6, doors: 3, doors_on_path: 2, loops: 1}
  - {name: d3_nested_near, seed: 302, width: 20, height: 12, rooms: 6, doors: 3, depth: 1, buttons: near-path}
  - {name: d3_depth2, seed: 303, width: 20, height: 14, rooms: 6, doors: 3, depth: 2}
  # four doors
  - {name: d4_corridor, seed: 401, width: 24, height: 5, rooms: 5, doors: 4, buttons: near-path}
  - {name: d4_nested_loops, seed: 402, width: 22, height: 14, rooms: 7, doors: 4, depth: 1, doors_on_path: 2, loops: 2}
  - {name: d4_depth2_anywhere, seed: 403, width: 22, height: 14, rooms: 7, doors: 4, depth: 2, doors_on_path: 2, buttons: anywhere}
  # five doors
  - {name: d5_series, seed: 501, width: 24, height: 12, rooms: 7, doors: 5}
  - {name: d5_nested_loop, seed: 502, width: 24, height: 14, rooms: 8, doors: 5, depth: 1, doors_on_path: 3, loops: 1}
  - {name: d5_depth2, seed: 503, width: 24, height: 16, rooms: 8, doors: 5, depth: 2, doors_on_path: 2}
  # six doors
  - {name: d6_rooms, seed: 601, width: 30, height: 30, rooms: 9, doors: 6, doors_on_path: 4, loops: 1}
  - {name: d6_depth2_near, seed: 602, width: 26, height: 16, rooms: 9, doors: 6, depth: 2, doors_on_path: 3, buttons: near-path}
  - {name: d6_nested_anywhere, seed: 603, width: 24, height: 16, rooms: 9, doors: 6, depth: 1, doors_on_path: 4, loops: 2, buttons: anywhere}
  # seven doors
  - {name: d7_nested_loop, seed: 701, width: 26, height: 18, rooms: 10, doors: 7, depth: 1, doors_on_path: 5, loops: 1}
  - {name: d7_depth2, seed: 702, width: 28, height: 20, rooms: 11, doors: 7, depth: 2, doors_on_path: 4}
  # eight doors
  - {name: d8_depth2_loops, seed: 801, width: 28, height: 20, rooms: 12, doors: 8, depth: 2, doors_on_path: 5, loops: 2}
  - {name: d8_nested_near, seed: 802, width: 30, height: 20, rooms: 11, doors: 8, depth: 1, doors_on_path: 6, buttons: near-path}
  # nine doors
  - {name: d9_depth2_loop, seed: 901, width: 30, height: 24, rooms: 13, doors: 9, depth: 2, doors_on_path: 6, loops: 1}
  - {name: d9_nested, seed: 902, width: 30, height: 22, rooms: 12, doors: 9, depth: 1, doors_on_path: 7}
  - {name: d9_corridor, seed: 903, width: 32, height: 5, rooms: 10, doors: 9, buttons: near-path}
