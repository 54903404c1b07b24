# A textbook model in which one subsystem's entry set spans two HLM states.
# "sweep" may start anywhere in the hall (west or east end); "shortcut" only at
# the west end. The HLM therefore has the classes {sweep, shortcut} (hall_west)
# and {sweep} (hall_east), and sweep is available in both.
#   from the start: enter_west (0.9) or enter_east (0.95)
#   V(hall_west) = max(sweep 0.6, shortcut 0.8 * V(stairs)) = max(0.6, 0.8*0.9) = 0.72
#   V(hall_east) = sweep 0.6
#   V(start) = max(0.9 * 0.72, 0.95 * 0.6) = max(0.648, 0.57) = 0.648
# Route: enter_west -> shortcut -> climb, probability 0.9 * 0.8 * 0.9 = 0.648.
version: 1
name: shared_entry
initial: [0, 0]
target: roof
conditions:
  start: [[0, 0]]
  hall_west: [[1, 0], [1, 1]]
  hall_east: [[5, 0]]
  stairs: [[3, 3]]
  roof: [[9, 9]]
subsystems:
  enter_west: {entry: start, exit: hall_west, horizon: 10, success_prob: 0.9}
  enter_east: {entry: start, exit: hall_east, horizon: 10, success_prob: 0.95}
  sweep: {entry: [hall_west, hall_east], exit: roof, horizon: 40, success_prob: 0.6}
  shortcut: {entry: hall_west, exit: stairs, horizon: 15, success_prob: 0.8}
  climb: {entry: stairs, exit: roof, horizon: 15, success_prob: 0.9}
