# Gymnasium's FrozenLake-v1, 4x4, slippery (README, "Your own environment"; examples/frozen_lake.py).
# States are FrozenLake's, 0..15 row by row; an action moves in its direction or at right angles to
# it, each with probability 1/3 (into an edge: no move); the holes 5, 7, 11 and 12 are failures.
#
#    0 S  1 F  2 F  3 F      route: a down the left edge to 8,
#    4 F  5 H  6 F  7 H             b round the hole 12 to 14,
#    8 F  9 F 10 F 11 H             c into the goal 15
#   12 H 13 F 14 F 15 G
#
# Finite-horizon value iteration on the MDP (env.unwrapped.P; tests/test_own_env.py repeats it):
#   a: 0 -> 8 within 30 steps     at most 0.9803 (a stationary policy attains it)
#   b: 8 -> 14 within 100 steps   at most 0.8457 (stationary: >= 0.8437)
#   c: 14 -> 15 within 100 steps  at most 0.9240 (stationary: >= 0.9231)
# so no policies composed along the route beat 0.7660 (stationary ones, as PPO learns: >= 0.7635);
# for comparison, straight from 0 to 15 within the same 230 steps: at most 0.8203. The threshold
# 0.6 is reachable and leaves PPO's policies room (about 0.8 on b and on c suffice).
# No success figures: ICRL measures its own.
version: 1
name: frozen_lake
initial: 0
target: goal
threshold: 0.6
conditions:
  start: [0]
  left: [8]
  bottom: [14]
  goal: [15]
subsystems:
  a:
    entry: start
    exit: left
    horizon: 30
  b:
    entry: left
    exit: bottom
    horizon: 100
  c:
    entry: bottom
    exit: goal
    horizon: 100
