# A textbook model with a cycle. Two rooms A and B joined by a corridor; each
# room has its own way to the goal. Hand-derived answer (tests/test_textbook.py):
#   V(B) = max(p_b_goal, p_b_to_a * V(A)) = max(0.5, 0.8 * V(A))
#   V(A) = max(p_a_goal, p_a_to_b * V(B)) = max(0.4, 0.9 * V(B))
# gives V(B) = 0.5 (going back to A can never beat 0.5) and V(A) = 0.45 via
# a_to_b then b_goal; the cycle a_to_b, b_to_a is never worth taking.
version: 1
name: two_rooms_cycle
initial: room_a
target: goal
threshold: 0.45
conditions:
  room_a: [room_a]
  room_b: [room_b]
  goal: [goal]
subsystems:
  a_to_b: {entry: room_a, exit: room_b, horizon: 20, success_prob: 0.9}
  b_to_a: {entry: room_b, exit: room_a, horizon: 20, success_prob: 0.8}
  a_goal: {entry: room_a, exit: goal, horizon: 50, success_prob: 0.4}
  b_goal: {entry: room_b, exit: goal, horizon: 30, success_prob: 0.5}
