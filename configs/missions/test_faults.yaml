# Mission for worlds/test_gap_detour.yaml (world start [1.5, 1.8, 0.0]) used by the fault tests
# (tests/test_faults.py): north over gravel, then east along the gravel north of the plain gap,
# long enough (~12 s) for faults that hold the flight and let it resume.
name: test_faults
altitude_m: 0.6          # ours: low, so take-off and landing are short (the gravel keeps 60-100 inliers at 0.6 m)
speed_mps: 0.5           # ours
arrival_radius_m: 0.15   # paper: arrival within 0.15 m
waypoints:
  - [1.6, 4.6]
  - [4.5, 4.6]
geofence: [0.5, 0.8, 5.5, 5.3]   # ours: inside the 8.5 x 5.5 m floor
