# Small world for the planner's tests (issue 11): a dead-end spur pointing at the goal, and a
# textured detour leaving sideways from the start that the camera does not see from the spur.
#   start (1.5, 2.0), yaw 0 deg; goal (7.5, 2.0): 6 m along +x.
#   gravel start area x 0.5..2.5, y 0.8..3.2; brick spur y 1.4..2.6 from x 2.5 to 4.0 (it ends
#   2.5 m short of the goal area, gravel x 6.5..8.5, y 0.8..3.2); wood detour: up from the start
#   area (x 0.9..2.1 to y 4.9), east along y 4.1..4.9 (2.1 m north of the spur's line: beyond
#   the 1.73 m the camera sees across at 1 m), down into the goal area (x 6.9..8.1).
#   Flown by the paper's method the spur is a dead end: at its end every feature in view lies
#   behind or beside the vehicle.
name: test_spur_detour
seed: 19
floor:
  size_m: [9.0, 6.0]
  resolution: 0.005
  origin: [0.0, 0.0]
  base: {gray: 150, texture: 1.5, scale_m: 0.25}
  patches:
    - {texture: gravel, rect: [0.5, 0.8, 2.5, 3.2]}
    - {texture: brick, rect: [2.5, 1.4, 4.0, 2.6]}
    - {texture: gravel, rect: [6.5, 0.8, 8.5, 3.2]}
    - {texture: wood, rect: [0.9, 3.2, 2.1, 4.9]}
    - {texture: wood, rect: [0.9, 4.1, 8.1, 4.9]}
    - {texture: wood, rect: [6.9, 3.2, 8.1, 4.9]}
start: [1.5, 2.0, 0.0]
goal: [7.5, 2.0]
