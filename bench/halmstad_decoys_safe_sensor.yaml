# The detectors of `halmstad_decoys_sensor.yaml` flown at the least confidence that keeps
# their false positives on the 5 negative clips within 0.02 a frame (`vswarm eval --negatives`
# reports it; `vswarm export --conf C` flies with it): 0.90, 0.84 and 0.88 by fold, where their
# recall on the held-out clips' hand boxes is 0.448 (the mean over folds). The 0.02 are all
# taken as anew each frame (their still share at that confidence was not kept). Range, bearing
# and latency as there.
sensor:
  distances: [1.0, 10.0]
  detection_prob: [0.448, 0.448]
  range_bias: [0.0, 0.0]
  range_spread: [0.02, 0.02]
  bearing_std_deg: 3.0
  false_positives: 0.02
  still_false_positives: 0.0
  latency: 0.1
  edge_ratio: 1.0
