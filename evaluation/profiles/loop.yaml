# Environment profile 'loop': the graph back-end tuned on the simulated scenario 'loop'
# (seeds 0, 1, 2; `sonarslam tune`, built-in space, 12 trials, seed 0, at commit b313ff7).
# Best trial 5: error / odometry error 0.020 in-sample (1 = as odometry).
# Written by `python -m sonarslam.evaluation.profiles fit`. Use: sonarslam map LOG -c THIS_FILE
graph:
  lines:
    enabled: true
  loops:
    kernel_scale: 0.40368959188921333
    min_inlier_fraction: 0.6682551478472638
    search_radius_m: 2.8415302442953636
  matching:
    field_sigma_m: 0.06070210594236243
  odometry:
    xy_var_m2_per_m: 0.0005518780254129615
  submaps:
    free_weight: 0.24548430837704904
    max_distance_m: 2.28857087731046
