# The suggestion rule of `sonarslam inspect`: nearest centroid in standardised features
# (pipeline.inspect_log.log_features); centroids = the mean features of each profile's fitting logs.
# Written by `python -m sonarslam.evaluation.profiles fit` at commit b313ff7.
# The 'office' profile (tuned on intel, aces, fr079) was taken out on 2026-12-16: with the defaults of that day it
# mapped intel at 6.1 m against the defaults' 0.095 m (README, "Environment profiles").
features:
- echo_fraction
- range_fraction
- free_fraction
- log10_path_per_area
mean:
- 0.6723927873135124
- 0.2393519684141731
- 0.8888621980363961
- -0.11120580735375402
std:
- 0.32827019240419003
- 0.04660983091054676
- 0.016358250847753365
- 0.275539314329958
centroids:
  corridor:
  - 0.8073563307443491
  - 0.20037126495546267
  - 0.8678465688466769
  - -0.4064228039411224
  room:
  - 0.897504231641877
  - 0.2138218108804607
  - 0.8784527589528704
  - -0.17475746703303305
  loop:
  - 0.6171559570245672
  - 0.22842530737920289
  - 0.8869745585296077
  - -0.1886049932754329
  open-hall:
  - 0.06167878110148169
  - 0.32935771775734773
  - 0.9143566671126329
  - 0.4080045344202214
radius: 0.7484257436767887
