# A key-and-door gridworld of one's own (examples/keydoor.py; README, "Your own environment"):
# 6 x 5 cells, states [x, y, key], slip 0.1, lava at (1, 2), a door at (3, 2) that opens with
# the key picked up at (0, 4). Train it with
#   hlm-train models/keydoor.yaml --env examples/keydoor.py:adapter --out runs/keydoor
#
# Finite-horizon value iteration on the adapter's MDP (tests/test_keydoor.py repeats it): the best
# any policy does within each horizon is
#   fetch_key  start -> key     17 steps  0.96315
#   to_door    key -> door       8 steps  0.95342
#   to_goal    door -> goal      7 steps  0.98716
#   dead_end   start -> corner   6 steps  0.99689  (no subsystem starts at the corner)
# so no policies composed along the route beat 0.90648: the threshold 0.9 needs every subsystem
# of the route close to its optimum. No success figures: ICRL measures its own.
version: 1
name: keydoor
initial: [0, 0, 0]
target: goal
threshold: 0.9
conditions:
  start: [[0, 0, 0]]
  key: [[0, 4, 1]]
  door: [[3, 2, 1]]
  goal: [[5, 0, 1]]
  corner: [[2, 0, 0]]
subsystems:
  fetch_key: {entry: start, exit: key, horizon: 17}
  to_door: {entry: key, exit: door, horizon: 8}
  to_goal: {entry: door, exit: goal, horizon: 7}
  dead_end: {entry: start, exit: corner, horizon: 6}
