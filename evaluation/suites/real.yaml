# Built-in suite `real`: the Freiburg laser logs through a virtual sonar ring, scored with the
# Kuemmerle et al. 2009 relation files, plus the real sonar / ToF logs mapped without ground truth.
# Paths are relative to the datasets root ($SONARSLAM_DATASETS or --datasets; README.md, "Datasets");
# a missing file is skipped with a message. Schema: see the docstring of sonarslam.evaluation.suite_schema.
name: real
description: >
  Freiburg intel, aces and fr079 (ROS 1 bags converted from the original CARMEN logs; stamps match the
  relation files exactly) seen through the pioneer-front8 virtual sonar ring (8 sonars, 15 deg half
  beam, 5 m cap; the laser's mounting offset from the bag's TF), scored with the relation error; and
  the real sonar / ToF logs of the datasets folder, mapped without ground truth.
backends: [odometry, thesis, graph]
# No per-log settings: every log is mapped with the defaults, as `sonarslam map LOG --ring pioneer-front8`
# maps it (a setting fitted to these three logs would be judged on them; see docs/experiments.md).
logs:
  - name: intel
    path: freiburg/intel/intel.orig.bag
    ring: pioneer-front8
    relations: freiburg/intel/intel.relations
  - name: aces
    path: freiburg/aces/aces.orig.bag
    ring: pioneer-front8
    relations: freiburg/aces/aces.relations
  - name: fr079
    path: freiburg/fr079/fr079.orig.bag
    ring: pioneer-front8
    relations: freiburg/fr079/fr079.relations
  - name: udacity-pioneer8
    description: real 8-sonar ring, ~93 s (Udacity RoboND lab data); no ground truth
    path: sonar_udacity_pioneer8/measurement.txt
  - name: crazyflie-rice
    description: Crazyflie with 4 ToF rangers, Rice Hall; drifting flow odometry; no ground truth
    path: sparse_tof_crazyflie/rice.log
  - name: crazyflie-olsson
    description: Crazyflie with 4 ToF rangers, Olsson Hall; no ground truth
    path: sparse_tof_crazyflie/olsson-demo.log
  - name: bigwheelbot-garden
    description: hobby robot, 2 sonars + 2 IR, no timestamps (~3 Hz assumed by the reader); no ground truth
    path: ultrasonic_hobby_bigwheelbot/Mapping_Garden_10_04_20/Data.txt
