# The labyrinth with rollout counts per entry state instead of point estimates:
# the safe route's subsystems (c1, c3, c8, c10, c11) were evaluated with 2,000
# rollouts each, the rest with the paper's 300. `hlm-check --confidence 0.99`
# turns them into per-subsystem lower confidence bounds (alpha split over the
# subsystems a route could use) and a certified bound on the task.
version: 1
name: labyrinth_rollouts
threshold: 0.95
initial: [1, 1, 0]
target: goal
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
    rollouts: [{state: [1, 1, 0], successes: 285, trials: 300}]
  c1:
    entry: start
    exit: start_east_door
    horizon: 100
    rollouts: [{state: [1, 1, 0], successes: 1998, trials: 2000}]
  c2:
    entry: start_east_door
    exit: middle_door
    horizon: 100
    rollouts: [{state: [5, 2, 1], successes: 0, trials: 300}]
  c3:
    entry: start_east_door
    exit: right_door
    horizon: 100
    rollouts: [{state: [5, 2, 1], successes: 1997, trials: 2000}]
  c4:
    entry: start_south_door
    exit: lava_lower_door
    horizon: 100
    rollouts: [{state: [3, 5, 0], successes: 264, trials: 300}]
  c5:
    entry: lava_lower_door
    exit: lava_exit_door
    horizon: 100
    rollouts: [{state: [5, 10, 1], successes: 300, trials: 300}]
  c6:
    entry: middle_door
    exit: middle_bottom
    horizon: 100
    rollouts: [{state: [10, 5, 1], successes: 0, trials: 300}]
  c7:
    entry: middle_bottom
    exit: middle_door_north
    horizon: 100
    rollouts: [{state: [10, 13, 1], successes: 0, trials: 300}]
  c8:
    entry: right_door
    exit: right_exit_door
    horizon: 100
    rollouts: [{state: [14, 5, 1], successes: 1999, trials: 2000}]
  c9:
    entry: lava_exit_door
    exit: goal
    horizon: 100
    rollouts: [{state: [3, 15, 1], successes: 300, trials: 300}]
  c10:
    entry: right_exit_door
    exit: corridor
    horizon: 100
    rollouts: [{state: [16, 15, 1], successes: 1998, trials: 2000}]
  c11:
    entry: corridor
    exit: goal
    horizon: 100
    rollouts: [{state: [10, 17, 2], successes: 1996, trials: 2000}]
