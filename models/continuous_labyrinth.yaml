# The continuous cross-labyrinth of Neary et al., "Verifiable and Compositional Reinforcement
# Learning Systems" (ICAPS 2022; docs/labyrinth.md, "Continuous version"): a ball pushed by
# planar forces through the 20 x 20 map of the discrete labyrinth. Coordinates are metres in the
# map's frame: top-left corner (0, 0), x to the right along the columns, y down along the rows;
# the cell in column i, row j spans [i, i+1] x [j, j+1], centre (i + 0.5, j + 0.5). The state is
# the position and the velocity.
#
# Every condition holds when the ball is within 0.5 m of a cell's centre and moves at no more
# than 0.5 m/s: a ball over [x, y] of radius 0.5 around the cell's centre and a ball over
# [vx, vy] of radius 0.5 around 0. The twelve subsystems are the discrete labyrinth's, between
# the same cells (the start cell (1, 1), the door cells, the goal cell (1, 18)). The discrete
# c7 ends facing north at the middle room's door, where no subsystem starts; a continuous
# condition has no direction, so c7 ends in c6's entry set and c6 <-> c7 is a real cycle here.
#
# Horizon: 600 steps (6 s) per subsystem. One MuJoCo step is 0.01 s; a hand PD controller
# (bench/hand_controller.py) needs at most 297 steps on the slowest subsystem (c3) and 264 on c8,
# so 600 is about twice the slowest, as 300 is for the start room's exits (at most 149 steps).
# No success figures yet: hlm-check needs them (train, or give success_prob / --instantiate NAME=P).
version: 1
name: continuous_labyrinth
state: [x, y, vx, vy]
initial: [1.5, 1.5, 0.0, 0.0]
target: goal
threshold: 0.95
conditions:
  start:               # the start cell, top-left room, cell (1, 1)
    region:
      - {ball: [x, y], center: [1.5, 1.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  start_south_door:    # south door of the start room, cell (3, 5)
    region:
      - {ball: [x, y], center: [3.5, 5.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  start_east_door:     # east door of the start room, cell (5, 2)
    region:
      - {ball: [x, y], center: [5.5, 2.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  middle_door:         # top door of the middle room (its only door), cell (10, 5)
    region:
      - {ball: [x, y], center: [10.5, 5.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  right_door:          # top door of the right room, cell (14, 5)
    region:
      - {ball: [x, y], center: [14.5, 5.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  lava_lower_door:     # door between the two lava rooms, cell (5, 10)
    region:
      - {ball: [x, y], center: [5.5, 10.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  lava_exit_door:      # bottom door of the lower lava room, cell (3, 15)
    region:
      - {ball: [x, y], center: [3.5, 15.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  middle_bottom:       # bottom of the middle room, cell (10, 13)
    region:
      - {ball: [x, y], center: [10.5, 13.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  right_exit_door:     # bottom door of the right room, cell (16, 15)
    region:
      - {ball: [x, y], center: [16.5, 15.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  corridor:            # bottom corridor, middle, cell (10, 17)
    region:
      - {ball: [x, y], center: [10.5, 17.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  goal:                # the goal cell, cell (1, 18)
    region:
      - {ball: [x, y], center: [1.5, 18.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
subsystems:
  c0: {entry: start, exit: start_south_door, horizon: 600}
  c1: {entry: start, exit: start_east_door, horizon: 600}
  c2: {entry: start_east_door, exit: middle_door, horizon: 600}
  c3: {entry: start_east_door, exit: right_door, horizon: 600}
  c4: {entry: start_south_door, exit: lava_lower_door, horizon: 600}
  c5: {entry: lava_lower_door, exit: lava_exit_door, horizon: 600}
  c6: {entry: middle_door, exit: middle_bottom, horizon: 600}
  c7: {entry: middle_bottom, exit: middle_door, horizon: 600}
  c8: {entry: right_door, exit: right_exit_door, horizon: 600}
  c9: {entry: lava_exit_door, exit: goal, horizon: 600}
  c10: {entry: right_exit_door, exit: corridor, horizon: 600}
  c11: {entry: corridor, exit: goal, horizon: 600}
