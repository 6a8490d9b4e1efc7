# Built-in suite `sim`: every simulated scenario x 3 seeds, every back-end, against ground truth
# (trajectory: ATE / RPE; map: precision / recall / F1, nearest-wall distances, cross-entropy, coverage).
# Schema: see the docstring of sonarslam.evaluation.suite_schema.
name: sim
description: >
  Every built-in scenario of the simulator (evaluation/sim) with seeds 0, 1 and 2, mapped by each
  back-end with the default configuration and scored against the simulator's ground truth.
backends: [odometry, thesis, graph]
logs:
  - name: thesis-hallway
    sim: {scenario: thesis-hallway, seeds: [0, 1, 2]}
  - name: thesis-room
    sim: {scenario: thesis-room, seeds: [0, 1, 2]}
  - name: loop
    sim: {scenario: loop, seeds: [0, 1, 2]}
  - name: open-hall
    sim: {scenario: open-hall, seeds: [0, 1, 2]}
