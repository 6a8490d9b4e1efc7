# Environment profile 'open-hall': the graph back-end tuned on the simulated scenario 'open-hall'
# (seeds 0, 1, 2; `sonarslam tune`, built-in space, 12 trials, seed 0, at commit b313ff7).
# Best trial 11: error / odometry error 0.356 in-sample (1 = as odometry).
# Written by `python -m sonarslam.evaluation.profiles fit`. Use: sonarslam map LOG -c THIS_FILE
graph:
  lines:
    enabled: false
  loops:
    kernel_scale: 2.8115343751060156
    min_inlier_fraction: 0.6195291509137896
    search_radius_m: 5.539333775486545
  matching:
    field_sigma_m: 0.05957112659216882
  odometry:
    xy_var_m2_per_m: 0.0009601330259807802
  submaps:
    free_weight: 0.14371784392100492
    max_distance_m: 2.345425848272552
