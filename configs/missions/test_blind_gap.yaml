# Mission for worlds/test_blind_gap.yaml (world start [1.5, 1.7, 0.0]): fly to the world's goal.
name: test_blind_gap
altitude_m: 1.0          # ours: hover height; the worlds are designed for a 1 m view (+-1.15 m along x, +-1.73 m across)
speed_mps: 0.4           # ours: cruise speed
arrival_radius_m: 0.15   # paper: arrival within 0.15 m
waypoints:
  - [7.0, 1.7]
