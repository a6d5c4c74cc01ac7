# A real-clip detector as `vswarm simulate --sensor` flies it: the 20-minute detectors of
# `bench/footage_train.py --per-clip 32 --time 20` (3 folds by clip over the 81 Halmstad clips),
# at their recommended confidence. Measured: detection_prob = their recall on the held-out
# clips' hand boxes (0.821, the mean over folds; the clips have no range truth, so one value at
# every distance) and false_positives = their false positives per frame on 5 negative clips of
# birds, airplanes and helicopters (2.63). Not measured on real footage (no range truth): range
# and bearing errors, taken from the `flightstack` preset; latency one frame at 10 Hz.
sensor:
  distances: [1.0, 10.0]
  detection_prob: [0.821, 0.821]
  range_bias: [0.0, 0.0]
  range_spread: [0.02, 0.02]
  bearing_std_deg: 3.0
  false_positives: 2.63
  latency: 0.1
  edge_ratio: 1.0
