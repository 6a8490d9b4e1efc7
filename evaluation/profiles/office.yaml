# Environment profile 'office': the graph back-end tuned on the Freiburg office logs intel, aces, fr079
# through the pioneer-front8 virtual ring (`sonarslam tune real`, 10 trials, seed 0).
# Best trial 2: relation error / odometry's 0.487 in-sample.
# Written by `python -m sonarslam.evaluation.profiles fit`. Use: sonarslam map LOG -c THIS_FILE
graph:
  lines:
    enabled: true
  loops:
    kernel_scale: 2.8558776451619483
    min_inlier_fraction: 0.7112627003799402
    search_radius_m: 5.480048592987277
  matching:
    field_sigma_m: 0.038279209810825325
  odometry:
    xy_var_m2_per_m: 0.001036315206414821
  submaps:
    free_weight: 0.2845917449011728
    max_distance_m: 3.497896410541809
