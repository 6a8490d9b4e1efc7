# Environment profile 'room': the graph back-end tuned on the simulated scenario 'thesis-room'
# (seeds 0, 1, 2; `sonarslam tune`, built-in space, 12 trials, seed 0, at commit b313ff7).
# Best trial 11: error / odometry error 0.207 in-sample (1 = as odometry).
# Written by `python -m sonarslam.evaluation.profiles fit`. Use: sonarslam map LOG -c THIS_FILE
graph:
  lines:
    enabled: false
  loops:
    kernel_scale: 2.1730813054739917
    min_inlier_fraction: 0.6230375847533244
    search_radius_m: 2.535092659402002
  matching:
    field_sigma_m: 0.05425005863241141
  odometry:
    xy_var_m2_per_m: 0.00020640904133302994
  submaps:
    free_weight: 0.33921035079363004
    max_distance_m: 3.1920064881830754
