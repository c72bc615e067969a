# Small world for the planner's tests (issue 11): no textured route to the goal. A plain gap
# 2.5 m wide runs across the whole floor, which is narrow enough (3.4 m) that the camera sees
# it from side to side (+-1.73 m across at 1 m): there is nothing to explore, only to cross.
#   start (1.5, 1.7), yaw 0 deg; goal (7.0, 1.7): 5.5 m along +x.
#   gravel x 0..3.0 and x 5.5..8.5 (full width); plain in between. Flown straight, no texture
#   is in view for x ~4.1..4.4 (the camera sees ~1.15 m ahead and behind at 1 m).
name: test_blind_gap
seed: 20
floor:
  size_m: [8.5, 3.4]
  resolution: 0.005
  origin: [0.0, 0.0]
  base: {gray: 150, texture: 1.5, scale_m: 0.25}
  patches:
    - {texture: gravel, rect: [0.0, 0.0, 3.0, 3.4]}
    - {texture: gravel, rect: [5.5, 0.0, 8.5, 3.4]}
start: [1.5, 1.7, 0.0]
goal: [7.0, 1.7]
