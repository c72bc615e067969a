# The paper's simulation study (Rodrigues et al., Sec. V-A) on our worlds, as a sweep spec:
#   groundstation sim --study paper --out logs/study_paper      (the study's table, study.md)
#   groundstation sweep configs/sweeps/paper.yaml --out DIR      (the same runs, the sweep's files)
# Experiment names are the study's cells (groundstation/cli/_study.py reads them by name). Seed
# counts are those of the default study; `sim --study-trials N` makes the 15-seed cells N and
# the 5-seed cells max(3, N // 3), and leaves the 3-seed cells.
name: paper
description: >-
  Passive vs active flight over the feature-poor line, the plain gap and the curved corridor
  (controller on the visual odometry), the path overhead on a well-textured floor, lambda
  against path length, the two local minima, and the paper's global corner selection against
  our grid selection.
first_seed: 0
config: {navigation: {planner: "off"}}   # E1-E5: the paper's method (E6 turns the planner on)
experiments:
  # E1: feature-poor straight line, on the odometry (the paper's simulation setting)
  - {name: e1_plain_strip_passive, label: passive (lambda 1), worlds: [paper_plain_strip], state: vo,
     methods: [passive], seeds: 15}
  - {name: e1_plain_strip_active, label: active (lambda 0.4), worlds: [paper_plain_strip], state: vo,
     methods: [active], seeds: 15}
  # E1b: the same on the plain-gap and curved-corridor worlds
  - {name: e1b_gap_passive, label: passive (lambda 1), worlds: [paper_gap], state: vo, methods: [passive], seeds: 5}
  - {name: e1b_gap_active, label: active (lambda 0.4), worlds: [paper_gap], state: vo, methods: [active], seeds: 5}
  - {name: e1b_corridor_passive, label: passive (lambda 1), worlds: [paper_corridor], state: vo,
     methods: [passive], seeds: 5}
  - {name: e1b_corridor_active, label: active (lambda 0.4), worlds: [paper_corridor], state: vo,
     methods: [active], seeds: 5}
  # E2: well-textured floor, on motion capture: the active path's overhead
  - {name: e2_textured_active, label: active (lambda 0.4), worlds: [paper_textured], state: mocap,
     methods: [active], seeds: 5}
  - {name: e2_textured_passive, label: passive (lambda 1), worlds: [paper_textured], state: mocap,
     methods: [passive], seeds: 3}
  # E3: lambda against path length on the feature-poor line (fixed lambda, then auto-tuned)
  - {name: e3_lambda, label: lambda, worlds: [paper_plain_strip], state: mocap,
     methods: [{name: fixed_lambda, set: {autotune.enabled: false}}],
     parameters: {apf.lam: [0.3, 0.4, 0.5, 0.6]}, seeds: 3}
  - {name: e3_lambda_auto, label: auto-tuned lambda, worlds: [paper_plain_strip], state: mocap,
     methods: [autotune], seeds: 3}
  # E4: the two local-minimum worlds
  - {name: e4_bifurcation, label: active (lambda 0.4), worlds: [paper_bifurcation], state: mocap,
     methods: [active], seeds: 3}
  - {name: e4_dead_end, label: active (lambda 0.4), worlds: [paper_dead_end], state: mocap,
     methods: [active], seeds: 3}
  # E5: the paper's global selection of the 100 strongest corners (ours: the grid) on E1's and E2's worlds
  - {name: e5_plain_strip_global, label: "active, selection global", worlds: [paper_plain_strip], state: vo,
     methods: [{name: global, set: {frontend.selection: global}}], seeds: 5}
  - {name: e5_textured_global, label: "active, selection global", worlds: [paper_textured], state: mocap,
     methods: [{name: global, set: {frontend.selection: global}}], seeds: 5}
  # E6 (beyond the paper): the six scenarios with the texture map and planner above the field,
  # each in the state its experiment above flies
  - {name: e6_plain_strip_planner, label: active + planner, worlds: [paper_plain_strip], state: vo,
     methods: [{name: planner, mode: active, set: {navigation.planner: texture}}], seeds: 3}
  - {name: e6_gap_planner, label: active + planner, worlds: [paper_gap], state: vo,
     methods: [{name: planner, mode: active, set: {navigation.planner: texture}}], seeds: 3}
  - {name: e6_corridor_planner, label: active + planner, worlds: [paper_corridor], state: vo,
     methods: [{name: planner, mode: active, set: {navigation.planner: texture}}], seeds: 3}
  - {name: e6_textured_planner, label: active + planner, worlds: [paper_textured], state: mocap,
     methods: [{name: planner, mode: active, set: {navigation.planner: texture}}], seeds: 3}
  - {name: e6_bifurcation_planner, label: active + planner, worlds: [paper_bifurcation], state: mocap,
     methods: [{name: planner, mode: active, set: {navigation.planner: texture}}], seeds: 3}
  - {name: e6_dead_end_planner, label: active + planner, worlds: [paper_dead_end], state: mocap,
     methods: [{name: planner, mode: active, set: {navigation.planner: texture}}], seeds: 3}
