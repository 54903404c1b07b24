# A temporal-logic task on the continuous labyrinth (README, "Temporal-logic tasks"): reach the
# goal without passing the door between the two lava rooms. Conditions and subsystems are those of
# models/continuous_labyrinth.yaml; no success figures (ICRL measures its own).
version: 1
name: continuous_labyrinth_avoid
state: [x, y, vx, vy]
initial: [1.5, 1.5, 0.0, 0.0]
task: '!lava_lower_door U goal'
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
