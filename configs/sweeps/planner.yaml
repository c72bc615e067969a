# The planner above the field, off vs on (issue 11), as a sweep spec:
#   groundstation sim --study planner --out logs/study_planner   (the study's table, study_planner.md)
#   groundstation sweep configs/sweeps/planner.yaml --out DIR     (the same runs, the sweep's files)
# Every paper world and arena_home, in the state the paper's study flies each world (the
# odometry where localization is the question, motion capture for the local minima and the
# textured floor; arena_home on the odometry), 5 seeds (`sim --study-trials N`: N).
# Experiment names are the study's cells: <world>_<planner> (cli/_study_planner.py).
name: planner
description: >-
  navigation.planner off (the paper's method) against texture (the texture map and the planner
  above the potential field) on every paper world and arena_home.
first_seed: 0
seeds: 5
experiments:
  - {name: paper_plain_strip_off, label: planner off, worlds: [paper_plain_strip], state: vo, methods: [{name: planner_off, mode: active, set: {navigation.planner: "off"}}]}
  - {name: paper_plain_strip_texture, label: planner texture, worlds: [paper_plain_strip], state: vo, methods: [{name: planner_texture, mode: active, set: {navigation.planner: "texture"}}]}
  - {name: paper_gap_off, label: planner off, worlds: [paper_gap], state: vo, methods: [{name: planner_off, mode: active, set: {navigation.planner: "off"}}]}
  - {name: paper_gap_texture, label: planner texture, worlds: [paper_gap], state: vo, methods: [{name: planner_texture, mode: active, set: {navigation.planner: "texture"}}]}
  - {name: paper_corridor_off, label: planner off, worlds: [paper_corridor], state: vo, methods: [{name: planner_off, mode: active, set: {navigation.planner: "off"}}]}
  - {name: paper_corridor_texture, label: planner texture, worlds: [paper_corridor], state: vo, methods: [{name: planner_texture, mode: active, set: {navigation.planner: "texture"}}]}
  - {name: paper_textured_off, label: planner off, worlds: [paper_textured], state: mocap, methods: [{name: planner_off, mode: active, set: {navigation.planner: "off"}}]}
  - {name: paper_textured_texture, label: planner texture, worlds: [paper_textured], state: mocap, methods: [{name: planner_texture, mode: active, set: {navigation.planner: "texture"}}]}
  - {name: paper_bifurcation_off, label: planner off, worlds: [paper_bifurcation], state: mocap, methods: [{name: planner_off, mode: active, set: {navigation.planner: "off"}}]}
  - {name: paper_bifurcation_texture, label: planner texture, worlds: [paper_bifurcation], state: mocap, methods: [{name: planner_texture, mode: active, set: {navigation.planner: "texture"}}]}
  - {name: paper_dead_end_off, label: planner off, worlds: [paper_dead_end], state: mocap, methods: [{name: planner_off, mode: active, set: {navigation.planner: "off"}}]}
  - {name: paper_dead_end_texture, label: planner texture, worlds: [paper_dead_end], state: mocap, methods: [{name: planner_texture, mode: active, set: {navigation.planner: "texture"}}]}
  - {name: arena_home_off, label: planner off, worlds: [arena_home], state: vo, methods: [{name: planner_off, mode: active, set: {navigation.planner: "off"}}]}
  - {name: arena_home_texture, label: planner texture, worlds: [arena_home], state: vo, methods: [{name: planner_texture, mode: active, set: {navigation.planner: "texture"}}]}
