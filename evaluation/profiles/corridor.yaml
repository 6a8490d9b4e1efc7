# Environment profile 'corridor': the graph back-end tuned on the simulated scenario 'thesis-hallway'
# (seeds 0, 1, 2; `sonarslam tune`, built-in space, 12 trials, seed 0, at commit b313ff7).
# Best trial 11: error / odometry error 0.237 in-sample (1 = as odometry).
# Written by `python -m sonarslam.evaluation.profiles fit`. Use: sonarslam map LOG -c THIS_FILE
graph:
  lines:
    enabled: true
  loops:
    kernel_scale: 0.4042134222811482
    min_inlier_fraction: 0.4731290954372245
    search_radius_m: 2.80070572784224
  matching:
    field_sigma_m: 0.06355889249392306
  odometry:
    xy_var_m2_per_m: 0.0016474936746607742
  submaps:
    free_weight: 0.15520237670184295
    max_distance_m: 2.8661498806786083
