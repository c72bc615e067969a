# A small sweep (groundstation sweep configs/sweeps/example.yaml --out logs/sweep_example):
# lambda x the neutral segment theta_cs_hat on the feature-poor line and the plain gap, the
# controller on the visual odometry (the paper's simulation setting), 3 seeds a cell:
# 2 worlds x 1 method x 3 x 2 values x 3 seeds = 36 runs (~20 min on 2 processes).
# Keys: groundstation/cli/_sweep_spec.py; every value is checked like a configuration file's.
name: example_lambda_theta
description: >-
  The goal weight lambda against the width of the neutral circular segment, on the two worlds
  where passive flight loses localization.
seeds: 3
state: vo
worlds: [paper_plain_strip, paper_gap]
methods: [active]
parameters:
  apf.lam: [0.3, 0.45, 0.6]              # paper: 0.4 (simulation), 0.45 (flights)
  apf.theta_cs_hat_deg: [30.0, 60.0]     # paper: 60 (simulation), 30 (flights)
