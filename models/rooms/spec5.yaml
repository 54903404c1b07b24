# DiRL's 16-rooms benchmark (Jothimurugan et al., NeurIPS 2021; docs/rooms.md):
# spec 5 on env 3 (rooms: every door open).
# Spec 5: spec 4, then reach (1,1) or (0,3), then reach (0,1).
# State (y, x, crashed): y the rooms' row direction, x their column direction; room (r, c) is
# [10r, 10r+8] x [10c, 10c+8]; crashed is 1 after a step into a wall (a failure). Every condition is
# a room's centre region, the 2 x 2 box [10r+3, 10r+5] x [10c+3, 10c+5], with crashed bounded to 0.
#
# Decomposition: DiRL's abstract graph, one subsystem per edge of the spec (a waypoint room's centre
# to the next one's, through one room or none between them), named s<from>_<to>. A "reach" is an
# HLM state (the centre is an exit set); an "avoid" centre lies on no subsystem's entry or exit, so
# the HLM cannot see it: the subsystems of its until-phase carry it as avoid:, and the formula
# names it as well (an atom no HLM state satisfies, true throughout at the HLM level).
# Horizons: at most 1 unit per step; 15 steps for a neighbouring room (10 units centre to centre),
# 25 for two rooms (20 units), 30 for a two-room way that bends around an avoided centre; the
# longest route of spec 5 takes 30+25+15+15+25+30+25+15 = 180 steps, DiRL's horizon, so a composed
# run never outlasts DiRL's episode. No success figures: hlm-train measures its own (or pass
# --instantiate NAME=P to hlm-check).
version: 1
name: rooms_spec5
state: [y, x, crashed]
initial: [4.0, 4.0, 0.0]     # the centre of room (0, 0)
task: '(!centre_1_0 U (centre_2_0 & F(centre_2_2 & F((centre_2_1 | centre_3_2) & F(centre_3_1 & F((centre_1_1 | centre_3_3) & (!centre_2_3 U (centre_1_3 & F((centre_1_1 | centre_0_3) & F centre_0_1))))))))) | F(centre_0_2 & F(centre_2_2 & F((centre_2_1 | centre_3_2) & F(centre_3_1 & F((centre_1_1 | centre_3_3) & (!centre_2_3 U (centre_1_3 & F((centre_1_1 | centre_0_3) & F centre_0_1))))))))'
threshold: 0.9
conditions:
  centre_0_0:
    region:
      - {box: [y, x, crashed], low: [3, 3, 0], high: [5, 5, 0]}
  centre_0_1:
    region:
      - {box: [y, x, crashed], low: [3, 13, 0], high: [5, 15, 0]}
  centre_0_2:
    region:
      - {box: [y, x, crashed], low: [3, 23, 0], high: [5, 25, 0]}
  centre_0_3:
    region:
      - {box: [y, x, crashed], low: [3, 33, 0], high: [5, 35, 0]}
  centre_1_0:
    region:
      - {box: [y, x, crashed], low: [13, 3, 0], high: [15, 5, 0]}
  centre_1_1:
    region:
      - {box: [y, x, crashed], low: [13, 13, 0], high: [15, 15, 0]}
  centre_1_3:
    region:
      - {box: [y, x, crashed], low: [13, 33, 0], high: [15, 35, 0]}
  centre_2_0:
    region:
      - {box: [y, x, crashed], low: [23, 3, 0], high: [25, 5, 0]}
  centre_2_1:
    region:
      - {box: [y, x, crashed], low: [23, 13, 0], high: [25, 15, 0]}
  centre_2_2:
    region:
      - {box: [y, x, crashed], low: [23, 23, 0], high: [25, 25, 0]}
  centre_2_3:
    region:
      - {box: [y, x, crashed], low: [23, 33, 0], high: [25, 35, 0]}
  centre_3_1:
    region:
      - {box: [y, x, crashed], low: [33, 13, 0], high: [35, 15, 0]}
  centre_3_2:
    region:
      - {box: [y, x, crashed], low: [33, 23, 0], high: [35, 25, 0]}
  centre_3_3:
    region:
      - {box: [y, x, crashed], low: [33, 33, 0], high: [35, 35, 0]}
subsystems:
  s00_20: {entry: centre_0_0, exit: centre_2_0, horizon: 30, avoid: centre_1_0}   # (0, 0) -> (2, 0) (through (1, 0))
  s00_02: {entry: centre_0_0, exit: centre_0_2, horizon: 25}   # (0, 0) -> (0, 2) (through (0, 1))
  s20_22: {entry: centre_2_0, exit: centre_2_2, horizon: 25}   # (2, 0) -> (2, 2) (through (2, 1))
  s02_22: {entry: centre_0_2, exit: centre_2_2, horizon: 25}   # (0, 2) -> (2, 2) (through (1, 2))
  s22_21: {entry: centre_2_2, exit: centre_2_1, horizon: 15}   # (2, 2) -> (2, 1)
  s22_32: {entry: centre_2_2, exit: centre_3_2, horizon: 15}   # (2, 2) -> (3, 2)
  s21_31: {entry: centre_2_1, exit: centre_3_1, horizon: 15}   # (2, 1) -> (3, 1)
  s32_31: {entry: centre_3_2, exit: centre_3_1, horizon: 15}   # (3, 2) -> (3, 1)
  s31_11: {entry: centre_3_1, exit: centre_1_1, horizon: 25}   # (3, 1) -> (1, 1) (through (2, 1))
  s31_33: {entry: centre_3_1, exit: centre_3_3, horizon: 25}   # (3, 1) -> (3, 3) (through (3, 2))
  s11_13: {entry: centre_1_1, exit: centre_1_3, horizon: 25, avoid: centre_2_3}   # (1, 1) -> (1, 3) (through (1, 2))
  s33_13: {entry: centre_3_3, exit: centre_1_3, horizon: 30, avoid: centre_2_3}   # (3, 3) -> (1, 3) (through (2, 3))
  s13_11: {entry: centre_1_3, exit: centre_1_1, horizon: 25}   # (1, 3) -> (1, 1) (through (1, 2))
  s13_03: {entry: centre_1_3, exit: centre_0_3, horizon: 15}   # (1, 3) -> (0, 3)
  s11_01: {entry: centre_1_1, exit: centre_0_1, horizon: 15}   # (1, 1) -> (0, 1)
  s03_01: {entry: centre_0_3, exit: centre_0_1, horizon: 25}   # (0, 3) -> (0, 1) (through (0, 2))
