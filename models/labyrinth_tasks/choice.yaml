# A temporal-logic task on the discrete labyrinth (README, "Temporal-logic tasks").
# A choice between two rooms: pass the lower lava room's exit door or the bottom of the
# middle room, then reach the goal.
# Conditions, subsystems and success probabilities are those of models/labyrinth.yaml (the
# paper's second Table 1 situation).
version: 1
name: labyrinth_choice
initial: [1, 1, 0]
task: 'F ((lava_exit_door | middle_bottom) & F goal)'
threshold: 0.8
conditions:
  start: [[1, 1, 0]]                    # initial state in the start room
  start_south_door: [[3, 5, 0]]         # south door of the start room
  start_east_door: [[5, 2, 1]]          # east door of the start room
  middle_door: [[10, 5, 1]]             # top door of the middle room, facing south
  right_door: [[14, 5, 1]]              # top door of the right room
  lava_lower_door: [[5, 10, 1]]         # door between the two lava rooms
  lava_exit_door: [[3, 15, 1]]          # bottom door of the lower lava room
  middle_bottom: [[10, 13, 1]]          # bottom of the middle room
  middle_door_north: [[10, 5, 3]]       # top door of the middle room, facing north
  right_exit_door: [[16, 15, 1]]        # bottom door of the right room
  corridor: [[10, 17, 2]]               # bottom corridor, middle
  goal: [[1, 18, 0], [1, 18, 1], [1, 18, 2], [1, 18, 3]]   # the goal cell, any direction
subsystems:
  c0:
    entry: start
    exit: start_south_door
    horizon: 100
    success_prob: 0.95
  c1:
    entry: start
    exit: start_east_door
    horizon: 100
    success_prob: 0.99
  c2:
    entry: start_east_door
    exit: middle_door
    horizon: 100
    success_prob: 0.0
  c3:
    entry: start_east_door
    exit: right_door
    horizon: 100
    success_prob: 0.99
  c4:
    entry: start_south_door
    exit: lava_lower_door
    horizon: 100
    success_prob: 0.88
  c5:
    entry: lava_lower_door
    exit: lava_exit_door
    horizon: 100
    success_prob: 1.0
  c6:
    entry: middle_door
    exit: middle_bottom
    horizon: 100
    success_prob: 0.0
  c7:
    entry: middle_bottom
    exit: middle_door_north
    horizon: 100
    success_prob: 0.0
  c8:
    entry: right_door
    exit: right_exit_door
    horizon: 100
    success_prob: 0.99
  c9:
    entry: lava_exit_door
    exit: goal
    horizon: 100
    success_prob: 1.0
  c10:
    entry: right_exit_door
    exit: corridor
    horizon: 100
    success_prob: 0.99
  c11:
    entry: corridor
    exit: goal
    horizon: 100
    success_prob: 0.99
