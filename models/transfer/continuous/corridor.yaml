# Task transfer on the continuous labyrinth, new target: stop in the bottom corridor's middle cell
# (10, 17) instead of the goal. Every subsystem comes from the library maze.yaml, exported from a
# trained run of models/continuous_labyrinth.yaml (hlm-train export RUN --rollouts 300), policies
# only. Threshold 0.8: the library's fresh counts put this route at about 0.89, and a run's
# end-to-end certificate from 300 composed rollouts needs room below the measured rate.
version: 1
name: continuous_corridor
state: [x, y, vx, vy]
library:
  maze: maze.yaml
initial: [1.5, 1.5, 0.0, 0.0]
target: corridor
threshold: 0.8
conditions:
  corridor:            # equal by value to the library's condition of that name
    region:
      - {ball: [x, y], center: [10.5, 17.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
subsystems:
  c1: {from: maze}
  c3: {from: maze}
  c8: {from: maze}
  c10: {from: maze}
