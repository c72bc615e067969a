# Mission for worlds/test_gap_detour.yaml (world start [1.5, 1.8, 0.0]) with a tight geofence:
# the fault tests that end a flight (tests/test_faults.py: a gust pushes it out of the fence,
# the motion capture pauses, the battery runs low).
name: test_fence
altitude_m: 0.6          # ours: low, so take-off and landing are short
speed_mps: 0.4           # ours
arrival_radius_m: 0.15   # paper: arrival within 0.15 m
waypoints:
  - [1.6, 4.6]
geofence: [0.5, 0.8, 2.5, 5.3]   # ours: 1 m east of the path: a 1.5 m/s gust east leaves it within a second
