# Task transfer, new target: reach the bottom corridor (10, 17) facing west, instead of the goal.
# Every subsystem comes from the trained labyrinth run's library (lab.yaml, exported from a run of
# hlm-train models/labyrinth.yaml; see the README, "Reusing trained subsystems"): no training.
version: 1
name: corridor
library:
  lab: lab.yaml
initial: [1, 1, 0]
target: corridor
threshold: 0.95
conditions:
  corridor: [[10, 17, 2]]        # the library's corridor condition, by value
subsystems:
  c1: {from: lab}                # start room -> its east door
  c3: {from: lab}                # top corridor -> the right room's top door
  c8: {from: lab}                # across the right room -> its bottom door
  c10: {from: lab}               # bottom door -> the corridor
