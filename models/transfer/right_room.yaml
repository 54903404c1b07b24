# Task transfer, new initial room: start inside the right room at (16, 12) facing south, and reach
# the goal. One new subsystem, d2, goes to the room's bottom door; from there the trained
# labyrinth run's c10 and c11 (lab.yaml) take over.
version: 1
name: right_room
library:
  lab: lab.yaml
initial: [16, 12, 1]
target: goal
threshold: 0.95
conditions:
  right_room: [[16, 12, 1]]
  right_exit_door: [[16, 15, 1]]   # equal by value to the library's condition of that name
  goal: [[1, 18, 0], [1, 18, 1], [1, 18, 2], [1, 18, 3]]
subsystems:
  d2:
    entry: right_room
    exit: right_exit_door
    horizon: 100
  c10: {from: lab}
  c11: {from: lab}
