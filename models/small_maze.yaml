# The fast continuous scenario (tests/test_continuous.py; README, "Continuous labyrinth"): a ball
# rolled by planar forces of magnitude at most 1 (hlm-train --env
# point-maze:models/small_maze_map.txt) along a 4 m corridor. Coordinates are metres in the
# map's frame (origin at the map's top-left corner, x right, y down; the cell in column i, row j
# spans [i, i+1] x [j, j+1]). Every condition is the paper's: within 0.5 m of a point and at
# most 0.5 m/s.
#
# Two routes to the east end: 'dash' in one go, with a horizon of 50 steps (0.5 s), too short
# for any policy (3 m from rest back to rest at no more than 5 m/s per axis and 24 m/s^2 takes
# about 0.8 s), or 'c0' then 'c1', 1.5 m each with 300 steps. The synthesis first asks the single subsystem for
# 0.9; once its training stalls (--plateau) it is capped and the run switches to the two legs.
version: 1
name: small_maze
state: [x, y, vx, vy]
initial: [1.5, 1.5, 0.0, 0.0]
target: east
threshold: 0.9
conditions:
  start:
    region:
      - {ball: [x, y], center: [1.5, 1.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  middle:
    region:
      - {ball: [x, y], center: [3.0, 1.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  east:
    region:
      - {ball: [x, y], center: [4.5, 1.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
subsystems:
  dash: {entry: start, exit: east, horizon: 50}
  c0: {entry: start, exit: middle, horizon: 300}
  c1: {entry: middle, exit: east, horizon: 300}
