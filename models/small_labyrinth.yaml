# The fast ICRL scenario: a 10 x 10 gridworld with the labyrinth's dynamics
# (learning.envs.gridworld.SMALL_LAYOUT; hlm-train --env small).
#
#   ##########     S start (1, 1), facing east      G goal (6, 8)
#   #S...#...#     route A (2 subsystems): a1 to the south door (2, 5),
#   #........#       a2 down the lava staircase and through the door (5, 7);
#   #....#...#       within a2's 20 steps no policy beats 0.8913, so A cannot
#   #....#...#       meet 0.95 however well PPO learns
#   ##.#####.#     route B (3 subsystems, safe): b1 to the east door (5, 2),
#   #L..L#...#       b2 across the top-right room to the door (8, 5),
#   #LL......#       b3 down and round to the goal
#   #LLLL#G..#
#   ##########
# No success figures: ICRL measures its own.
version: 1
name: small_labyrinth
initial: [1, 1, 0]
target: goal
threshold: 0.95
conditions:
  start: [[1, 1, 0]]
  south_door: [[2, 5, 1]]        # start room's south door, facing south (route A)
  east_door: [[5, 2, 0]]         # start room's east door, facing east (route B)
  right_door: [[8, 5, 1]]        # top-right room's south door, facing south (route B)
  goal: [[6, 8, 0], [6, 8, 1], [6, 8, 2], [6, 8, 3]]
subsystems:
  a1:
    entry: start
    exit: south_door
    horizon: 50
  a2:
    entry: south_door
    exit: goal
    horizon: 20
  b1:
    entry: start
    exit: east_door
    horizon: 50
  b2:
    entry: east_door
    exit: right_door
    horizon: 50
  b3:
    entry: right_door
    exit: goal
    horizon: 50
