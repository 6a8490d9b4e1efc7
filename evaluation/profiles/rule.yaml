# The suggestion rule of `sonarslam inspect`: nearest centroid in standardised features
# (pipeline.inspect_log.log_features); centroids = the mean features of each profile's fitting logs.
# Written by `python -m sonarslam.evaluation.profiles fit` at commit b313ff7.
features:
- echo_fraction
- range_fraction
- free_fraction
- log10_path_per_area
mean:
- 0.5959238251280689
- 0.2429940252431185
- 0.886907638360447
- -0.09044518245734173
std:
- 0.3246241010122558
- 0.05083962168663992
- 0.017280807791714956
- 0.30209407784756925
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
