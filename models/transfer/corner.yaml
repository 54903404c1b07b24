# Task transfer, new target: the bottom-right corner (18, 18) of the bottom corridor. The way to
# the right room's bottom door comes from the trained labyrinth run's library (lab.yaml); one new
# subsystem, d1, goes from that door to the corner.
version: 1
name: corner
library:
  lab: lab.yaml
initial: [1, 1, 0]
target: corner
threshold: 0.95
conditions:
  corner: [[18, 18, 0], [18, 18, 1], [18, 18, 2], [18, 18, 3]]   # the corner cell, any direction
subsystems:
  c1: {from: lab}
  c3: {from: lab}
  c8: {from: lab}                # its exit is the library's right_exit_door, (16, 15) facing south
  d1:
    entry: right_exit_door       # the library's condition, by name: it is in the model once c8 is
    exit: corner
    horizon: 100
